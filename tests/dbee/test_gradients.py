"""Tape gradients of the differentiable simulators (SimConfig.for_gradients) against finite differences, on both
solvers: SemiImplicit at 5e-5 s (for_gradients' default) and the fused solver at 1e-3 s (the differentiable task's).

SemiImplicit at 5e-5 s needs 400 physics steps per 20 ms control step, each with its own state on the tape,
so the horizons are kept to three control steps, the simulator is built once for the module, and every rollout
writes into the same per-step buffers (``Simulator.rollout_buffers``; fresh ones doubled the forward time: 8.9 s
against 4.9 s for a taped 60 ms rollout on the 2-core CPU, 2026-12-21), reused only after their tape ran.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from dbee.actuation import rotor_speed_for_pwm
from dbee.sim import SimConfig, SimulationError, Simulator

STEPS = 3  # [control steps] of every rollout here: 60 ms


SOLVER_DT = {"semi_implicit": 5.0e-5, "fused": 1.0e-3}
"""The differentiable solvers, each at its step: SimConfig.for_gradients()'s default and the differentiable task's."""


@pytest.fixture(scope="module", params=list(SOLVER_DT))
def grad_sim(device, request):
    solver = request.param
    return Simulator(SimConfig.for_gradients(world_count=1, device=device, solver=solver, physics_dt=SOLVER_DT[solver]))


@pytest.fixture(scope="module")
def buffers(grad_sim):
    """Per-physics-step buffers of one STEPS rollout, shared by every rollout of the module."""
    return grad_sim.rollout_buffers(STEPS)


@wp.kernel
def pick_coordinate(body_q: wp.array(dtype=wp.transform), body: int, axis: int, loss: wp.array(dtype=float)):
    loss[0] = wp.transform_get_translation(body_q[body])[axis]


def loss_and_commands(sim, buffers, command: np.ndarray, axis: int, tape: wp.Tape | None = None):
    """Roll out STEPS control steps holding ``command``; loss = base coordinate ``axis`` at the end."""
    commands = [
        wp.array(command[None, :].astype(np.float32), dtype=float, device=sim.device, requires_grad=True)
        for _ in range(STEPS)
    ]
    loss = wp.zeros(1, dtype=float, device=sim.device, requires_grad=True)
    base = int(sim.index.base_body.numpy()[0])

    def forward():
        states = sim.rollout(commands, buffers=buffers)
        wp.launch(pick_coordinate, 1, inputs=[states[-1].physics.body_q, base, axis], outputs=[loss], device=sim.device)

    if tape is None:
        forward()
    else:
        with tape:
            forward()
    return float(loss.numpy()[0]), commands, loss


def tape_and_fd(sim, buffers, command, direction, axis, eps):
    """Directional derivative of the loss along ``direction`` (applied to every step's command): tape, FD."""
    tape = wp.Tape()
    value, commands, loss = loss_and_commands(sim, buffers, command, axis, tape)
    tape.backward(loss)
    grad = sum(float(c.grad.numpy()[0] @ direction) for c in commands)
    tape.zero()
    plus, *_ = loss_and_commands(sim, buffers, command + eps * direction, axis)
    minus, *_ = loss_and_commands(sim, buffers, command - eps * direction, axis)
    return value, grad, (plus - minus) / (2.0 * eps)


def test_driving_gradient_matches_finite_differences(grad_sim, buffers):
    # d(final base x) / d(wheel reference) over 60 ms of driving from rest, both wheels together. 2 rad/s keeps the
    # PI below its 0.51 N*m clamp (kp 0.15 N*m*s/rad): a saturated motor's torque, and so x, would not depend on it.
    grad_sim.reset()
    command = np.array([0.0, 0.0, 2.0, 2.0, 0.0, 0.0])
    direction = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    x, grad, fd = tape_and_fd(grad_sim, buffers, command, direction, axis=0, eps=0.2)
    assert x > 0.002  # it really drove forward (measured 4.3 mm)
    assert fd > 0.0  # a faster reference goes further
    # Through penalty contacts, friction and the PI's clamps the tape is not the FD slope exactly: measured 0.01 %
    # here on the paper's robot (2026-12-25; 3 % on the 5-inch robot at 20 rad/s, its PI unsaturated); 20 % allowed.
    assert grad == pytest.approx(fd, rel=0.20)


def test_flight_gradient_matches_finite_differences(grad_sim, buffers):
    # d(final base z) / d(rotor speed) from hover at 0.5 m over 60 ms; no contacts, so a tight 5 %.
    # The right rotor's command is negative (counter-rotation): "faster" is -1 on its channel.
    robot = grad_sim.robot
    w = float(rotor_speed_for_pwm(robot.hover_pwm(), robot))
    command = np.array([w, -w, 0.0, 0.0, 0.0, 0.0])
    direction = np.array([1.0, -1.0, 0.0, 0.0, 0.0, 0.0])
    grad_sim.reset(base_position=(0.0, 0.0, 0.5), command=command)
    # eps = 5 rad/s (10 us of PWM): smaller steps drown in float32 rounding of z ~ 0.5 m; the thrust
    # curve is smooth over it (measured FD 2.779e-5 vs tape 2.771e-5 m/(rad/s)).
    z, grad, fd = tape_and_fd(grad_sim, buffers, command, direction, axis=2, eps=5.0)
    assert abs(z - 0.5) < 1e-3  # still hovering
    assert fd > 0.0  # more rotor speed, higher
    assert grad == pytest.approx(fd, rel=0.05)


def test_requires_grad_simulator_refuses_step(grad_sim):
    with pytest.raises(SimulationError, match="rollout"):
        grad_sim.step()


def test_initial_state_gradient_is_the_ballistic_lever(grad_sim, buffers):
    # d(final base z) / d(initial climb rate of the whole robot) while hovering is the horizon T itself:
    # hover thrust cancels gravity, so a rigid upward velocity v0 just adds v0*T. Tape and FD both.
    robot = grad_sim.robot
    w = float(rotor_speed_for_pwm(robot.hover_pwm(), robot))
    command = np.array([w, -w, 0.0, 0.0, 0.0, 0.0])
    horizon = STEPS * grad_sim.control_dt
    grad_sim.reset(base_position=(0.0, 0.0, 0.5), command=command)
    start = grad_sim.state
    tape = wp.Tape()
    tape.record_scope_begin("caller")
    _, _, loss = loss_and_commands(grad_sim, buffers, command, axis=2, tape=tape)
    tape.record_scope_end()
    # The solver's per-step scopes are forgotten (Simulator.physics_step), the caller's kept
    assert [name for _, name, _ in tape.scopes] == ["caller", None]
    tape.backward(loss)
    # A rigid translation moves every body's COM velocity alike: the directional derivative sums them (SemiImplicit
    # integrates the bodies); the fused solver integrates joint coordinates, where it is the base's own rate alone.
    if grad_sim.config.solver == "fused":
        grad = float(start.physics.joint_qd.grad.numpy()[grad_sim.index.free_qd_start[0] + 2])
    else:
        grad = float(start.physics.body_qd.grad.numpy()[:, 2].sum())
    tape.zero()
    eps = 0.05  # [m/s]
    z = []
    for v in (eps, -eps):
        grad_sim.reset(base_position=(0.0, 0.0, 0.5), base_velocity=(0.0, 0.0, v), command=command)
        z.append(loss_and_commands(grad_sim, buffers, command, axis=2)[0])
    fd = (z[0] - z[1]) / (2 * eps)
    # Small joint-spring transients aside the lever is T (0.06 s): 2 % from theory, 2 % tape vs FD.
    assert fd == pytest.approx(horizon, rel=0.02)
    assert grad == pytest.approx(fd, rel=0.02)
