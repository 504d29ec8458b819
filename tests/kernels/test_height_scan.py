"""Height scan on known geometry: a step at a known position gives the exact heights."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp
from dbee.kernels.height_scan import aligned_ray

from dbee.sensors import HeightScanConfig, HeightScanner
from dbee.terrain import single_stair


def poses(positions, yaws):
    rows = []
    for (x, y, z), yaw in zip(positions, yaws, strict=True):
        rows.append([x, y, z, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    return np.array(rows, np.float32)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_scan_sees_a_step_at_its_known_position(device, yaw):
    step = single_stair(0.05, distance=1.0)  # z = 0 for x < 1 m, 0.05 m beyond
    cfg = HeightScanConfig(spacing=0.1)
    scanner = HeightScanner(step, world_count=2, device=device, config=cfg)
    # World 0 stands 0.8 m before the edge; world 1 stands 0.1 m before it, so its grid straddles the edge.
    body_q = wp.array(poses([(0.2, 0.0, 0.03), (0.9, 0.0, 0.03)], [yaw, yaw]), dtype=wp.transform, device=device)
    base = wp.array(np.array([0, 1], np.int32), dtype=int, device=device)
    values = scanner.scan(body_q, base).numpy()
    offsets = cfg.offsets().astype(np.float64)
    c, s = math.cos(yaw), math.sin(yaw)
    for w, (x0, z0) in enumerate(((0.2, 0.03), (0.9, 0.03))):
        x = x0 + c * offsets[:, 0] - s * offsets[:, 1]
        expected = z0 - np.where(x > 1.0, 0.05, 0.0)
        # float32 ray parameter over a 1 m drop: 1e-5 m.
        np.testing.assert_allclose(values[w], expected, atol=1e-5)
    # World 0's grid spans 0.25 m around x = 0.2 (either yaw): flat ground only, no edge leaks in.
    assert np.allclose(values[0], 0.03, atol=1e-5)
    # World 1: the two grid lines at 0.05 and 0.15 m beyond the edge (6 rays each) see the step, the rest not.
    assert np.isclose(values[1], 0.03 - 0.05, atol=1e-5).sum() == 12


def test_scan_reports_the_miss_value_off_the_terrain(device):
    step = single_stair(0.05, distance=0.5, size=2.0)  # the tile spans x, y in [-1, 1]
    cfg = HeightScanConfig(miss_value=7.5)
    scanner = HeightScanner(step, world_count=1, device=device, config=cfg)
    body_q = wp.array(poses([(3.0, 0.0, 0.03)], [0.0]), dtype=wp.transform, device=device)
    base = wp.array(np.array([0], np.int32), dtype=int, device=device)
    np.testing.assert_array_equal(scanner.scan(body_q, base).numpy(), 7.5)


def test_grid_layout():
    offsets = HeightScanConfig(spacing=0.1).offsets()
    assert offsets.shape == (36, 2)
    np.testing.assert_allclose(offsets[0], [-0.25, -0.25])
    np.testing.assert_allclose(offsets[-1], [0.25, 0.25])


def test_fixed_ray_height_follows_the_velocity(device):
    step = single_stair(0.05, distance=1.0)
    cfg = HeightScanConfig(ahead_rule="fixed_ray", ahead_distance=0.3)
    scanner = HeightScanner(step, world_count=3, device=device, config=cfg)
    # All stand 0.2 m before the edge facing +x; world 0 moves +x (ray lands on the step), world 1 moves
    # -x (ray behind it, flat), world 2 stands still (ray along the heading, on the step).
    body_q = wp.array(poses([(0.8, 0.0, 0.03)] * 3, [0.0] * 3), dtype=wp.transform, device=device)
    qd = np.zeros((3, 6), np.float32)
    qd[0, 0], qd[1, 0] = 0.5, -0.5
    body_qd = wp.array(qd, dtype=wp.spatial_vector, device=device)
    base = wp.array(np.arange(3, dtype=np.int32), dtype=int, device=device)
    np.testing.assert_allclose(scanner.ahead(body_q, body_qd, base).numpy()[:, 0], [-0.02, 0.03, -0.02], atol=1e-5)


def paper_aligned_index(offsets: np.ndarray, direction: np.ndarray) -> int:
    """The paper's j* = argmax_j v_hat . p_j / |p_j|, the first of the rays within 1e-6 of the best (a tie)."""
    cosine = offsets @ direction / np.linalg.norm(offsets, axis=1)
    return int(np.flatnonzero(cosine >= cosine.max() - 1e-6)[0])


