"""The stair task end to end: create, reset, step, shapes, resets of finished worlds only, non-finite
worlds, domain randomisation in the model, bad actions, and the rsl-rl VecEnv adapter."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp
from conftest import assert_reproduced, quat_axis_angle, quat_matrix, quat_mul
from dbee.kernels.reward import GOAL, NON_FINITE, TIMEOUT
from dbee.tasks.stair import StairTask, StairTaskConfig

from dbee.observation import NO_SENSING_NOISE, SensingNoise, TermNoise
from dbee.sim import STATIC_SHAPE_FRICTION

WORLDS = 4
EPISODE_S = 0.5  # [s] 25 control steps: timeouts come quickly


@pytest.fixture(scope="module")
def task(device, tmp_path_factory):
    cfg = StairTaskConfig(
        world_count=WORLDS, device=device, terrain_levels=2, terrain_variations=1, bumps_per_tile=4,
        episode_length_s=EPISODE_S, log_every=5, terrain_dir=tmp_path_factory.mktemp("terrain"),
        sensing=NO_SENSING_NOISE,  # exact values to check against; the noise has its own test below
    )  # fmt: skip
    return StairTask(cfg)


def test_sensing_noise_is_on_by_default_within_its_ranges(tmp_path):
    """What the policy reads differs from the exact observation by at most bias + white noise per term (the delay
    held at 0 here); the exact terms (flags, goal, previous action) are untouched; NaN stays NaN downstream."""
    sensing = SensingNoise(delay_max=0)
    assert StairTaskConfig().sensing == SensingNoise() and SensingNoise().enabled
    task = StairTask(
        StairTaskConfig(world_count=8, device="cpu", terrain="flat", sensing=sensing, terrain_dir=tmp_path)
    )
    white, bias, _ = sensing.per_value(task.layout)
    worst = np.zeros(task.layout.size)
    task.reset()
    for _ in range(6):
        task.step(torch.zeros(8, 6))
        error = np.abs(task.obs_t.numpy() - task.exact_observation.numpy())
        assert np.all(error <= white + bias + 1e-5)
        worst = np.maximum(worst, error.max(axis=0))
    s = task.layout.slices()
    for exact in ("wheel_contact", "goal_command", "previous_action"):
        assert np.all(worst[s[exact]] == 0.0), exact
    for noisy in ("base_angular_velocity", "projected_gravity", "height_scan"):
        assert worst[s[noisy]].min() > 0.2 * (white + bias)[s[noisy]].min(), noisy


def test_sensing_delay_reads_the_previous_step(tmp_path):
    """A one-period delay with no noise: each world reads either this step's exact observation or the last one's."""
    exact = TermNoise(0.0, 0.0)
    sensing = SensingNoise(wheel_speed=exact, base_linear_velocity=exact, base_angular_velocity=exact,
                           projected_gravity=exact, terrain=exact, delay_max=1)  # fmt: skip
    task = StairTask(
        StairTaskConfig(world_count=16, device="cpu", terrain="flat", sensing=sensing, terrain_dir=tmp_path)
    )
    task.reset()
    drive = torch.zeros(16, 6)
    drive[:, 2:4] = 0.5  # the wheels speed up: consecutive observations differ
    previous = task.exact_observation.numpy().copy()
    delay = task.observation_delay.numpy().copy()
    assert set(delay) == {0, 1}
    for _ in range(4):
        task.step(drive)
        now = task.exact_observation.numpy().copy()
        expected = np.where(delay[:, None] == 1, previous, now)
        running = task.episode_step.numpy() > 0
        np.testing.assert_allclose(task.obs_t.numpy()[running], expected[running], atol=1e-6)
        previous = now


def base_positions(task) -> np.ndarray:
    return task.sim.state.physics.body_q.numpy()[task.sim.index.base_body.numpy(), :3]


def test_reset_and_step_shapes_and_values(task):
    obs, info = task.reset()
    assert obs.shape == (WORLDS, 58) and obs.dtype == torch.float32 and info == {}
    s = task.layout.slices()
    np.testing.assert_allclose(obs[:, s["projected_gravity"]].cpu().numpy(), [[0, 0, -1]] * WORLDS, atol=1e-4)
    np.testing.assert_allclose(torch.linalg.norm(obs[:, s["goal_command"]][:, :2], dim=1).cpu(), 1.0, atol=1e-4)
    assert torch.all(obs[:, s["previous_action"]] == 0)
    # Spawned 1.5 cm above resting: the scan reads base height over the platform, about rest height.
    scan = obs[:, s["height_scan"]].cpu().numpy()
    assert np.all((scan > 0.0) & (scan < 0.2))
    generator = torch.Generator().manual_seed(0)
    for _ in range(12):
        action = (torch.rand(WORLDS, 6, generator=generator) * 2.4 - 1.2).to(obs.device)  # beyond [-1, 1] too
        obs, reward, terminated, truncated, info = task.step(action)
        assert torch.isfinite(obs).all() and torch.isfinite(reward).all()
    assert reward.shape == terminated.shape == truncated.shape == (WORLDS,)
    assert terminated.dtype == truncated.dtype == torch.bool
    done = (terminated | truncated).cpu()
    expected = action.clamp(-1, 1).cpu()
    expected[done] = 0.0  # restarted worlds see a zero previous action
    torch.testing.assert_close(obs[:, s["previous_action"]].cpu(), expected)
    assert "time_outs" in info


def test_resets_touch_only_finished_worlds(task):
    task.reset()
    still = torch.zeros(WORLDS, 6, device=task.obs_t.device)
    for _ in range(3):
        task.step(still)
    before = base_positions(task)
    steps_before = task.episode_step.numpy().copy()
    goal = task.goal.numpy()
    goal[1, :2] = before[1, :2]  # world 1 is standing on its goal
    task.goal.assign(goal)
    _, reward, terminated, truncated, _ = task.step(still)
    assert terminated.cpu().tolist() == [False, True, False, False] and not truncated.any()
    assert task.last_reason.numpy()[1] == GOAL
    assert reward[1].item() > 9.0  # the +10 terminal reward, weighted 1
    after = base_positions(task)
    others = [0, 2, 3]
    assert np.all(np.linalg.norm(after[others] - before[others], axis=1) < 0.01)  # at rest: barely moved
    np.testing.assert_array_equal(task.episode_step.numpy()[others], steps_before[others] + 1)
    assert task.episode_step.numpy()[1] == 0
    spawn = task.spawn_position.numpy()[1]
    np.testing.assert_allclose(after[1], spawn, atol=1e-4)  # world 1 restarted at its new spawn


def test_timeouts_are_reported_as_truncations(task):
    task.reset()
    still = torch.zeros(WORLDS, 6, device=task.obs_t.device)
    task.episode_statistics(clear=True)
    for _ in range(task.max_episode_steps - 1):
        _, _, terminated, truncated, _ = task.step(still)
        assert not truncated.any()
    _, _, terminated, truncated, info = task.step(still)
    assert truncated.all() and not terminated.any()
    assert torch.equal(info["time_outs"], truncated)
    assert np.all(task.last_reason.numpy() == TIMEOUT)
    stats = task.episode_statistics()
    assert stats["episodes"] == WORLDS and stats["timeout_rate"] == 1.0
    assert stats["length_s"] == pytest.approx(EPISODE_S)
    assert stats["energy_j"] > 0.0  # wheel loops and idle rotors draw power


def test_a_non_finite_world_is_reset_and_counted(task):
    task.reset()
    still = torch.zeros(WORLDS, 6, device=task.obs_t.device)
    task.step(still)
    task.episode_statistics(clear=True)
    state = task.sim.state.physics
    q = state.joint_q.numpy()
    q[task.sim.index.free_q_start[2] : task.sim.index.free_q_start[2] + 3] = np.nan
    state.joint_q.assign(q)
    body_q = state.body_q.numpy()
    body_q[task.sim.index.base_body.numpy()[2]] = np.nan
    state.body_q.assign(body_q)
    obs, reward, terminated, truncated, _ = task.step(still)
    assert terminated.cpu().tolist() == [False, False, True, False]
    assert task.last_reason.numpy()[2] == NON_FINITE
    assert torch.isfinite(obs).all() and torch.isfinite(reward).all()
    assert task.episode_statistics()["non_finite"] == 1
    for _ in range(3):  # and it stays healthy
        obs, *_ = task.step(still)
    assert torch.isfinite(obs).all()


def test_randomization_is_written_into_the_model(task):
    task.reset()
    factor = task.sim.model.body_mass.numpy() / task.randomizer.nominal_mass.numpy()
    assert factor.min() >= 0.8 - 1e-6 and factor.max() <= 1.2 + 1e-6 and factor.std() > 0.01
    thrust = task.sim.params.thrust_scale.numpy()
    assert thrust.min() >= 0.8 - 1e-6 and thrust.max() <= 1.2 + 1e-6 and thrust.std() > 0.01
    # Each factor its own draw (before 2026-12-22 one draw served a whole world): the bodies of a world differ.
    body_world = task.sim.model.body_world.numpy()
    for w in range(task.world_count):
        assert np.ptp(factor[body_world == w]) > 1e-4
    # The paper's product rule: the robot's shapes carry the pair's 0.8 x 0.8 times each world's factor, the
    # terrain 0 (MuJoCo takes the larger of a pair)
    model = task.sim.model
    mu, shape_world = model.shape_material_mu.numpy(), model.shape_world.numpy()
    assert np.all(mu[shape_world == -1] == np.float32(STATIC_SHAPE_FRICTION))
    pairs = np.array([mu[shape_world == w][0] for w in range(task.world_count)])
    assert pairs.min() >= 0.64 * 0.8 - 1e-6 and pairs.max() <= 0.64 * 1.2 + 1e-6 and np.ptp(pairs) > 1e-3


def test_bad_actions_are_refused(task):
    task.reset()
    bad = torch.zeros(WORLDS, 6, device=task.obs_t.device)
    bad[3, 4] = float("nan")
    with pytest.raises(ValueError, match=r"actions\[3, 4\] is not finite"):
        task.step(bad)
    with pytest.raises(ValueError, match="expected"):
        task.step(torch.zeros(WORLDS, 5))


def test_driving_toward_the_goal_is_rewarded(device, tmp_path):
    """Physically sensible: wheels driven along the goal direction give a positive align term. Open-loop wheels
    on the 5-inch robot, which rests on them: the paper's robot would topple without a balancing controller."""
    from dbee.sim import FIVE_INCH_ASSET

    cfg = StairTaskConfig(world_count=WORLDS, device=device, terrain="flat", terrain_dir=tmp_path,
                          asset=FIVE_INCH_ASSET)  # fmt: skip
    task = StairTask(cfg)
    task.reset()
    s = task.layout.slices()
    obs = task.obs_t
    align = []
    for _ in range(20):
        cmd = obs[:, s["goal_command"]]
        action = torch.zeros(WORLDS, 6, device=obs.device)
        turn = 0.1 * cmd[:, 2]
        action[:, 0] = 0.15 - turn
        action[:, 1] = 0.15 + turn
        obs, *_ = task.step(action)
        align.append(task.terms.numpy()[:, 0].copy())
    assert np.mean(align[-10:]) > 0.05


