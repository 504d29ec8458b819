"""Terrain tiles against their formulas (SPEC §2), the mesh against the boxes, the USD against Newton."""

from __future__ import annotations

import numpy as np
import pytest

from dbee.terrain import TerrainConfig, flat, gap8, inverted_pyramid, single_stair, with_skirt, write_usd


def test_step_height_formula_and_ring_count():
    cfg = TerrainConfig()
    assert cfg.step_height(0.01) == pytest.approx(0.0117)
    assert cfg.step_height(0.70) == pytest.approx(0.129)  # the paper rounds this to 0.126
    assert cfg.ring_count == 3  # floor((10 - 4 - 4) / 0.8) + 1, Isaac Lab's rounding
    with pytest.raises(ValueError, match="difficulty"):
        cfg.step_height(1.5)


def test_inverted_pyramid_heights_rise_from_the_centre():
    h = TerrainConfig().step_height(0.5)
    tile = inverted_pyramid(0.5)
    # Platform half-width 3.0 - 3*0.4 = 1.8 m; rings 1.8-2.2, 2.2-2.6, 2.6-3.0; border 3.0-5.0.
    probes = {(0.0, 0.0): -4 * h, (1.7, -1.0): -4 * h, (2.0, 0.0): -3 * h, (0.0, -2.4): -2 * h,
              (2.8, 2.8): -h, (4.0, 0.0): 0.0, (-4.9, 4.9): 0.0}  # fmt: skip
    for xy, expected in probes.items():
        assert tile.height_at(np.array(xy)) == pytest.approx(expected, abs=1e-12), xy
    assert tile.spawn == pytest.approx([0.0, 0.0, -4 * h])
    assert tile.height_at(np.array([5.5, 0.0])) == -np.inf  # off the tile


def test_pyramid_is_centred_on_its_origin():
    a, b = inverted_pyramid(0.3), inverted_pyramid(0.3, origin=(10.0, -20.0))
    xy = np.random.default_rng(0).uniform(-5, 5, size=(200, 2))
    np.testing.assert_allclose(a.height_at(xy), b.height_at(xy + [10.0, -20.0]))


def test_mesh_encloses_the_boxes_volume():
    # Divergence theorem: outward-wound closed triangles give signed volume = sum of box volumes.
    tile = inverted_pyramid(0.7)
    vertices, triangles = tile.mesh()
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert volume == pytest.approx(np.prod(2 * tile.half_extents, axis=1).sum(), rel=1e-9)


def test_evaluation_terrains():
    stair = single_stair(0.05, distance=1.5)
    assert stair.height_at(np.array([1.4, 0.0])) == pytest.approx(0.0)
    assert stair.height_at(np.array([1.6, 3.0])) == pytest.approx(0.05)
    step = gap8()
    assert step.height_at(np.array([0.5, 0.0])) == pytest.approx(0.0)
    assert step.height_at(np.array([1.2, 0.0])) == pytest.approx(0.08)  # the hardware experiment's 8 cm
    assert flat().height_at(np.array([[3.0, -4.0]])) == pytest.approx([0.0])
    with pytest.raises(ValueError, match="height"):
        single_stair(0.0)


def test_usd_loads_into_newton_as_static_boxes(tmp_path):
    import newton

    tile = inverted_pyramid(0.4)
    path = tmp_path / "pyramid.usda"
    write_usd(tile, path)
    builder = newton.ModelBuilder()
    builder.add_usd(str(path))
    boxes = [i for i, t in enumerate(builder.shape_type) if int(t) == int(newton.GeoType.BOX)]
    assert len(boxes) == len(tile.centers)
    assert all(builder.shape_body[i] == -1 for i in boxes)  # static: shared by every world
    assert builder.shape_material_mu[boxes[0]] == pytest.approx(0.8)


