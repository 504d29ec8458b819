"""Height scan on known geometry: a step at a known position gives the exact heights."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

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


def test_speed_aligned_height_follows_the_velocity(device):
    step = single_stair(0.05, distance=1.0)
    cfg = HeightScanConfig(ahead_distance=0.3)
    scanner = HeightScanner(step, world_count=3, device=device, config=cfg)
    # All stand 0.2 m before the edge facing +x; world 0 moves +x (ray lands on the step), world 1 moves
    # -x (ray behind it, flat), world 2 stands still (ray along the heading, on the step).
    body_q = wp.array(poses([(0.8, 0.0, 0.03)] * 3, [0.0] * 3), dtype=wp.transform, device=device)
    qd = np.zeros((3, 6), np.float32)
    qd[0, 0], qd[1, 0] = 0.5, -0.5
    body_qd = wp.array(qd, dtype=wp.spatial_vector, device=device)
    base = wp.array(np.arange(3, dtype=np.int32), dtype=int, device=device)
    np.testing.assert_allclose(scanner.ahead(body_q, body_qd, base).numpy()[:, 0], [-0.02, 0.03, -0.02], atol=1e-5)