def test_readings_at_the_sensor_range_are_counted(task):
    """A world spun far beyond the gyro's range reads as the range (clamped) and is counted in the log."""
    task.reset()
    still = torch.zeros(WORLDS, 6, device=task.obs_t.device)
    task.step(still)
    task.episode_statistics(clear=True)
    assert set(task.episode_statistics()["at_sensor_range"].values()) == {0.0}  # cleared, nothing yet
    state = task.sim.state.physics
    qd = state.joint_qd.numpy()
    start = task.sim.index.free_qd_start[1]
    qd[start : start + 6] = [0.0, 0.0, 0.0, 0.0, 0.0, 100.0]  # [m/s, rad/s] a yaw spin beyond the gyro range
    state.joint_qd.assign(qd)
    body_qd = state.body_qd.numpy()
    body_qd[task.sim.index.base_body.numpy()[1]] = [0.0, 0.0, 0.0, 0.0, 0.0, 100.0]
    state.body_qd.assign(body_qd)
    obs, *_ = task.step(still)
    assert obs[1, 5:8].abs().max().item() == pytest.approx(34.9, rel=1e-6)  # clamped to the range
    stats = task.episode_statistics(clear=True, as_log=True)
    assert stats["/observation/at_range_base_angular_velocity"] == pytest.approx(1 / WORLDS)


