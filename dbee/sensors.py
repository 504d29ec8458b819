"""Exteroceptive sensors computed from the simulator state: the terrain height scan."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from dbee.kernels.height_scan import height_ahead, height_scan
from dbee.terrain import Terrain


@dataclass(frozen=True)
class HeightScanConfig:
    """The paper's 6x6 grid (SPEC §2); spacing and miss value are dbee's choices."""

    rows: int = 6  # along body x
    columns: int = 6  # along body y
    spacing: float = 0.10  # [m] between neighbouring rays (assumed: covers 0.5 m, one step and a half)
    ray_start_height: float = 1.0  # [m] above the base, above any step the robot faces
    max_distance: float = 5.0  # [m]
    miss_value: float = 1.0  # [m] reported where no terrain lies under a ray (off the tile)
    ahead_distance: float = 0.30  # [m] of the single speed-aligned ray (paper's 23-value variant; assumed)
    ahead_min_speed: float = 0.05  # [m/s] below it the ray follows the heading instead of the velocity

    def offsets(self) -> np.ndarray:
        """Ray offsets in the yaw frame [m], shape (rows*columns, 2), row-major from rear-right to front-left."""
        xs = (np.arange(self.rows) - 0.5 * (self.rows - 1)) * self.spacing
        ys = (np.arange(self.columns) - 0.5 * (self.columns - 1)) * self.spacing
        return np.array([(x, y) for x in xs for y in ys], dtype=np.float32)


class HeightScanner:
    """Owns the terrain's Warp mesh and the scan buffer; :meth:`scan` launches one kernel."""

    def __init__(self, terrain: Terrain, world_count: int, device, config: HeightScanConfig = HeightScanConfig()):
        self.config = config
        vertices, triangles = terrain.mesh()
        self.mesh = wp.Mesh(
            points=wp.array(vertices.astype(np.float32), dtype=wp.vec3, device=device),
            indices=wp.array(triangles.astype(np.int32).ravel(), dtype=int, device=device),
        )
        self.offsets = wp.array(config.offsets(), dtype=wp.vec2, device=device)
        self.values = wp.zeros((world_count, len(config.offsets())), dtype=float, device=device)
        self.ahead_values = wp.zeros((world_count, 1), dtype=float, device=device)
        self.device = device

    def scan(self, body_q: wp.array, base_body: wp.array) -> wp.array:
        """Base height minus terrain height [m] per ray, shape (world_count, rows*columns)."""
        c = self.config
        wp.launch(
            height_scan,
            dim=self.values.shape,
            inputs=[self.mesh.id, body_q, base_body, self.offsets, c.ray_start_height, c.max_distance, c.miss_value],
            outputs=[self.values],
            device=self.device,
        )
        return self.values

    def ahead(self, body_q: wp.array, body_qd: wp.array, base_body: wp.array) -> wp.array:
        """The single speed-aligned height [m], shape (world_count, 1)."""
        c = self.config
        wp.launch(
            height_ahead,
            dim=self.ahead_values.shape[0],
            inputs=[
                self.mesh.id,
                body_q,
                body_qd,
                base_body,
                c.ahead_distance,
                c.ahead_min_speed,
                c.ray_start_height,
                c.max_distance,
                c.miss_value,
            ],
            outputs=[self.ahead_values],
            device=self.device,
        )
        return self.ahead_values
