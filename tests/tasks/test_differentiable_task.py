"""The closed-loop differentiable stair task: shapes, episode ends and restarts, and its gradient through the
policy's observations against central finite differences."""

import numpy as np
import pytest
import torch
from dbee.tasks.differentiable import DifferentiableStairTask, DifferentiableTaskConfig, per_world
from dbee.tasks.stair import RewardWeights, StairTaskConfig
from script_module import load_script

from dbee.sim import STATIC_SHAPE_FRICTION


def make_task(asset) -> DifferentiableStairTask:
    cfg = DifferentiableTaskConfig(
        # nominal robots: the finite differences below reset the task between evaluations
        task=StairTaskConfig(
            terrain="single_stair", world_count=2, device="cpu", micro_geometry=False, randomization=0.0, asset=asset
        ),
        episode_length_s=0.06,
    )  # fmt: skip
    return DifferentiableStairTask(cfg)


@pytest.fixture(scope="module")
def task():
    """On the 5-inch robot, where the closed-loop tape gradient holds to 5 % of finite differences; on the paper's
    robot it does not yet (test_closed_loop_gradient_on_the_papers_robot)."""
    from dbee.sim import FIVE_INCH_ASSET

    return make_task(FIVE_INCH_ASSET)


BASE = torch.tensor([0.5, 0.5, 0.1, 0.1, 0.3, 0.3])


def closed_loop(task, first: torch.Tensor, grad: bool, base: torch.Tensor = BASE, feedback: float = 0.05):
    """Two control steps; the second action depends on the first step's observation (closed loop)."""
    task.reset()
    task.cut()
    first = first.clone().requires_grad_(grad)
    obs, r0, _ = task.step(first)
    second = base.expand(task.world_count, 6) + feedback * obs[:, :6]  # wheel speeds and velocities fed back
    _, r1, _ = task.step(second)
    total = (r0 + r1).sum()
    if grad:
        total.backward()
        return total.item(), first.grad.clone()
    return total.item(), None


def test_shapes_and_finite(task):
    obs = task.reset()
    assert obs.shape == (2, task.layout.size) and torch.isfinite(obs).all()
    task.cut()
    obs, reward, alive = task.step(BASE.expand(2, 6).clone())
    assert obs.shape == (2, task.layout.size) and reward.shape == (2,) and alive.all()
    assert torch.isfinite(obs).all() and torch.isfinite(reward).all()
    # the observation's last six values are the action just applied (the task's previous-action term)
    np.testing.assert_allclose(obs[:, -6:].detach().numpy(), BASE.expand(2, 6).numpy(), atol=1e-6)


def test_closed_loop_gradient_matches_finite_differences(task):
    start = BASE.expand(2, 6).clone()
    _, grad = closed_loop(task, start, grad=True)
    assert torch.isfinite(grad).all()
    eps = 0.01
    delta = torch.zeros_like(start)
    delta[:, 0] = eps  # the left wheel's speed reference in both worlds
    plus, _ = closed_loop(task, start + delta, grad=False)
    minus, _ = closed_loop(task, start - delta, grad=False)
    fd = (plus - minus) / (2 * eps)
    tape = grad[:, 0].sum().item()
    assert abs(fd) > 1e-4
    assert tape == pytest.approx(fd, rel=0.05), (tape, fd)
    # The first gradient ran eagerly; the later windows recorded and then replayed each step's graphs: the
    # replayed forward and backward must give the same gradient to the last bit.
    assert all(step.forward.captured for step in task._steps[:2])
    _, replayed = closed_loop(task, start, grad=True)
    assert task._steps[0].backward.captured and task._steps[0].zero.captured
    torch.testing.assert_close(replayed, grad, rtol=0.0, atol=0.0)


def test_closed_loop_gradient_on_the_papers_robot():
    """The closed-loop tape gradient on the 3.2 kg robot against central differences: 0.7 % measured (tape 2.2037,
    FD 2.1881 at eps 2e-4 and 2.1958 at 1e-4; 2026-12-25, fused solver, CPU).

    Until 2026-12-25 this was a strict xfail, "58 % off", and the cause was not the tape: the return summed over the
    first two control steps is not smooth at a finite difference's scale. Three things made it rough, each measured
    by the tape at 11-21 points across +-1e-3 of the wheel action: the wheel motors' hard torque slew clamp (tape
    0.11 to 0.93, once -2.2; with the limit off 0.1746 +- 0.0003, FD 0.1745), the 15 mm spawn drop's landing
    (DifferentiableTaskConfig.spawn_clearance), and the tilt term's smoothing eps 1e-3, whose curvature near upright
    changes the slope by 30 % across the FD step. The task now smooths the slew (smooth_torque_slew); this test
    starts at rest, smooths the tilt over 0.03, and sits inside a smooth stretch of the action (one kink remains near
    a wheel action of 0.003: an event the two-step return crosses there)."""
    cfg = DifferentiableTaskConfig(
        task=StairTaskConfig(terrain="single_stair", world_count=2, device="cpu", micro_geometry=False,
                             randomization=0.0),
        episode_length_s=0.06, tilt_eps=0.03, spawn_clearance=0.0,
    )  # fmt: skip
    task = DifferentiableStairTask(cfg)
    # Wheel actions 0.0024-0.003 (1.2-1.5 rad/s): the PI (kp 0.15 N*m*s/rad) below its 0.51 N*m clamp
    base = torch.tensor([0.0024, 0.003, 0.1, 0.1, 0.3, 0.3])
    start = base.expand(2, 6).clone()
    _, grad = closed_loop(task, start, grad=True, base=base, feedback=0.002)
    eps = 2.0e-4
    delta = torch.zeros_like(start)
    delta[:, 0] = eps
    plus, _ = closed_loop(task, start + delta, grad=False, base=base, feedback=0.002)
    minus, _ = closed_loop(task, start - delta, grad=False, base=base, feedback=0.002)
    fd = (plus - minus) / (2 * eps)
    assert abs(fd) > 0.1
    assert grad[:, 0].sum().item() == pytest.approx(fd, rel=0.03)


