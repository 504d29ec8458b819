"""The stair task's kernels against hand computations on constructed states: each reward term, each
termination, contact sensing on a known mesh, episode sampling bounds and domain-randomisation ranges."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp
from conftest import assert_adjoints_match, quat_axis_angle, quat_matrix, quat_mul
from dbee.kernels import reward as rewards
from dbee.kernels.contact import propeller_strike, wheel_contact
from dbee.kernels.episode import randomize_world, sample_episode
from dbee.kernels.observation import assemble_observation
from dbee.kernels.reward import COLLISION, GOAL, NON_FINITE, OUT_OF_BOUNDS, RUNNING, TIMEOUT, task_reward
from dbee.kernels.surrogate import propeller_clearance

from dbee.terrain import flat

WEIGHTS = np.array([0.2, 1.0, 0.05, 0.3, 0.3, 0.1, 1.0], np.float32)
MAX_STEPS = 100


def reward_case(
    device, pose, velocity, goal, goal_cmd, energy_step, start_distance=2.0, strike=0, step=0,
    distance_before=0.0, target_form=rewards.TARGET_LEVEL, progress_step=0.04, with_distance=False,
):  # fmt: skip
    """Run task_reward on one world; ``pose`` = (p, q xyzw), ``velocity`` = (v, w) world frame.
    ``with_distance``: the planar distance the kernel writes for the next step is returned last."""

    def arr(values, dtype):
        return wp.array(np.asarray(values, np.float32), dtype=dtype, device=device)

    n = 1
    outs = [wp.zeros(n, dtype=float, device=device), wp.zeros((n, 7), dtype=float, device=device)]
    outs += [wp.zeros(n, dtype=int, device=device), wp.zeros(n, dtype=bool, device=device)]
    outs += [wp.zeros(n, dtype=bool, device=device), wp.zeros(n, dtype=int, device=device)]
    outs += [wp.zeros(n, dtype=float, device=device)]
    wp.launch(
        task_reward,
        dim=n,
        inputs=[
            arr([[*pose[0], *pose[1]]], wp.transform), arr([[*velocity[0], *velocity[1]]], wp.spatial_vector),
            wp.zeros(1, dtype=int, device=device), arr([goal], wp.vec3), arr([[0, 0, 0]], wp.vec3),
            arr([start_distance], float), arr([goal_cmd], float).reshape((1, 3)), arr([1.0 + energy_step], float),
            arr([1.0], float), arr([distance_before], float), wp.array([strike], dtype=int, device=device),
            wp.array([step], dtype=int, device=device), arr(WEIGHTS, float), MAX_STEPS, 0.2, 3.0, 10.0, 10.0,
            2.0, 20.0, 3.0, 3.0, 7.0, target_form, progress_step,
        ],
        outputs=outs,
        device=device,
    )  # fmt: skip
    reward, terms, reason, done, time_out, step_out, distance = (o.numpy()[0] for o in outs)
    out = (reward, terms, int(reason), bool(done), bool(time_out), int(step_out))
    return (*out, float(distance)) if with_distance else out


def test_each_reward_term_matches_the_hand_computation(device):
    # Yawed, pitched and rolled (a zero g_y would put sqrt|g_y| at float32 rounding noise).
    q = quat_mul(
        quat_mul(quat_axis_angle((0, 0, 1), 0.3), quat_axis_angle((0, 1, 0), 0.2)), quat_axis_angle((1, 0, 0), 0.1)
    )
    R = quat_matrix(q)
    v_world = np.array([1.5, 0.8, 0.4])
    goal_cmd = np.array([0.6, 0.8, 0.8])
    p = np.array([1.0, 0.5, 0.1])
    goal = np.array([2.0, 1.5, 0.0])
    reward, terms, reason, done, time_out, step = reward_case(
        device, (p, q), (v_world, (0, 0, 0)), goal, goal_cmd, energy_step=3.0, start_distance=2.5, step=10
    )
    v_b = R.T @ v_world
    g_b = R.T @ np.array([0, 0, -1.0])
    vxy = math.hypot(v_b[0], v_b[1])
    expected = [
        (v_b[0] * 0.6 + v_b[1] * 0.8) / vxy * min(vxy / 2.0, 1.0),
        math.exp(-np.sum((p[:2] - goal[:2]) ** 2) / 2.5**2),
        math.exp(-3.0 / 20.0) - 1.0,
        -0.8,
        math.exp(-3 * math.sqrt(abs(g_b[0])) - 7 * math.sqrt(abs(g_b[1]))) - 1.0,
        0.0,  # |v| = 1.75 m/s is below the 3 m/s limit
        0.0,
    ]
    np.testing.assert_allclose(terms, expected, rtol=1e-5, atol=1e-6)
    assert reward == pytest.approx(float(WEIGHTS @ np.array(expected)), rel=1e-5)
    assert (reason, done, time_out, step) == (RUNNING, False, False, 11)
    # Over the speed limit the speed term is exp(-(|v| - 3)^2) - 1.
    _, terms, *_ = reward_case(device, (p, q), ((4.0, 0, 0), (0, 0, 0)), goal, goal_cmd, 0.0)
    assert terms[5] == pytest.approx(math.exp(-1.0) - 1.0, rel=1e-5)


def test_progress_target_term_is_the_distance_gained_per_step(device):
    """The progress form: (d_before - d) / progress_step, clipped to [-1, 1]; at an episode's first step
    d_before is the spawn's start distance; the kernel hands the planar distance on to the next step."""
    p, goal = np.array([1.0, 0.5, 0.3]), np.array([2.0, 1.5, 0.0])
    d = math.hypot(1.0, 1.0)
    common = dict(pose=(p, (0, 0, 0, 1)), velocity=((0, 0, 0), (0, 0, 0)), goal=goal, goal_cmd=(1, 0, 0))
    reward, terms, *_, handed_on = reward_case(
        device, **common, energy_step=0.0, step=10, distance_before=d + 0.01, target_form=rewards.TARGET_PROGRESS,
        progress_step=0.04, with_distance=True,
    )  # fmt: skip
    assert terms[1] == pytest.approx(0.01 / 0.04, rel=1e-4)
    assert reward == pytest.approx(float(WEIGHTS @ terms), rel=1e-5)
    assert handed_on == pytest.approx(d, rel=1e-6)
    # Moving away costs the same; a jump larger than progress_step is clipped.
    _, terms, *_ = reward_case(device, **common, energy_step=0.0, step=10, distance_before=d - 0.01,
                               target_form=rewards.TARGET_PROGRESS)  # fmt: skip
    assert terms[1] == pytest.approx(-0.25, rel=1e-4)
    _, terms, *_ = reward_case(device, **common, energy_step=0.0, step=10, distance_before=d + 1.0,
                               target_form=rewards.TARGET_PROGRESS)  # fmt: skip
    assert terms[1] == pytest.approx(1.0)
    # First step of an episode (episode_step_in 0): measured from the start distance, not distance_before.
    _, terms, *_ = reward_case(device, **common, energy_step=0.0, step=0, start_distance=d + 0.02,
                               distance_before=99.0, target_form=rewards.TARGET_PROGRESS)  # fmt: skip
    assert terms[1] == pytest.approx(0.5, rel=1e-3)
    # The level form ignores distance_before.
    _, terms, *_ = reward_case(device, **common, energy_step=0.0, step=10, distance_before=99.0, start_distance=2.5)
    assert terms[1] == pytest.approx(math.exp(-(d**2) / 2.5**2), rel=1e-5)


