"""Tape gradients of the fused solver (SimConfig(solver="fused"), 1e-3 s) on the ground against central differences.

Issue 37's bar: within 10 % of central finite differences over eight control steps (0.16 s) on the ground. The
cases are ``experiments/tape_gradients/grad_check.py``'s ``riser`` and ``drive`` regimes, in command units
(rad/s) instead of actions: d(final base x)/d(both wheel references). Each rollout records its own tape and runs
one backward (until 2026-12-25 a second backward differentiated doubled wheel and servo couples: Warp 1.19 replays a
``@wp.func``'s ``atomic_add`` in the adjoint pass; the kernels now do those atomics themselves, kernels/drives.py).
"""

from __future__ import annotations

from contextlib import nullcontext

import newton
import numpy as np
import pytest
import warp as wp

from dbee.sim import SimConfig, Simulator
from dbee.terrain import gap8, write_usd

STEPS = 8  # [control steps] 0.16 s
RISER = 0.5  # [m] the 8 cm riser's face ahead of the spawn
WHEELS = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])  # command direction: both wheel references [rad/s]


@pytest.fixture(scope="module")
def riser_sim(device, tmp_path_factory):
    path = tmp_path_factory.mktemp("terrain") / "gap8.usda"
    write_usd(gap8(RISER), path)
    return Simulator(
        SimConfig.for_gradients(world_count=1, device=device, solver="fused", physics_dt=1e-3, terrain=path)
    )


@pytest.fixture(scope="module")
def flat_sim(device):
    return Simulator(SimConfig.for_gradients(world_count=1, device=device, solver="fused", physics_dt=1e-3))


@wp.kernel
def pick_coordinate(body_q: wp.array(dtype=wp.transform), body: int, axis: int, loss: wp.array(dtype=float)):
    loss[0] = wp.transform_get_translation(body_q[body])[axis]


def rolling_start(sim: Simulator, x: float, speed: float) -> None:
    """At rest height at ``x`` [m], rolling forward at ``speed`` [m/s]: base velocity and wheel spin (no slip)."""
    z = float(sim.reset().physics.body_q.numpy()[sim.index.base_body.numpy()[0], 2])
    sim.reset(base_position=(x, 0.0, z), base_velocity=(speed, 0.0, 0.0))
    phys = sim.state.physics
    labels, qd_start = list(sim.model.joint_label), sim.model.joint_qd_start.numpy()
    qd = phys.joint_qd.numpy()
    wheel = [qd_start[j] for j, label in enumerate(labels) if label.endswith("_wheel_joint")]
    assert len(wheel) == 2
    qd[wheel] = speed / max(sim.robot.wheel_radius)
    phys.joint_qd.assign(qd)
    newton.eval_fk(sim.model, phys.joint_q, phys.joint_qd, phys)


def final_x(sim: Simulator, command: np.ndarray, tape: wp.Tape | None = None):
    """Roll out STEPS control steps from the current state holding ``command``; returns final base x [m], the base x
    after every control step and, under ``tape``, the commands and the loss to differentiate."""
    commands = [
        wp.array(command[None, :].astype(np.float32), dtype=float, device=sim.device, requires_grad=True)
        for _ in range(STEPS)
    ]
    loss = wp.zeros(1, dtype=float, device=sim.device, requires_grad=True)
    base = int(sim.index.base_body.numpy()[0])
    with tape if tape is not None else nullcontext():
        states = sim.rollout(commands)
        wp.launch(pick_coordinate, 1, inputs=[states[-1].physics.body_q, base, 0], outputs=[loss], device=sim.device)
    xs = [float(states[t * sim.decimation].physics.body_q.numpy()[base, 0]) for t in range(1, STEPS + 1)]
    return float(loss.numpy()[0]), np.array(xs), commands, loss


def tape_and_fd(sim: Simulator, start, command: np.ndarray, eps: float):
    """d(final base x)/d(wheel references) along WHEELS held over every step: tape (one backward), central FD."""
    start()
    tape = wp.Tape()
    x, xs, commands, loss = final_x(sim, command, tape)
    tape.backward(loss)
    grad = sum(float(c.grad.numpy()[0] @ WHEELS) for c in commands)
    tape.zero()
    start()
    plus = final_x(sim, command + eps * WHEELS)[0]
    start()
    minus = final_x(sim, command - eps * WHEELS)[0]
    start()
    return xs, grad, (plus - minus) / (2.0 * eps)


def test_riser_strike_gradient_matches_finite_differences(riser_sim):
    # grad_check.py's riser regime: rolling at 0.03 m/s with the tread 1.5 mm from the 8 cm riser's face, wheel
    # references 1 rad/s above the rolling speed (an error of 0 at the start is a kink of the PI's slew limit).
    # The wheels strike the face in the second control step and push against it for the rest of the 0.16 s.
    sim = riser_sim
    radius = max(sim.robot.wheel_radius)
    face = RISER - radius  # [m] base x with the tread touching the face

    def start():
        rolling_start(sim, face - 1.5e-3, 0.03)

    command = np.zeros(6)
    command[2:4] = 0.03 / radius + 1.0
    # eps 0.125 rad/s: 0.43 rad/s above the nominal the wheels start slipping on the floor (the push on the face
    # reaches the friction cone, x stops depending on the reference), which a 0.5 rad/s step straddles (FD 10 %
    # lower, 2026-12-25); float32 rounding of x ~ 0.44 m stays below 0.3 % of the difference at this step.
    xs, grad, fd = tape_and_fd(sim, start, command, eps=0.125)
    assert xs[0] < face - 2e-4  # not yet at the face after one control step
    assert abs(xs[-1] - face) < 5e-4  # at the face at the end (measured 0.08 mm into it)
    assert (np.abs(xs[2:] - face) < 5e-4).all()  # and from the third control step on
    assert fd > 1e-5  # pushing harder presses the tread further into the face (measured 5.0e-5 m/(rad/s))
    assert grad == pytest.approx(fd, rel=0.10)  # measured 0.9 % (tape 4.996e-5, FD 5.043e-5; CPU, 2026-12-25)


def test_drive_from_rest_gradient_matches_finite_differences(flat_sim):
    # grad_check.py's drive regime: 2 rad/s from rest on flat ground, below the PI's 0.51 N*m clamp.
    sim = flat_sim
    command = np.array([0.0, 0.0, 2.0, 2.0, 0.0, 0.0])
    xs, grad, fd = tape_and_fd(sim, sim.reset, command, eps=0.5)
    assert xs[-1] > 0.01  # it drove forward (measured 1.5 cm)
    assert fd > 0.0
    assert grad == pytest.approx(fd, rel=0.10)  # measured 0.05 % (tape 7.271e-3, FD 7.274e-3 m/(rad/s))
