"""Goal command against hand-computed cases (SPEC §2, with the heading decision)."""

from __future__ import annotations

import math

import numpy as np
import warp as wp
from dbee.kernels.goal import goal_command


def run(device, positions, yaws, goals):
    q = np.array([[*p, 0.0, 0.0, math.sin(y / 2), math.cos(y / 2)] for p, y in zip(positions, yaws, strict=True)])
    body_q = wp.array(q.astype(np.float32), dtype=wp.transform, device=device)
    base = wp.array(np.arange(len(q), dtype=np.int32), dtype=int, device=device)
    goal = wp.array(np.asarray(goals, np.float32), dtype=wp.vec3, device=device)
    out = wp.zeros((len(q), 3), dtype=float, device=device)
    wp.launch(goal_command, dim=len(q), inputs=[body_q, base, goal, 1e-6], outputs=[out], device=device)
    return out.numpy()


def test_goal_command_cases(device):
    cmd = run(
        device,
        positions=[(0, 0, 0.03)] * 4 + [(1.0, 1.0, 0.03)],
        yaws=[0.0, 0.0, 0.0, math.pi / 2, math.pi / 4],
        goals=[(3, 0, 0), (0, 2, 0), (-1, 0, 0), (0, 5, 0), (0, 0, 0)],
    )
    expected = [
        (1.0, 0.0, 0.0),  # dead ahead: alpha = 0 (SPEC's decision; the paper's formula would give 1)
        (0.0, 1.0, 1.0),  # to the left: alpha = +pi/2
        (-1.0, 0.0, 0.0),  # behind: alpha = pi, sin = 0
        (1.0, 0.0, 0.0),  # facing +y, goal along +y: ahead again
        (-1.0, 0.0, 0.0),  # facing +x+y from (1,1), goal at the origin: straight behind
    ]
    np.testing.assert_allclose(cmd, expected, atol=1e-6)