def test_logs_every_few_steps(task):
    task.reset()
    still = torch.zeros(WORLDS, 6, device=task.obs_t.device)
    logged = [i for i in range(10) if "log" in task.step(still)[4]]
    assert len(logged) == 2  # log_every = 5


def test_rsl_rl_runner_learns_one_iteration(task, tmp_path):
    from dbee.tasks.rsl import RslVecEnv
    from rsl_rl.runners import OnPolicyRunner

    env = RslVecEnv(task)
    cfg = {
        "num_steps_per_env": 4, "save_interval": 100, "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 1},
        "actor": {"class_name": "MLPModel", "hidden_dims": [16], "obs_normalization": True,
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.5}},
        "critic": {"class_name": "MLPModel", "hidden_dims": [16], "obs_normalization": True},
    }  # fmt: skip
    runner = OnPolicyRunner(env, cfg, log_dir=None, device=env.device)
    before = [p.detach().clone() for p in runner.alg.actor.parameters()]
    runner.learn(num_learning_iterations=1)
    after = list(runner.alg.actor.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))


def test_paper_layout_has_23_values(device, tmp_path):
    cfg = StairTaskConfig(world_count=2, device=device, terrain="flat", observation="paper23", terrain_dir=tmp_path)
    task = StairTask(cfg)
    obs, _ = task.reset()
    assert obs.shape == (2, 23)
    obs, *_ = task.step(torch.zeros(2, 6, device=obs.device))
    assert torch.isfinite(obs).all()


