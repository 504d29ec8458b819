"""Terrain layouts (issue 38, issue 41's protocol): the per-world pyramid collides per world and behaves as the shared
grid's same tile does.

The layouts are built on the same tile (one pyramid at ``DIFFICULTY``, the same micro-geometry seed): the shared
grid of one level in world -1, the per-world layout's copy in every world, and a per-world grid of one level (the
same copy, rewritten at every episode start). Fixed scripted episodes then run on each: a drive into a riser (the
decoupled controller, Decouple-1, balancing and driving towards a goal beyond the platform's edge), a hop (both
rotors at full thrust for ``HOP_STEPS`` control steps, then off) and a propeller strike (the wheels driven with no
thrust: the wheels' reaction torque topples the inverted-pendulum robot). Riser crossings, wheel contact flags and
strikes must agree within ``FLAG_TOLERANCE`` and ``STRIKE_TOLERANCE_STEPS``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import warp as wp
from dbee.tasks.stair import PAPER_PYRAMID_DIFFICULTY, StairTask, StairTaskConfig

from dbee.baseline import DECOUPLE_1, DecoupledController
from dbee.sim import mujoco_contact_pairs

DIFFICULTY = 0.01  # [-] 0.0117 m risers, the range's bottom: Decouple-1 drives over them on its wheels
SPAWN_X = 1.3  # [m] the drive starts 0.5 m before the platform's first riser (platform half-width 1.8 m)
GOAL_X = 4.0  # [m] beyond the three rings, on the border
HOP_STEPS = 10  # [control steps] 0.2 s of full thrust
CONTROL_STEPS = 200  # [control steps] 4 s per scripted episode
EPISODE_S = 10.0  # [s] longer than the script: no timeout inside it
FLAG_TOLERANCE = 0.02  # [-] fraction of (step, wheel) samples whose contact flag may differ between the layouts
STRIKE_TOLERANCE_STEPS = 2  # [control steps] between the layouts' first strikes
DRIVE, HOP, STRIKE = 0, 1, 2  # the scripted worlds


def make_task(layout: str, device: str, folder) -> StairTask:
    levels = {"terrain_levels": 1, "terrain_variations": 1} if layout != "per_world" else {}
    cfg = StairTaskConfig(world_count=3, device=device, terrain_layout=layout, pyramid_difficulty=DIFFICULTY,
                          bumps_per_tile=4, episode_length_s=EPISODE_S, terrain_dir=folder, **levels)  # fmt: skip
    return StairTask(cfg)


def riser_crossings(task: StairTask, xy: np.ndarray) -> int:
    """How often the terrain level under the base changes along the path ``xy`` (steps, 2) [m]: one per riser."""
    h = task.level_step_height[0]
    level = np.round(task.terrain.height_at(xy) / h)
    return int(np.count_nonzero(np.diff(level)))


def scripted_episodes(task: StairTask) -> dict[str, np.ndarray]:
    """Run the three scripted worlds for CONTROL_STEPS; per step: base xy (steps, 3, 2) [m], wheel flags (steps, 3,
    2), strike (steps, 3) and end reason (steps, 3)."""
    task.reset()
    n = task.world_count
    spawn = np.tile([SPAWN_X, 0.0, task.tile_origins.numpy()[0, 0, 2] + task.rest_height], (n, 1))
    spawn[HOP, 1], spawn[STRIKE, 1] = 1.0, -1.0  # side by side on the platform, all facing +x
    task.spawn_position.assign(spawn.astype(np.float32))
    task.spawn_orientation.assign(np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)).astype(np.float32))
    task.goal.assign(np.column_stack([np.full(n, GOAL_X), spawn[:, 1], spawn[:, 2]]).astype(np.float32))
    everyone = wp.full(n, True, dtype=bool, device=task.device)
    task.sim.reset_worlds(everyone, task.spawn_position, task.spawn_orientation)
    task._observe(everyone)
    controller = DecoupledController(DECOUPLE_1, task.layout, n, device=task.obs_t.device, robot=task.sim.robot)
    obs = task.obs_t
    record = {"xy": [], "flag": [], "strike": [], "reason": []}
    for t in range(CONTROL_STEPS):
        action = controller(obs).clone()
        action[HOP] = torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0, 1.0] if t < HOP_STEPS else [0.0] * 6)
        action[STRIKE] = torch.tensor([0.3, 0.3, 0.0, 0.0, 0.0, 0.0])
        obs, *_ = task.step(action)
        base = task.sim.state.physics.body_q.numpy()[task.sim.index.base_body.numpy()]
        record["xy"].append(base[:, :2].copy())
        record["flag"].append(task.wheel_flag.numpy().copy())
        record["strike"].append(task.strike.numpy().copy())
        record["reason"].append(task.reason.numpy().copy())
    return {k: np.stack(v) for k, v in record.items()}


@pytest.fixture(scope="module")
def layouts(tmp_path_factory):
    out = {}
    for layout in ("shared_grid", "per_world", "per_world_grid"):
        task = make_task(layout, "cpu", tmp_path_factory.mktemp(layout))
        out[layout] = (task, mujoco_contact_pairs(task.sim), scripted_episodes(task))
    return out


def test_per_world_terrain_belongs_to_each_world(layouts):
    """Newton: the per-world tile's shapes are static shapes of worlds 0..N-1 (none in world -1), the shared one's
    all in world -1; MuJoCo-Warp tests 5 robot geoms x the boxes of one world in every world (the shared one-tile
    grid's 21, the per-world tile's 21 + its 4-box skirt), wherever the boxes sit."""
    (shared, shared_pairs, _), (per_world, pairs, _) = layouts["shared_grid"], layouts["per_world"]
    model = per_world.sim.model
    static = model.shape_body.numpy() < 0
    worlds, counts = np.unique(model.shape_world.numpy()[static], return_counts=True)
    boxes = len(per_world.terrain.centers)
    assert boxes == len(shared.terrain.centers) + 4  # the skirt
    assert worlds.tolist() == list(range(per_world.world_count)) and np.all(counts == boxes)
    shared_static = shared.sim.model.shape_body.numpy() < 0
    assert np.all(shared.sim.model.shape_world.numpy()[shared_static] == -1)
    for task, p in ((shared, shared_pairs), (per_world, pairs)):
        boxes = len(task.terrain.centers)
        assert p["geoms"] - p["static_geoms"] == 5 and p["static_geoms"] == boxes and p["broadphase"] == "nxn"
        assert p["pairs"] == p["robot_static_pairs"] == 5 * boxes
    assert pairs["newton_static_shapes_per_world"] == boxes and pairs["newton_static_shapes_global"] == 0
    assert shared_pairs["newton_static_shapes_global"] == shared_static.sum() and shared_pairs[
        "newton_static_shapes_per_world"] == 0  # fmt: skip

    # the terrain's friction and each world's randomised robot friction are the same in both layouts
    def friction(task):
        mu = task.sim.model.shape_material_mu.numpy()
        return mu[static_of(task)], task.randomizer.world_factors()["friction_factor"]

    def static_of(task):
        return task.sim.model.shape_body.numpy() < 0

    (mu_a, f_a), (mu_b, f_b) = friction(shared), friction(per_world)
    np.testing.assert_array_equal(np.unique(mu_a), np.unique(mu_b))
    np.testing.assert_array_equal(f_a, f_b)


def test_each_world_collides_with_its_own_terrain_only(tmp_path):
    """Lower world 1's copy of a per-world flat slab by DROP and let both robots settle: world 0's wheels rest on its
    slab, world 1's on its lowered one, so no world touches another's terrain (MuJoCo-Warp's per-world geom_pos)."""
    import newton

    from dbee import terrain as terrains
    from dbee.sim import SimConfig, Simulator

    drop = 0.3  # [m]
    terrains.write_usd(terrains.flat(), tmp_path / "flat.usda")
    sim = Simulator(SimConfig(world_count=2, device="cpu", terrain=tmp_path / "flat.usda", terrain_per_world=True))
    model = sim.model
    static = np.flatnonzero((model.shape_body.numpy() < 0) & (model.shape_world.numpy() == 1))
    assert len(static) == 1
    xform = model.shape_transform.numpy()
    xform[static, 2] -= drop
    model.shape_transform.assign(xform)
    sim.solver.notify_model_changed(newton.ModelFlags.SHAPE_PROPERTIES)
    for _ in range(40):  # 0.8 s: world 1 falls 0.3 m in 0.25 s, then settles
        sim.step()
    wheels = sim.index.wheel_body.numpy()
    z = sim.state.physics.body_q.numpy()[wheels, 2]  # (2 worlds, 2 wheels) [m]
    radius = max(sim.robot.wheel_radius)
    np.testing.assert_allclose(z[0], radius, atol=5e-3)
    np.testing.assert_allclose(z[1], radius - drop, atol=5e-3)


@pytest.mark.parametrize("one, other", [("shared_grid", "per_world"), ("per_world", "per_world_grid")])
def test_scripted_episodes_agree_between_layouts(layouts, one, other):
    """Drive into a riser, hop, strike: the same crossings, contact flags within FLAG_TOLERANCE, the same strikes;
    shared vs per-world on the same tile, and per-world vs a one-tile per-world grid (the same tile and skirt, its
    boxes rewritten at every episode start)."""
    (shared, _, a), (per_world, _, b) = layouts[one], layouts[other]
    for world in range(3):
        assert riser_crossings(shared, a["xy"][:, world]) == riser_crossings(per_world, b["xy"][:, world])
    assert riser_crossings(shared, a["xy"][:, DRIVE]) >= 1, "the drive must cross a riser for the test to mean it"
    differ = np.mean(a["flag"] != b["flag"])
    assert differ <= FLAG_TOLERANCE, f"wheel flags differ in {differ:.1%} of samples"
    hop_flags = a["flag"][:, HOP]
    assert hop_flags.min() == 0.0 and hop_flags[-1].max() == 1.0, "the hop must leave the ground and land"
    for world in range(3):
        sa, sb = np.flatnonzero(a["strike"][:, world]), np.flatnonzero(b["strike"][:, world])
        assert (len(sa) > 0) == (len(sb) > 0)
        if len(sa):
            assert abs(int(sa[0]) - int(sb[0])) <= STRIKE_TOLERANCE_STEPS
    assert np.flatnonzero(a["strike"][:, STRIKE]).size > 0, "the strike script must strike"


def test_per_world_layout_is_the_papers_protocol(tmp_path):
    """One pyramid per world at the paper's difficulty, one level, spawns on its platform, goals by the distance
    curriculum; resets keep every world on its own pyramid."""
    task = StairTask(StairTaskConfig(world_count=4, device="cpu", terrain_layout="per_world", episode_length_s=0.1,
                                     bumps_per_tile=4, terrain_dir=tmp_path))  # fmt: skip
    assert task.level_count == 1
    assert math.isclose(task.level_step_height[0], 0.01 + PAPER_PYRAMID_DIFFICULTY * 0.17, rel_tol=1e-9)
    task.reset()
    for _ in range(8):  # 5-step episodes: every world restarts at least once
        task.step(torch.zeros(4, 6))
    spawn = task.spawn_position.numpy()
    assert np.all(np.abs(spawn[:, :2]) <= task.spawn_half_width + 1e-6)
    assert np.all(task.level.numpy() == 0) and np.all(task.episode_count.numpy() >= 1)
    assert np.all(np.abs(task.goal.numpy()[:, :2]) <= task.goal_extent + 1e-5)


@pytest.mark.parametrize(
    "field, value",
    [("terrain_layout", "grid"), ("pyramid_difficulty", 1.5), ("pyramid_difficulty", True),
     ("mujoco_broadphase", "sap")],
)  # fmt: skip
def test_bad_layout_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        cfg = StairTaskConfig(**{field: value})
        if field == "mujoco_broadphase":  # checked where the simulator is built
            from dbee.sim import SimConfig, Simulator

            Simulator(SimConfig(mujoco_broadphase=cfg.mujoco_broadphase, device="cpu"))


def test_a_difficulty_on_a_grid_of_levels_is_refused():
    with pytest.raises(ValueError, match="terrain_levels=1"):
        StairTaskConfig(pyramid_difficulty=0.3)


def test_per_world_grid_holds_each_worlds_level_tile(tmp_path):
    """The per-world grid: each world's boxes (one tile and its skirt, whatever the grid's size) are rewritten to its
    level's tile at each episode start, in Newton's model and in MuJoCo-Warp's per-world geoms; the robots then rest
    on their own level's platform (wheel centres a wheel radius above it, give or take the 3 mm jitter and 6 mm
    bumps) with their contact flags up, so the shared scan mesh agrees with what each world collides with."""
    task = StairTask(StairTaskConfig(world_count=4, device="cpu", terrain_layout="per_world_grid", terrain_levels=4,
                                     terrain_variations=2, initial_max_level=3, bumps_per_tile=4,
                                     episode_length_s=0.3, terrain_dir=tmp_path))  # fmt: skip
    pairs = mujoco_contact_pairs(task.sim)
    boxes = task.tile_boxes[0].shape[2]
    assert boxes == 17 + 4 + 4 and pairs["static_geoms"] == boxes and pairs["pairs"] == 5 * boxes
    assert len(task.terrain.centers) == 8 * boxes  # the scan mesh holds every tile
    level, variation = task.level.numpy().copy(), task.variation.numpy().copy()  # (a CPU array's numpy() is a view)
    assert len(set(level.tolist())) > 1, "the test needs worlds on different levels"
    model, mj = task.sim.model, task.sim.solver.mjw_model
    static = model.shape_body.numpy() < 0
    geom_static = mj.geom_bodyid.numpy() == 0

    def assert_tiles_follow_levels(level, variation):
        for w in range(task.world_count):
            shapes = np.flatnonzero(static & (model.shape_world.numpy() == w))
            center, half = task.tile_boxes[0][level[w], variation[w]], task.tile_boxes[1][level[w], variation[w]]
            np.testing.assert_allclose(model.shape_transform.numpy()[shapes, :3], center, atol=1e-5)
            np.testing.assert_allclose(mj.geom_pos.numpy()[w, geom_static], center, atol=1e-5)
            np.testing.assert_allclose(mj.geom_size.numpy()[w, geom_static], half, atol=1e-5)

    assert_tiles_follow_levels(level, variation)
    for _ in range(10):  # 0.2 s: the 15 mm spawn clearance closes in 0.06 s
        task.step(torch.zeros(task.world_count, 6))
    wheels = task.sim.state.physics.body_q.numpy()[task.sim.index.wheel_body.numpy(), 2]
    rest = wheels - task.tile_origin.numpy()[:, 2:3] - max(task.sim.robot.wheel_radius)
    assert np.all(np.abs(rest) < 0.01), rest
    assert np.all(task.wheel_flag.numpy() == 1.0)
    for _ in range(8):  # the 15-step episodes time out far from their goals: one level down, inside the step's graph
        task.step(torch.zeros(task.world_count, 6))
    after = task.level.numpy()
    np.testing.assert_array_equal(after, np.maximum(level - 1, 0))
    assert_tiles_follow_levels(after, task.variation.numpy())