def test_robot_rests_on_a_terrain_loaded_from_usd(tmp_path):
    from dbee.sim import SimConfig, Simulator, read_base

    tile = inverted_pyramid(0.5)
    path = tmp_path / "pyramid.usda"
    write_usd(tile, path)
    sim = Simulator(SimConfig(world_count=2, device="cpu", terrain=path))
    radius = sim.robot.wheel_radius[0]
    # Spawn 2 cm above the platform, let it settle for 0.4 s.
    sim.reset(base_position=(0.0, 0.0, tile.spawn[2] + radius + 0.02))
    for _ in range(20):
        sim.step()
    z = read_base(sim).base_position[:, 2]
    # It stands on the platform (axle one wheel radius above it), not on z = 0 or fallen through:
    # contact penetration under the robot's weight is below 1 mm.
    np.testing.assert_allclose(z, tile.spawn[2] + radius, atol=1e-3)


def test_roughened_tile_stays_near_the_formula():
    from dbee.terrain import MicroGeometry, roughen

    micro = MicroGeometry()
    nominal = inverted_pyramid(0.5)
    rough = roughen(nominal, np.random.default_rng(3), micro)
    # Away from edges (farther than the edge jitter), the surface is the nominal one plus at most the
    # height jitter or a bump; never lower than nominal minus the height jitter.
    xy = np.random.default_rng(4).uniform(-4.9, 4.9, size=(4000, 2))
    ring_edges = np.array([1.8, 2.2, 2.6, 3.0])
    assert np.isfinite(rough.height_at(xy)).all()  # no crack opened anywhere on the tile
    far = np.abs(np.abs(xy).max(axis=1)[:, None] - ring_edges).min(axis=1) > 2 * micro.edge_jitter
    delta = rough.height_at(xy[far]) - nominal.height_at(xy[far])
    assert delta.min() >= -micro.height_jitter - 1e-12
    assert delta.max() <= micro.height_jitter + micro.bump_height + 1e-12
    assert (np.abs(delta) > 1e-6).mean() > 0.5  # it really is rough, not the nominal tile
    again = roughen(nominal, np.random.default_rng(3), micro)
    np.testing.assert_array_equal(again.centers, rough.centers)  # same seed, same tile


def test_pyramid_grid_layout():
    from dbee.terrain import pyramid_grid

    grid = pyramid_grid(levels=3, variations=2, micro=None)
    np.testing.assert_allclose(grid.difficulty, [0.01, 0.355, 0.70])
    assert grid.origins.shape == (3, 2, 3)
    np.testing.assert_allclose(grid.origins[:, 0, 0], [-10.0, 0.0, 10.0])  # one 10 m tile per level along x
    np.testing.assert_allclose(grid.origins[0, :, 1], [-5.0, 5.0])
    cfg = TerrainConfig()
    for i, d in enumerate(grid.difficulty):
        h = cfg.step_height(d)
        assert grid.origins[i, 1, 2] == pytest.approx(-4 * h)  # the platform of that level
        assert grid.terrain.height_at(grid.origins[i, 1, :2]) == pytest.approx(-4 * h)


def test_skirt_frames_a_lone_tile_with_flat_ground():
    """The per-world pyramid's skirt: the tile unchanged inside, flat at the border height out to the extent, nothing
    beyond; an extent inside the tile is refused."""
    tile = inverted_pyramid(0.7)
    skirted = with_skirt(tile, (0.0, 0.0), 10.5)
    assert len(skirted.centers) == len(tile.centers) + 4
    inside = np.array([[0.0, 0.0], [3.9, 0.0], [-4.5, 4.5]])
    np.testing.assert_array_equal(skirted.height_at(inside), tile.height_at(inside))
    np.testing.assert_allclose(skirted.height_at(np.array([[7.0, 0.0], [0.0, -10.4], [10.4, 10.4]])), 0.0)
    assert np.isneginf(skirted.height_at(np.array([[10.6, 0.0]]))).all()
    with pytest.raises(ValueError, match="must exceed the terrain's half-width"):
        with_skirt(tile, (0.0, 0.0), 4.0)