def test_a_timeout_with_one_wheel_on_the_step_is_asymmetric_contact(device, tmp_path):
    """A scripted episode: world 0 placed across the single stair's edge (yawed 90 degrees, rolled so that one
    wheel rests on the 10 cm step and the other on the floor), world 1 facing the riser with both wheels on the
    floor against it; both held still until the timeout. World 0 ends as asymmetric contact (the terrain under
    its wheels differs by 10 cm > half the step), world 1 as a plain timeout."""
    from dbee.evaluation import end_reason

    height = 0.10
    cfg = StairTaskConfig(world_count=2, device=device, terrain="single_stair", stair_height=height,
                          micro_geometry=False, randomization=0.0, episode_length_s=0.06,
                          terrain_dir=tmp_path)  # fmt: skip
    task = StairTask(cfg)
    task.reset()
    sim = task.sim
    r = float(sim.robot.wheel_radius[0])
    yaw = quat_axis_angle((0, 0, 1), np.pi / 2)
    # Where the base sits relative to the axle's midpoint, in the base frame: read off an upright reset.
    everyone = wp.full(2, True, dtype=bool, device=sim.device)
    at = wp.array(np.array([[0.0, 0.0, 1.0]] * 2, np.float32), dtype=wp.vec3, device=sim.device)
    sim.reset_worlds(everyone, at, wp.array(np.array([yaw] * 2, np.float32), dtype=wp.quat, device=sim.device))
    q = sim.state.physics.body_q.numpy()
    base, wheels = sim.index.base_body.numpy(), sim.index.wheel_body.numpy()
    axle = q[wheels[0], :3]  # (2, 3): the two wheel centres [m]
    track = float(np.linalg.norm(axle[0] - axle[1]))
    offset = quat_matrix(yaw).T @ (q[base[0], :3] - axle.mean(axis=0))
    roll = -np.arcsin(height / track)  # about the base's x: lifts its right (-y) wheel by the step height
    tilted = quat_mul(yaw, quat_axis_angle((1, 0, 0), roll))
    facing = quat_axis_angle((0, 0, 1), 0.0)
    mid = [np.array([1.0, 0.0, r + 0.5 * height]), np.array([1.0 - r - 0.002, 0.0, r])]  # axle midpoints [m]
    positions = [mid[0] + quat_matrix(tilted) @ offset, mid[1] + quat_matrix(facing) @ offset]
    sim.reset_worlds(everyone, wp.array(np.array(positions, np.float32), dtype=wp.vec3, device=sim.device),
                     wp.array(np.array([tilted, facing], np.float32), dtype=wp.quat, device=sim.device))  # fmt: skip
    centres = sim.state.physics.body_q.numpy()[wheels, :3]  # (world, wheel, 3)
    lower, upper = np.argsort(centres[0, :, 2])  # world 0: one wheel centre r above the floor, one r above the step
    np.testing.assert_allclose(centres[0, [lower, upper], 2], [r, r + height], atol=1e-4)
    assert centres[0, lower, 0] < 1.0 - 0.1 and centres[0, upper, 0] > 1.0 + 0.1  # 0.12 m either side of the edge
    np.testing.assert_allclose(centres[1, :, 2], r, atol=1e-4)
    task.episode_statistics(clear=True)
    still = torch.zeros(2, 6, device=task.obs_t.device)
    for _ in range(task.max_episode_steps):
        task.step(still)
    np.testing.assert_array_equal(task.last_reason.numpy(), [TIMEOUT, TIMEOUT])
    np.testing.assert_array_equal(task.last_asymmetric.numpy(), [1, 0])
    assert [end_reason(c, a) for c, a in zip(task.last_reason.numpy(), task.last_asymmetric.numpy(), strict=True)] == [
        "asymmetric_contact", "timeout"]  # fmt: skip
    stats = task.episode_statistics()
    assert stats["timeout_rate"] == 1.0 and stats["asymmetric_contact_rate"] == 0.5