@pytest.mark.parametrize(
    "case, expected",
    [
        (dict(p=(1.9, 1.4, 0.1)), (GOAL, 10.0, False)),
        (dict(strike=1), (COLLISION, -10.0, False)),
        (dict(p=(0.0, 0.0, 3.5)), (OUT_OF_BOUNDS, -10.0, False)),
        (dict(p=(10.5, 0.0, 0.1)), (OUT_OF_BOUNDS, -10.0, False)),
        (dict(p=(0.0, -10.5, 0.1)), (OUT_OF_BOUNDS, -10.0, False)),
        (dict(step=MAX_STEPS - 1), (TIMEOUT, 0.0, True)),
    ],
)
def test_each_termination(device, case, expected):
    p = case.get("p", (0.0, 0.0, 0.1))
    _, terms, reason, done, time_out, _ = reward_case(
        device, (p, (0, 0, 0, 1)), ((0, 0, 0), (0, 0, 0)), (2.0, 1.5, 0.0), (1, 0, 0), 0.0,
        strike=case.get("strike", 0), step=case.get("step", 0),
    )  # fmt: skip
    assert (reason, terms[6], time_out) == expected
    assert done


def test_non_finite_state_ends_the_episode_with_zero_reward(device):
    reward, terms, reason, done, time_out, _ = reward_case(
        device, ((math.nan, 0, 0.1), (0, 0, 0, 1)), ((0, 0, 0), (0, 0, 0)), (2, 0, 0), (1, 0, 0), 0.0
    )
    assert (reason, done, time_out, reward) == (NON_FINITE, True, False, 0.0)
    assert np.all(terms == 0.0)


