"""The differentiable stair-task rollout (dbee.learning.differentiable) against finite differences.

The rotor step's own adjoint is checked in tests/kernels/test_rotor.py; here: the surrogate reward
kernel's adjoint, a short flight segment's d(return)/d(actions) through the whole tape, and the
torch.autograd.Function bridge under torch.autograd.gradcheck. SemiImplicit at 5e-5 s costs ~1 s per
control step on a CPU, so the horizons are one or two control steps and one simulator serves the module.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp
from conftest import assert_adjoints_match
from dbee.kernels.reward import TARGET_LEVEL, TARGET_PROGRESS
from dbee.kernels.surrogate import surrogate_reward

from dbee.actuation import ActionMapping, rotor_speed_for_pwm
from dbee.learning.differentiable import OpenLoopRewards, SurrogateReward
from dbee.sim import SimConfig, Simulator


@pytest.fixture(scope="module")
def flight(device):
    """A one-world gradient simulator hovering at 0.5 m with its rotors 10 rad/s above hover; the rollout."""
    sim = Simulator(SimConfig.for_gradients(world_count=1, device=device))
    scale = ActionMapping().rotor_scale
    rotor = float(rotor_speed_for_pwm(sim.robot.hover_pwm(), sim.robot)) / scale + 0.02
    sim.reset(base_position=(0.0, 0.0, 0.5), command=np.array([rotor * scale, -rotor * scale, 0, 0, 0, 0]))
    action = np.array([0.04, 0.04, 0.0, 0.0, rotor, rotor])  # wheels spinning (off the |w_ref| kink), in the air
    return sim, OpenLoopRewards(sim, goal=(2.0, 0.0, 0.0)), action


@pytest.mark.parametrize("target_form", [TARGET_LEVEL, TARGET_PROGRESS])
def test_surrogate_reward_adjoint_matches_finite_differences(device, target_form):
    # Two worlds: one slow (align's max picks align_speed), one fast and over the speed limit, both tilted
    # and off the goal heading, so no max/abs kink lies within the FD steps; the progress form's previous
    # poses lie 2-3 cm further from the goal (inside its clamp).
    def quat(axis, angle):
        axis = np.asarray(axis, float) / np.linalg.norm(axis)
        return [*(axis * np.sin(angle / 2)), np.cos(angle / 2)]

    body_q = np.array([[0.3, 0.1, 0.1, *quat((1, 2, 0.5), 0.2)], [1.5, -0.4, 0.2, *quat((-1, 1, 0.3), 0.1)]])
    body_q_before = body_q.copy()
    body_q_before[:, 0] -= (0.02, -0.03)
    body_qd = np.array([[0.5, 0.2, 0.1, 0.0, 0.1, 0.0], [3.0, 1.0, 0.5, 0.2, 0.0, 0.1]])

    def arr(values, dtype=float):
        return wp.array(np.asarray(values, np.float32), dtype=dtype, device=device, requires_grad=True)

    r = SurrogateReward()
    goal = [[2.0, 0.0, 0.0], [1.7, -0.3, 0.0]]

    def inputs(form, weights=r.weights):
        return [
            arr(body_q, wp.transform), arr(body_q_before, wp.transform), arr(body_qd, wp.spatial_vector),
            wp.array([0, 1], dtype=int, device=device), arr(goal, wp.vec3), arr([2.0, 1.0]),
            arr([[0.8, 0.6, 0.6], [0.6, -0.8, -0.8]]), arr([5.0, 3.0]), arr([1.0, 2.0]), arr(weights), 0,
            r.goal_radius, r.terminal_reward, r.proximity_width, r.align_speed, r.energy_scale, r.speed_limit,
            *r.tilt_gains, r.tilt_eps, form, r.progress_step,
        ]  # fmt: skip

    rewards = wp.zeros((1, 2), dtype=float, device=device, requires_grad=True)
    steps = {"body_q": 1e-3, "body_qd": 1e-3, "goal_command": 1e-3, "energy": 1e-2, "goal": 1e-3}
    if target_form == TARGET_PROGRESS:  # (d_before - d) / 4 cm magnifies float32 rounding: wider steps
        steps.update(body_q_before=1e-2, goal=1e-2)
    assert_adjoints_match(surrogate_reward, 2, inputs(target_form), [rewards], steps, ["rewards"], device, atol=2e-3)
    # the target term alone, against its closed form
    only_target = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    out = wp.zeros((1, 2), dtype=float, device=device)
    wp.launch(surrogate_reward, dim=2, inputs=inputs(target_form, only_target), outputs=[out], device=device)
    d = np.linalg.norm(body_q[:, :2] - np.asarray(goal)[:, :2], axis=1)
    if target_form == TARGET_PROGRESS:
        d_before = np.linalg.norm(body_q_before[:, :2] - np.asarray(goal)[:, :2], axis=1)
        expected = np.clip((d_before - d) / r.progress_step, -1.0, 1.0)
    else:
        expected = np.exp(-(d**2) / np.array([2.0, 1.0]) ** 2)
    np.testing.assert_allclose(out.numpy()[0], expected, rtol=1e-4, atol=1e-5)


def test_flight_segment_return_gradient_matches_finite_differences(flight):
    # d(return)/d(collective rotor action) over 2 control steps (40 ms) in the air: rotors, power/energy,
    # rigid-body dynamics and the reward all on the tape; no contacts, so 5 % (measured 0.05 %).
    sim, rollout, action = flight
    steps = 2
    a = torch.tensor(np.tile(action, (steps, 1, 1)), dtype=torch.float32, requires_grad=True)
    rollout(a).sum().backward()
    direction = torch.zeros(6)
    direction[4:6] = 1.0
    tape = float((a.grad * direction).sum())
    eps = 1e-2  # [-] 5 rad/s: float32 rounding of the return stays well under the step's change
    with torch.no_grad():
        plus, minus = (float(rollout(a + s * eps * direction).sum()) for s in (1.0, -1.0))
    fd = (plus - minus) / (2 * eps)
    assert fd < 0.0  # more thrust costs energy faster than it buys reward
    assert tape == pytest.approx(fd, rel=0.05)
    assert a.grad[:, 0, 4] == pytest.approx(a.grad[:, 0, 5].numpy(), rel=0.05)  # symmetric rotors


def test_bridge_passes_gradcheck(flight):
    # torch.autograd.gradcheck of actions -> per-step rewards through the autograd.Function, one control
    # step. The Warp path is float32: float64 inputs are cast, so the tolerances are float32's (eps 1e-2,
    # atol 2e-5 on d(reward)/d(action) ~ 1e-3). The rotor actions are the checked inputs (the other four
    # enter as constants through torch.cat, which tests that the bridge's gradient composes with torch's).
    sim, rollout, action = flight
    rest = torch.tensor(action[:4], dtype=torch.float64)

    def rewards(rotor: torch.Tensor) -> torch.Tensor:
        return rollout.rewards(torch.cat([rest, rotor]).reshape(1, 1, 6))

    rotor = torch.tensor(action[4:], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rewards, (rotor,), eps=1e-2, atol=2e-5, rtol=2e-2, nondet_tol=1e-7)


def test_rollout_rejects_a_forward_simulator():
    class Forward:  # the check reads only the config; building a MuJoCo simulator would cost seconds
        config = SimConfig()

    with pytest.raises(ValueError, match="for_gradients"):
        OpenLoopRewards(Forward(), goal=(1.0, 0.0, 0.0))