def test_time_out_restarts_worlds_at_the_window_boundary(task):
    task.reset()
    task.cut()
    for _ in range(3):  # episode length 0.06 s = 3 control steps
        task.step(BASE.expand(2, 6).clone())
    assert (task.episode_step == 3).all()
    boot, terminal = task.window_end()
    assert boot.all() and not terminal.any()  # a time-out bootstraps
    obs = task.cut()
    assert (task.episode_step == 0).all() and not obs.requires_grad
    stats = task.statistics()
    assert stats["episodes"] == 2 and stats["success_rate"] == 0.0 and stats["energy_j"] > 0.0


def test_bad_input_is_refused(task):
    task.reset()
    task.cut()
    with pytest.raises(ValueError, match="shape"):
        task.step(torch.zeros(3, 6))
    with pytest.raises(ValueError, match="NaN"):
        task.step(torch.full((2, 6), float("nan")))
    with pytest.raises(ValueError, match="fixed-goal"):
        DifferentiableTaskConfig(task=StairTaskConfig(terrain="pyramid"))
    with pytest.raises(ValueError, match="clearance_width"):
        DifferentiableTaskConfig(clearance_width=0.0)


def test_backward_after_the_buffers_were_reused_is_refused(task):
    task.reset()
    task.cut()
    action = BASE.expand(2, 6).clone().requires_grad_(True)
    _, reward, _ = task.step(action)
    task.cut()  # the next window reuses this step's physics buffers
    with pytest.raises(RuntimeError, match="reused"):
        reward.sum().backward()


def test_a_diverged_world_reaches_neither_rewards_nor_gradients(task):
    """A world whose state is non-finite ends as a failure; the other world's reward and gradient are those
    of a clean run, and nothing non-finite reaches the policy."""

    def one_step(poison: bool):
        task.reset()
        task.cut()
        if poison:  # world 1's physics state blown up, as SemiImplicit's contacts did under a violent impact
            for view in task.link.views[: len(task.physics_fields)]:
                per_world(view, task.world_count)[1] = float("nan")
        action = BASE.expand(2, 6).clone().requires_grad_(True)
        obs, reward, alive = task.step(action)
        reward.sum().backward()
        return obs.detach(), reward.detach(), action.grad.clone(), task.alive.clone()

    obs, reward, grad, alive = one_step(poison=False)
    obs_p, reward_p, grad_p, alive_p = one_step(poison=True)
    assert torch.isfinite(obs_p).all() and torch.isfinite(reward_p).all() and torch.isfinite(grad_p).all()
    assert alive.all() and alive_p.tolist() == [True, False]
    assert reward_p[1] == 0.0 and (grad_p[1] == 0.0).all() and (obs_p[1] == 0.0).all()
    torch.testing.assert_close(reward_p[0], reward[0], rtol=0.0, atol=0.0)
    torch.testing.assert_close(grad_p[0], grad[0], rtol=0.0, atol=0.0)
    task.cut()  # the diverged world restarts from the spawn
    assert task.alive.all() and torch.isfinite(task.obs).all()


def test_a_non_finite_adjoint_cuts_only_its_own_world(task):
    """A finite forward whose backward overflows in one world (here: an infinite seed on world 1's reward, as
    a stiff contact's adjoint can overflow) costs that world's gradient, not the other's; the cut is counted."""
    from dbee.tasks.differentiable import backward_finite

    def one_step(seed: torch.Tensor):
        task.reset()
        task.cut()
        task.statistics()  # clears the counter
        action = BASE.expand(2, 6).clone().requires_grad_(True)
        _, reward, _ = task.step(action)
        reward.backward(seed)
        return action.grad.clone(), task.statistics()

    clean, stats = one_step(torch.tensor([1.0, 1.0]))
    assert stats.get("gradient_cuts", 0) == 0
    grad, stats = one_step(torch.tensor([1.0, float("inf")]))
    assert stats["gradient_cuts"] == 1
    assert (grad[1] == 0.0).all() and torch.isfinite(grad).all()
    torch.testing.assert_close(grad[0], clean[0], rtol=0.0, atol=0.0)
    # each world's rows are contiguous: of 2 worlds' 4 bodies, body 2 belongs to world 1, as does joint entry 13
    q = torch.zeros(4, 7)
    q[2, 3] = float("nan")
    assert backward_finite(torch.zeros(2, 6), [q, torch.zeros(4, 6), torch.zeros(2, 2)]).tolist() == [True, False]
    joints = torch.zeros(22)
    joints[13] = float("inf")
    assert backward_finite(torch.zeros(2, 6), [torch.zeros(4, 7), joints]).tolist() == [True, False]