@pytest.fixture(scope="module")
def flat_mesh(device):
    vertices, triangles = flat().mesh()
    return wp.Mesh(
        points=wp.array(vertices.astype(np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(triangles.astype(np.int32).ravel(), dtype=int, device=device),
    )


def test_wheel_contact_flags_and_history(device, flat_mesh):
    r = 0.03
    heights = [[r, r + 0.02], [r + 0.004, r - 0.002]]  # (world, wheel) centre heights over z = 0

    def body_q(hs):
        return wp.array(
            np.array([[0, 0, h, 0, 0, 0, 1] for h in np.ravel(hs)], np.float32), dtype=wp.transform, device=device
        )

    wheels = wp.array(np.arange(4, dtype=np.int32).reshape(2, 2), dtype=int, device=device)
    radius = wp.array([r, r], dtype=float, device=device)
    bits = wp.zeros((2, 2), dtype=int, device=device)
    flag = wp.zeros((2, 2), dtype=float, device=device)
    restart = wp.zeros(2, dtype=bool, device=device)

    def run(hs, restart_arr=restart):
        wp.launch(wheel_contact, dim=(2, 2), inputs=[flat_mesh.id, body_q(hs), wheels, radius, restart_arr, 0.005, 3],
                  outputs=[bits, flag], device=device)  # fmt: skip
        return flag.numpy()

    np.testing.assert_array_equal(run(heights), [[1, 0], [1, 1]])
    lifted = [[0.5, 0.5], [0.5, 0.5]]
    np.testing.assert_array_equal(run(lifted), [[1, 0], [1, 1]])  # held for the 3-step history
    run(lifted)
    np.testing.assert_array_equal(run(lifted), [[0, 0], [0, 0]])
    run(heights)
    fresh = wp.array([True, False], dtype=bool, device=device)
    np.testing.assert_array_equal(run(lifted, fresh), [[0, 0], [1, 1]])  # a restarted world forgets


def test_propeller_strike_on_a_known_plane(device, flat_mesh):
    hub = (0.0, 0.0, 0.03)
    radius = 0.0635
    # World 0: arms level 0.2 m up (no strike). World 1: arm 0 rolled 90 deg about x with its hub at
    # 0.06 m, so the rim reaches 0.06 - 0.0635 < 0 (strike). World 2: level at hub height 0.001 m.
    rolled = quat_axis_angle((1, 0, 0), math.pi / 2)
    poses = [
        [0, 0, 0.2, 0, 0, 0, 1], [0, 0.3, 0.2, 0, 0, 0, 1],
        [0, 0, 0.06 - 0.03, *rolled], [0, 0.3, 0.2, 0, 0, 0, 1],
        [0, 0, 0.001 - 0.03, 0, 0, 0, 1], [0, 0.3, 0.2, 0, 0, 0, 1],
    ]  # fmt: skip
    body_q = wp.array(np.array(poses, np.float32), dtype=wp.transform, device=device)
    arms = wp.array(np.arange(6, dtype=np.int32).reshape(3, 2), dtype=int, device=device)
    strike = wp.zeros(3, dtype=int, device=device)
    wp.launch(
        propeller_strike,
        dim=3,
        inputs=[flat_mesh.id, body_q, arms, wp.array([hub, hub], dtype=wp.vec3, device=device),
                wp.array([radius, radius], dtype=float, device=device), 8, 0.003, 0.2],
        outputs=[strike],
        device=device,
    )  # fmt: skip
    np.testing.assert_array_equal(strike.numpy(), [0, 1, 1])


def clearance_inputs(device, poses, rim=8, margin=0.003, width=0.005, penalty=-10.0) -> list:
    """propeller_clearance's inputs after the terrain: ``poses`` (2 per world), the task's propeller geometry."""
    hub, radius = (0.0, 0.0, 0.03), 0.0635
    n = len(poses) // 2
    return [
        wp.array(np.array(poses, np.float32), dtype=wp.transform, device=device, requires_grad=True),
        wp.array(np.arange(2 * n, dtype=np.int32).reshape(n, 2), dtype=int, device=device),
        wp.array([hub, hub], dtype=wp.vec3, device=device), wp.array([radius, radius], dtype=float, device=device),
        0, rim, margin, width, penalty,
    ]  # fmt: skip


def test_propeller_clearance_on_a_known_plane(device, flat_mesh):
    """Each of the 18 propeller points adds penalty * sigmoid((margin - d) / width); a disc far up adds ~0."""
    h, margin, width = 0.01, 0.003, 0.005
    level_low = [0, 0, h - 0.03, 0, 0, 0, 1]  # arm frame 3 cm below its hub: the disc lies at height h
    up = [0, 0.3, 0.2, 0, 0, 0, 1]
    inputs = clearance_inputs(device, [up, up, level_low, up])
    rewards = wp.full((1, 2), 1.0, dtype=float, device=device)
    wp.launch(propeller_clearance, dim=(2, 18), inputs=[flat_mesh.id, *inputs], outputs=[rewards], device=device)
    per_point = -10.0 / (1.0 + math.exp(-(margin - h) / width))
    far = -10.0 / (1.0 + math.exp(12.0))  # beyond margin + 12 width: the distance query's cut-off
    expected = [1.0 + 18 * far, 1.0 + 9 * per_point + 9 * far]  # added to what the rewards held
    np.testing.assert_allclose(rewards.numpy()[0], expected, rtol=1e-5, atol=1e-6)


def test_propeller_clearance_adjoint_matches_finite_differences(device, flat_mesh):
    # A disc rolled 0.3 rad with its lower rim ~1 cm up (inside the sigmoid's band), and a level one at 1.5 cm.
    rolled = [0, 0, 0.0, *quat_axis_angle((1, 0.2, 0), 0.3)]
    level = [0, 0.3, 0.015 - 0.03, 0, 0, 0, 1]
    inputs = clearance_inputs(device, [rolled, level])
    rewards = wp.zeros((1, 1), dtype=float, device=device, requires_grad=True)
    assert_adjoints_match(propeller_clearance, (1, 18), [flat_mesh.id, *inputs], [rewards], {"body_q": 5e-4},
                          ["rewards"], device, atol=2e-3)  # fmt: skip


def run_sampling(device, n, reason, level, episode_count, goal_distance=0.0, heading=math.nan, levels=4):
    origins = np.zeros((levels, 2, 3), np.float32)
    origins[:, :, 0] = np.arange(levels)[:, None] * 10.0
    origins[:, :, 1] = np.arange(2)[None, :] * 10.0
    origins[:, :, 2] = -0.2
    arrays = dict(
        level=wp.array(np.asarray(level, np.int32), dtype=int, device=device),
        variation=wp.zeros(n, dtype=int, device=device),
        episode_count=wp.array(np.asarray(episode_count, np.int32), dtype=int, device=device),
        episode_step=wp.full(n, 7, dtype=int, device=device),
        tile_origin=wp.zeros(n, dtype=wp.vec3, device=device),
        spawn_position=wp.zeros(n, dtype=wp.vec3, device=device),
        spawn_orientation=wp.zeros(n, dtype=wp.quat, device=device),
        goal=wp.zeros(n, dtype=wp.vec3, device=device),
        start_distance=wp.zeros(n, dtype=float, device=device),
    )
    body_q = np.zeros((n, 7), np.float32)
    body_q[:, 6] = 1.0
    body_q[:, :2] = [2.0, 0.0]  # where episodes ended: 2 m from a goal at the origin, started 3 m away
    wp.launch(
        sample_episode,
        dim=n,
        inputs=[
            wp.full(n, True, dtype=bool, device=device),
            wp.array(np.asarray(reason, np.int32), dtype=int, device=device),
            wp.array(body_q, dtype=wp.transform, device=device), wp.array(np.arange(n, dtype=np.int32), dtype=int,
            device=device), wp.zeros(n, dtype=wp.vec3, device=device), wp.full(n, 3.0, dtype=float, device=device),
            wp.array(origins, dtype=wp.vec3, device=device), wp.zeros(1, dtype=int, device=device), 123, 1, 1.3,
            0.05, 1, heading, goal_distance, 0.5, 10.0, 4.5,
        ],
        outputs=list(arrays.values()),
        device=device,
    )  # fmt: skip
    return {k: v.numpy() for k, v in arrays.items()}, origins


def test_sampled_episodes_respect_the_curriculum_and_the_tile(device):
    n = 512
    k = np.repeat([0, 3, 50, 1000], n // 4)
    out, origins = run_sampling(device, n, reason=[RUNNING] * n, level=np.full(n, 1), episode_count=k)
    assert np.all(out["episode_step"] == 0) and np.array_equal(out["episode_count"], k)  # RUNNING: not an ending
    o = origins[out["level"], out["variation"]]
    assert np.all(np.abs(out["spawn_position"][:, :2] - o[:, :2]) <= 1.3 + 1e-6)
    np.testing.assert_allclose(out["spawn_position"][:, 2], o[:, 2] + 0.05, atol=1e-6)
    d = np.linalg.norm(out["goal"][:, :2] - out["spawn_position"][:, :2], axis=1)
    np.testing.assert_allclose(d, out["start_distance"], atol=1e-4)
    upper = 10.0 * np.exp(-1.0 / (k + 1.0))
    assert np.all(d >= 0.5 - 1e-5) and np.all(d <= upper + 1e-5)
    assert np.all(np.max(np.abs(out["goal"][:, :2] - o[:, :2]), axis=1) <= 4.5 + 1e-4)
    # Below the tile limit the distance is the paper's uniform draw: early episodes spread over [0.5, 3.68].
    early = d[k == 0]
    assert early.min() >= 0.5 - 1e-5 and early.max() > 3.0
    np.testing.assert_allclose(np.linalg.norm(out["spawn_orientation"], axis=1), 1.0, atol=1e-5)


def test_terrain_curriculum_moves_levels(device):
    reasons = [GOAL, GOAL, TIMEOUT, COLLISION, TIMEOUT, NON_FINITE]
    levels = [1, 3, 2, 0, 2, 2]
    out, _ = run_sampling(device, 6, reasons, levels, episode_count=[5] * 6)
    new = out["level"]
    assert new[0] == 2  # success: up
    assert 0 <= new[1] < 4  # success on the top level: a random level
    assert new[2] == 1 and new[3] == 0  # ended 2 m from a goal 3 m away (> half): down, floored at 0
    assert new[5] == 2  # non-finite endings keep their level
    np.testing.assert_array_equal(out["episode_count"], [6] * 6)  # every ending counts for the distance curriculum


def test_fixed_goal_heading_and_distance(device):
    out, _ = run_sampling(device, 8, [RUNNING] * 8, [0] * 8, [0] * 8, goal_distance=2.0, heading=0.0)
    delta = out["goal"][:, :2] - out["spawn_position"][:, :2]
    np.testing.assert_allclose(delta, np.tile([2.0, 0.0], (8, 1)), atol=1e-5)


def test_randomization_stays_in_range(device):
    n, bodies, shapes = 64, 5, 6
    mass = np.linspace(0.01, 0.3, n * bodies).astype(np.float32)
    inertia = np.tile(np.diag([1e-4, 2e-4, 3e-4]).astype(np.float32), (n * bodies, 1, 1))
    mu = np.full(n * shapes + 3, 0.8, np.float32)
    out = dict(
        body_mass=wp.zeros(n * bodies, dtype=float, device=device),
        body_inv_mass=wp.zeros(n * bodies, dtype=float, device=device),
        body_inertia=wp.zeros(n * bodies, dtype=wp.mat33, device=device),
        body_inv_inertia=wp.zeros(n * bodies, dtype=wp.mat33, device=device),
        shape_friction=wp.array(mu, dtype=float, device=device),
        thrust_scale=wp.zeros((n, 2), dtype=float, device=device),
        servo_speed_limit=wp.zeros((n, 2), dtype=float, device=device),
    )
    mask = np.ones(n, bool)
    mask[0] = False
    wp.launch(
        randomize_world,
        dim=n,
        inputs=[
            wp.array(mask, dtype=bool, device=device), wp.zeros(1, dtype=int, device=device),
            wp.array(np.arange(n * bodies, dtype=np.int32).reshape(n, bodies), dtype=int, device=device),
            wp.array(np.arange(n * shapes, dtype=np.int32).reshape(n, shapes), dtype=int, device=device),
            wp.array(mass, dtype=float, device=device), wp.array(inertia, dtype=wp.mat33, device=device),
            wp.array(mu, dtype=float, device=device), wp.array([6.0, 6.0], dtype=float, device=device), 5, 0.2,
        ],
        outputs=list(out.values()),
        device=device,
    )  # fmt: skip
    got = {k: v.numpy() for k, v in out.items()}
    f = got["body_mass"].reshape(n, bodies)[1:] / mass.reshape(n, bodies)[1:]
    assert f.min() >= 0.8 - 1e-6 and f.max() <= 1.2 + 1e-6 and f.std() > 0.05
    np.testing.assert_allclose(
        got["body_inv_mass"].reshape(n, bodies)[1:] * got["body_mass"].reshape(n, bodies)[1:], 1.0, rtol=1e-5
    )
    fi = got["body_inertia"][bodies:, 1, 1] / 2e-4
    np.testing.assert_allclose(fi, f.ravel(), rtol=1e-5)  # inertia scales with its body's mass
    np.testing.assert_allclose(
        got["body_inv_inertia"][bodies:, 2, 2] * got["body_inertia"][bodies:, 2, 2], 1.0, rtol=1e-5
    )
    mu_w = got["shape_friction"][: n * shapes].reshape(n, shapes)
    assert np.all(mu_w[0] == 0.8)  # unmasked world untouched
    assert np.all(np.ptp(mu_w[1:], axis=1) < 1e-7)  # one friction factor per world
    assert mu_w[1:].min() >= 0.64 - 1e-6 and mu_w[1:].max() <= 0.96 + 1e-6
    assert np.all(got["shape_friction"][n * shapes :] == 0.8)  # terrain shapes untouched
    for key, nominal in (("thrust_scale", 1.0), ("servo_speed_limit", 6.0)):
        ratio = got[key][1:] / nominal
        assert ratio.min() >= 0.8 - 1e-6 and ratio.max() <= 1.2 + 1e-6
        assert np.all(got[key][0] == 0.0)
    # Every factor is its own draw: the bodies of one world differ, and across worlds the base's mass factor
    # says nothing of the friction's or of either rotor's (63 worlds: |r| < 0.4 holds far beyond chance here).
    assert np.all(np.ptp(f, axis=1) > 1e-4)
    thrust = got["thrust_scale"][1:]
    assert np.all(np.abs(thrust[:, 0] - thrust[:, 1]) > 1e-6)
    for other in (mu_w[1:, 0] / 0.8, thrust[:, 0], thrust[:, 1], got["servo_speed_limit"][1:, 0] / 6.0):
        assert abs(np.corrcoef(f[:, 0], other)[0, 1]) < 0.4


def _observe(device, q, v, w, wheel_speed, limits=(600.0, 10.0, 34.9)) -> np.ndarray:
    heights = np.arange(36, dtype=np.float32).reshape(1, 36) / 100

    def arr(values, dtype=float):
        return wp.array(np.asarray(values, np.float32), dtype=dtype, device=device)

    obs = wp.zeros((1, 58), dtype=float, device=device)
    wp.launch(
        assemble_observation,
        dim=1,
        inputs=[arr([[0, 0, 0, *q]], wp.transform), arr([[*v, *w]], wp.spatial_vector), wp.zeros(1, dtype=int,
                device=device), arr([wheel_speed]), arr([[1.0, 0.0]]), arr([[0.6, 0.8, 0.5]]), arr(heights),
                arr([[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]]), *limits],
        outputs=[obs],
        device=device,
    )  # fmt: skip
    return obs.numpy()[0]


def test_observation_saturates_at_the_sensor_ranges(device):
    """A blown-up state reads as the sensor's full scale, sign kept; NaN stays NaN for the finiteness checks."""
    from dbee.observation import SENSOR_LIMITS, ObservationLayout

    layout = ObservationLayout()
    assert layout.limits_args() == (SENSOR_LIMITS.wheel_speed, SENSOR_LIMITS.linear_speed,
                                    SENSOR_LIMITS.angular_speed)  # fmt: skip
    identity = (0.0, 0.0, 0.0, 1.0)
    got = _observe(device, identity, [50.0, -0.5, -80.0], [4000.0, -3.0, -1.0e6], [900.0, -20.0],
                   limits=layout.limits_args())  # fmt: skip
    np.testing.assert_allclose(got[0:2], [600.0, -20.0])
    np.testing.assert_allclose(got[2:5], [10.0, -0.5, -10.0])
    np.testing.assert_allclose(got[5:8], [34.9, -3.0, -34.9], rtol=1e-6)
    got = _observe(device, identity, [np.nan, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0])
    assert np.isnan(got[2])
    assert [d["limit"] for d in layout.describe()][:3] == [600.0, 10.0, 34.9]
    off = ObservationLayout(saturate=False)  # the ablation: nothing clamped, nothing recorded
    got = _observe(device, identity, [50.0, 0.0, 0.0], [4000.0, 0.0, 0.0], [900.0, 0.0], limits=off.limits_args())
    np.testing.assert_allclose(got[[0, 2, 5]], [900.0, 50.0, 4000.0])
    assert [d["limit"] for d in off.describe()][:3] == [None, None, None]


def test_observation_order(device):
    q = quat_axis_angle((0, 1, 0), 0.3)
    R = quat_matrix(q)
    v, w = np.array([0.5, -0.2, 0.1]), np.array([0.1, 0.2, -0.3])
    heights = np.arange(36, dtype=np.float32).reshape(1, 36) / 100
    got = _observe(device, q, v, w, [3.0, -4.0])
    expected = np.concatenate(
        [
            [3.0, -4.0],
            R.T @ v,
            R.T @ w,
            R.T @ [0, 0, -1.0],
            [1.0, 0.0],
            [0.6, 0.8, 0.5],
            heights[0],
            np.arange(1, 7) / 10,
        ]
    )
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
