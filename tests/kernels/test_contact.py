"""The asymmetric-contact test (kernels/contact.py) on a known step: the terrain height under each wheel centre
and the timeout classification, against hand values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp
from dbee.kernels.contact import asymmetric_contact, wheel_ground_height

from dbee.terrain import single_stair

H = 0.10  # [m] the step: z = 0 for x < 1 m, 0.10 m beyond (dbee.terrain.single_stair)
R = 0.058  # [m] wheel radius of the paper's robot


@pytest.fixture(scope="module")
def step_mesh(device):
    vertices, triangles = single_stair(H, distance=1.0).mesh()
    return wp.Mesh(
        points=wp.array(vertices.astype(np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(triangles.astype(np.int32).ravel(), dtype=int, device=device),
    )


def ground_heights(device, mesh, centres):
    """Run wheel_ground_height on wheel centres (world, wheel, 3) [m]; returns (world, 2) [m]."""
    centres = np.asarray(centres, np.float32)
    n = centres.shape[0]
    q = np.zeros((n * 2, 7), np.float32)
    q[:, :3] = centres.reshape(-1, 3)
    q[:, 6] = 1.0
    body_q = wp.array(q, dtype=wp.transform, device=device)
    wheels = wp.array(np.arange(2 * n, dtype=np.int32).reshape(n, 2), dtype=int, device=device)
    ground = wp.zeros((n, 2), dtype=float, device=device)
    wp.launch(wheel_ground_height, dim=(n, 2), inputs=[mesh.id, body_q, wheels, 0.2, 5.0], outputs=[ground],
              device=device)  # fmt: skip
    return ground


def test_terrain_under_each_wheel_centre(device, step_mesh):
    centres = [
        [(0.87, 0.0, R), (1.13, 0.0, H + R)],  # straddling the edge: one wheel on the floor, one on the step
        [(0.97, 0.0, R), (0.97, 0.26, R)],  # both below, the left pressed against the riser (centre 3 cm behind it)
        [(1.005, 0.0, R + 0.04), (1.005, 0.26, R + 0.04)],  # both just past the edge, centres 2 mm inside the step
        [(20.0, 0.0, R), (0.5, 0.0, R)],  # one off the 10 m tile: NaN
    ]
    ground = ground_heights(device, step_mesh, centres).numpy()
    np.testing.assert_allclose(ground[:3], [[0.0, H], [0.0, 0.0], [H, H]], atol=1e-5)
    assert math.isnan(ground[3, 0]) and abs(ground[3, 1]) < 1e-5


def test_a_timeout_straddling_the_step_is_asymmetric_and_others_are_not(device, step_mesh):
    centres = [
        [(0.87, 0.0, R), (1.13, 0.0, H + R)],  # one wheel up, one down, timed out: asymmetric
        [(0.87, 0.0, R), (1.13, 0.0, H + R)],  # the same pose, the episode still running: not counted
        [(0.94, 0.0, R), (0.94, 0.26, R)],  # both against the riser, timed out: symmetric (a plain timeout)
        [(1.2, 0.0, H + R), (1.2, 0.26, H + R + 0.02)],  # both on the step, one lifted 2 cm: symmetric
        [(0.87, 0.0, R), (1.13, 0.0, H + R)],  # straddling on a level whose threshold is inf (flat ground)
        [(20.0, 0.0, R), (0.5, 0.0, R)],  # a wheel off the tile (NaN): never asymmetric
    ]
    ground = ground_heights(device, step_mesh, centres)
    time_out = wp.array([True, False, True, True, True, True], dtype=bool, device=device)
    level = wp.array([0, 0, 0, 0, 1, 0], dtype=int, device=device)
    threshold = wp.array([0.5 * H, math.inf], dtype=float, device=device)  # the task's default: half the step
    out = wp.zeros(6, dtype=int, device=device)
    wp.launch(asymmetric_contact, dim=6, inputs=[ground, time_out, level, threshold], outputs=[out], device=device)
    np.testing.assert_array_equal(out.numpy(), [1, 0, 0, 0, 0, 0])


def test_the_threshold_is_a_strict_bound(device, step_mesh):
    # |0.10 - 0| against thresholds just below and above it.
    ground = ground_heights(device, step_mesh, [[(0.87, 0.0, R), (1.13, 0.0, H + R)]] * 2)
    time_out = wp.array([True, True], dtype=bool, device=device)
    level = wp.array([0, 1], dtype=int, device=device)
    threshold = wp.array([H - 1e-3, H + 1e-3], dtype=float, device=device)
    out = wp.zeros(2, dtype=int, device=device)
    wp.launch(asymmetric_contact, dim=2, inputs=[ground, time_out, level, threshold], outputs=[out], device=device)
    np.testing.assert_array_equal(out.numpy(), [1, 0])