def test_progress_surrogate_sums_to_the_distance_covered():
    """target_term="progress" on the gradient path: with every other weight at 0 (and no clearance penalty) a
    step's surrogate reward is the planar distance to the goal gained over progress_speed * control_dt, so
    driving towards the goal sums to the distance covered over that step length, as the task's term does."""
    only_target = RewardWeights(align=0.0, target=1.0, energy=0.0, heading=0.0, tilt=0.0, speed=0.0, terminal=0.0)
    cfg = DifferentiableTaskConfig(
        task=StairTaskConfig(terrain="flat", world_count=2, device="cpu", target_term="progress", weights=only_target),
        episode_length_s=1.0, clearance_width=None,
    )  # fmt: skip
    task = DifferentiableStairTask(cfg)
    base = task.sim.index.base_body.numpy()

    def distance() -> np.ndarray:
        position = task.link.views[0].detach().cpu().numpy()[base, :2]
        return np.linalg.norm(position - task.goal.numpy()[:, :2], axis=1)

    task.reset()
    task.cut()
    before = distance()
    total = torch.zeros(2)
    for _ in range(10):
        _, reward, alive = task.step(torch.tensor([0.3, 0.3, 0.0, 0.0, 0.0, 0.0]).expand(2, 6).clone())
        assert alive.all()
        total += reward.detach()
    step_length = cfg.task.progress_speed * task.control_dt  # [m]
    np.testing.assert_allclose(total.numpy(), (before - distance()) / step_length, rtol=1e-3, atol=1e-3)
    assert (total > 0.2).all()  # it drove towards the goal (8 mm or more while the wheels spin up)


def test_evaluate_differentiable_takes_each_worlds_first_episode(task):
    """dbee.evaluation.evaluate_differentiable on the 0.06-s task: both worlds time out after 3 steps (no goal),
    each counted once, with the energy its episode drew; the script refuses a terrain the task cannot build."""
    from dbee.evaluation import ConstantController, evaluate_differentiable

    result = evaluate_differentiable(task, ConstantController(tuple(BASE.tolist()), 2), window=3, progress=False)
    assert result["episodes"] == 2 and result["success_rate"] == 0.0
    assert result["success_energy_j_mean"] is None and result["time_to_goal_s_mean"] is None
    records = result["episode_records"]
    assert [r["world"] for r in records] == [0, 1]
    assert all(r["length"] == 3 and r["length_s"] == pytest.approx(0.06) and r["energy"] > 0.0 for r in records)
    assert result["energy_j_mean"] == pytest.approx(np.mean([r["energy"] for r in records]))

    evaluate_differentiable = load_script("scripts/evaluate_differentiable.py")

    assert evaluate_differentiable.main(evaluate_differentiable.parse(["--terrain", "pyramid"])) == 2
    assert evaluate_differentiable.main(evaluate_differentiable.parse(["--friction-scale", "0"])) == 2


@pytest.mark.parametrize("solver", ["fused", "semi_implicit"])
def test_friction_scale_and_randomisation_compose(solver):
    """friction_scale multiplies the pair's nominal friction and randomisation scales that: each world's pair (the
    mean of robot and terrain, the terrain at dbee.sim.STATIC_SHAPE_FRICTION, under either solver) lies in
    2 x 0.64 x [0.8, 1.2] (the paper's product 0.8 x 0.8) within 1e-4; the wheels stay nominal on SemiImplicit
    only (lighter ones break it), and are randomised with the rest on the fused solver."""
    cfg = DifferentiableTaskConfig(
        task=StairTaskConfig(terrain="flat", world_count=4, device="cpu", randomization=0.2),
        friction_scale=2.0,
        solver=solver,
    )
    task = DifferentiableStairTask(cfg)
    task.reset()
    model = task.sim.model
    mu, shape_world = model.shape_material_mu.numpy(), model.shape_world.numpy()
    assert np.all(mu[shape_world == -1] == np.float32(STATIC_SHAPE_FRICTION))
    pairs = [0.5 * (mu[shape_world == w][0] + STATIC_SHAPE_FRICTION) for w in range(4)]
    assert min(pairs) >= 2 * 0.512 - 2e-4 and max(pairs) <= 2 * 0.768 + 2e-4 and np.ptp(pairs) > 1e-3
    wheels = task.sim.index.wheel_body.numpy().ravel()
    mass, nominal = model.body_mass.numpy()[wheels], task.randomizer.nominal_mass.numpy()[wheels]
    if solver == "semi_implicit":
        np.testing.assert_array_equal(mass, nominal)
    else:
        assert np.ptp(mass / nominal) > 1e-3 and np.all(np.abs(mass / nominal - 1.0) <= 0.2 + 1e-6)