@pytest.mark.parametrize(
    "yaw, velocity, expected_offset, on_step",
    [
        # Facing +x, moving +x: the rays (0.25, +-0.05) tie at cos 0.981; the first, (0.25, -0.05), lands at
        # x = 1.05 m, on the step.
        (0.0, (0.5, 0.0), (0.25, -0.05), True),
        (0.0, (-0.5, 0.0), (-0.25, -0.05), False),  # backwards: the rear row, flat
        (0.0, (0.5, 0.3), (0.25, 0.15), True),  # along (5, 3): the one ray on that line, cos 1, x = 1.05 m
        # Along the diagonal three rays tie at cos 1, (0.05, 0.05), (0.15, 0.15), (0.25, 0.25): the rule ignores
        # distance, and the first (the nearest) wins, at x = 0.85 m, flat.
        (0.0, (0.3, 0.3), (0.05, 0.05), False),
        (0.0, (0.0, 0.5), (-0.05, 0.25), False),  # sideways (+y): (-0.05, 0.25) is first of the tie, x = 0.75 m
        (0.0, (0.01, 0.0), (0.25, -0.05), True),  # below 0.05 m/s: the heading (+x) stands in
        # Facing +y and moving +x in the world: body-frame velocity along -y, j* = (-0.05, -0.25), which the
        # yaw turns to a world offset (0.25, -0.05): on the step.
        (math.pi / 2, (0.5, 0.0), (-0.05, -0.25), True),
    ],
)
def test_aligned_point_is_the_papers_rule(device, yaw, velocity, expected_offset, on_step):
    step = single_stair(0.05, distance=1.0)
    cfg = HeightScanConfig()  # the paper's rule is the default
    assert cfg.ahead_rule == "aligned_point"
    scanner = HeightScanner(step, world_count=1, device=device, config=cfg)
    body_q = wp.array(poses([(0.8, 0.0, 0.03)], [yaw]), dtype=wp.transform, device=device)
    qd = np.zeros((1, 6), np.float32)
    qd[0, :2] = velocity
    body_qd = wp.array(qd, dtype=wp.spatial_vector, device=device)
    base = wp.array(np.array([0], np.int32), dtype=int, device=device)
    value = float(scanner.ahead(body_q, body_qd, base).numpy()[0, 0])
    assert value == pytest.approx(0.03 - 0.05 if on_step else 0.03, abs=1e-5)
    offsets = cfg.offsets()
    c, s = math.cos(yaw), math.sin(yaw)
    v_body = np.array([c * velocity[0] + s * velocity[1], -s * velocity[0] + c * velocity[1]])
    direction = v_body / np.linalg.norm(v_body) if np.linalg.norm(v_body) >= cfg.ahead_min_speed else np.array([1, 0])
    j = paper_aligned_index(offsets.astype(np.float64), direction)
    np.testing.assert_allclose(offsets[j], expected_offset, atol=1e-6)
    # It is the scan's own ray j*.
    assert value == pytest.approx(float(scanner.scan(body_q, base).numpy()[0, j]), abs=1e-6)


def test_aligned_point_matches_the_papers_argmax_for_any_direction(device):
    step = single_stair(0.05, distance=1.0)
    cfg = HeightScanConfig()
    n = 64
    rng = np.random.default_rng(3)
    angles = rng.uniform(-math.pi, math.pi, n)
    speeds = rng.uniform(0.1, 2.0, n)
    scanner = HeightScanner(step, world_count=n, device=device, config=cfg)
    body_q = wp.array(poses([(0.85, 0.0, 0.03)] * n, [0.0] * n), dtype=wp.transform, device=device)
    qd = np.zeros((n, 6), np.float32)
    qd[:, 0], qd[:, 1] = speeds * np.cos(angles), speeds * np.sin(angles)
    body_qd = wp.array(qd, dtype=wp.spatial_vector, device=device)
    base = wp.array(np.arange(n, dtype=np.int32), dtype=int, device=device)  # world w reads body w
    values = scanner.ahead(body_q, body_qd, base).numpy()[:, 0]
    scan = scanner.scan(body_q, base).numpy()
    offsets = cfg.offsets().astype(np.float64)
    directions = np.column_stack([np.cos(angles), np.sin(angles)])
    index = wp.zeros(n, dtype=int, device=device)
    wp.launch(_aligned_index, dim=n, inputs=[scanner.offsets, wp.array(directions.astype(np.float32), dtype=wp.vec2,
              device=device)], outputs=[index], device=device)  # fmt: skip
    expected = [paper_aligned_index(offsets, d) for d in directions]
    np.testing.assert_array_equal(index.numpy(), expected)
    np.testing.assert_allclose(values, scan[np.arange(n), expected], atol=1e-6)


@wp.kernel
def _aligned_index(
    offsets: wp.array(dtype=wp.vec2),
    direction: wp.array(dtype=wp.vec2),
    # outputs
    index: wp.array(dtype=int),
):
    w = wp.tid()
    index[w] = aligned_ray(offsets, direction[w])


def test_a_record_without_the_rule_keeps_the_fixed_ray():
    assert HeightScanConfig.from_record({"spacing": 0.1}).ahead_rule == "fixed_ray"  # written before 2026-12-25
    assert HeightScanConfig.from_record({"ahead_rule": "aligned_point"}).ahead_rule == "aligned_point"
    with pytest.raises(ValueError, match="HeightScanConfig.ahead_rule = 'nearest'"):
        HeightScanConfig(ahead_rule="nearest")