def test_progress_target_term_sums_to_the_distance_covered(device, tmp_path):
    """target_term="progress": each step's target term is the planar distance to the goal gained that step over
    progress_speed * control_dt (the first from the spawn's start distance), so driving towards the goal earns
    a positive sum equal to the distance covered over that step length. Open-loop wheels: the 5-inch robot."""
    from dbee.sim import FIVE_INCH_ASSET

    cfg = StairTaskConfig(world_count=2, device=device, terrain="flat", terrain_dir=tmp_path, randomization=0.0,
                          target_term="progress", asset=FIVE_INCH_ASSET)  # fmt: skip
    task = StairTask(cfg)
    obs, _ = task.reset()
    s = task.layout.slices()
    step_length = cfg.progress_speed * task.control_dt  # [m]
    goal = task.goal.numpy()[:, :2]
    start = task.start_distance.numpy().copy()
    targets = []
    for _ in range(15):
        cmd = obs[:, s["goal_command"]]
        action = torch.zeros(2, 6, device=obs.device)
        action[:, 0] = 0.3 - 0.1 * cmd[:, 2]
        action[:, 1] = 0.3 + 0.1 * cmd[:, 2]
        obs, _, terminated, truncated, _ = task.step(action)
        assert not (terminated | truncated).any()
        targets.append(task.terms.numpy()[:, 1].copy())
    distance = np.linalg.norm(base_positions(task)[:, :2] - goal, axis=1)
    np.testing.assert_allclose(np.sum(targets, axis=0), (start - distance) / step_length, rtol=1e-3, atol=1e-3)
    assert np.all(np.sum(targets, axis=0) > 0.5)  # it drove towards the goal


@pytest.mark.parametrize(
    "field, value",
    [("terrain", "moon"), ("world_count", 0), ("randomization", 1.5), ("supply_voltage", 0.0),
     ("supply_voltage", -11.1), ("supply_voltage", float("nan")), ("supply_voltage", float("inf")),
     ("supply_voltage", True), ("target_term", "fast"), ("progress_speed", 0.0), ("asymmetry_fraction", 0.0),
     ("asymmetry_fraction", float("nan"))],
)  # fmt: skip
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        StairTaskConfig(**{field: value})


def test_warp_views_are_zero_copy(task):
    assert task.obs_t.data_ptr() == task.observation.ptr
    assert wp.get_device(task.device).is_cuda == task.obs_t.is_cuda


def test_graph_replay_matches_eager_stepping(device, tmp_path):
    """The task step replayed as a graph (CUDA, or Warp's CPU graph) gives the eager step's observations and
    rewards (to the last bit on the CPU, to the atomics' rounding on CUDA), resets with randomisation included
    (episodes of 4 steps end inside the run)."""

    def run(graph: bool) -> list[torch.Tensor]:
        cfg = StairTaskConfig(world_count=2, device=device, terrain="flat", terrain_dir=tmp_path, seed=3,
                              episode_length_s=0.08, use_cuda_graph=graph, use_cpu_graph=graph)  # fmt: skip
        task = StairTask(cfg)
        obs, _ = task.reset()
        generator = torch.Generator().manual_seed(0)
        out = []
        for _ in range(10):
            action = (torch.rand(2, 6, generator=generator) * 2 - 1).to(obs.device)
            obs, reward, *_ = task.step(action)
            out.append(torch.cat([obs, reward[:, None]], dim=1).clone())
        assert task._stepper.captured == graph
        return out

    for eager, replayed in zip(run(graph=False), run(graph=True), strict=True):
        assert_reproduced(replayed.cpu(), eager.cpu(), device)  # CUDA: to the atomics' rounding (conftest)
