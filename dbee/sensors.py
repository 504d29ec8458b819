"""Exteroceptive sensors computed from the simulator state: the terrain height scan."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import warp as wp

from dbee.kernels.height_scan import height_ahead, height_aligned, height_scan
from dbee.terrain import Terrain

AHEAD_RULES = ("aligned_point", "fixed_ray")


@dataclass(frozen=True)
class HeightScanConfig:
    """The paper's 6x6 grid (SPEC §2); spacing and miss value are dbee's choices."""

    rows: int = 6  # along body x
    columns: int = 6  # along body y
    spacing: float = 0.10  # [m] between neighbouring rays (assumed: covers 0.5 m, one step and a half)
    ray_start_height: float = 1.0  # [m] above the base, above any step the robot faces
    max_distance: float = 5.0  # [m]
    miss_value: float = 1.0  # [m] reported where no terrain lies under a ray (off the tile)
    # The 23-value observation's single terrain value: "aligned_point", the paper's rule (the scan point best aligned
    # with the body-frame planar velocity, kernels/height_scan.py::height_aligned), or "fixed_ray", dbee's choice
    # until 2026-12-25 (one ray ahead_distance along the world-frame horizontal velocity, height_ahead).
    ahead_rule: str = "aligned_point"
    ahead_distance: float = 0.30  # [m] of the fixed ray only (assumed: the paper gives no distance)
    # [m/s] below it the velocity has no usable direction and the heading (+x) stands in (assumed: the paper's
    # v / |v| is 0/0 at rest; 0.05 m/s is 1 mm per control step)
    ahead_min_speed: float = 0.05

    def __post_init__(self) -> None:
        if self.ahead_rule not in AHEAD_RULES:
            raise ValueError(f"HeightScanConfig.ahead_rule = {self.ahead_rule!r}: choose one of {AHEAD_RULES} "
                             "(aligned_point is the paper's)")  # fmt: skip

    @staticmethod
    def from_record(values: dict) -> HeightScanConfig:
        """The config a run or policy record holds (``asdict`` of one); fields it lacks take their defaults, except
        ``ahead_rule``: a record written before the field existed (2026-12-25) used the fixed ray, so it keeps it."""
        known = {f.name for f in fields(HeightScanConfig)}
        values = {k: v for k, v in values.items() if k in known}
        values.setdefault("ahead_rule", "fixed_ray")
        return HeightScanConfig(**values)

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
        """The 23-value observation's terrain value [m], shape (world_count, 1), by ``config.ahead_rule``."""
        c = self.config
        if c.ahead_rule == "aligned_point":
            wp.launch(
                height_aligned,
                dim=self.ahead_values.shape[0],
                inputs=[self.mesh.id, body_q, body_qd, base_body, self.offsets, c.ahead_min_speed,
                        c.ray_start_height, c.max_distance, c.miss_value],
                outputs=[self.ahead_values],
                device=self.device,
            )  # fmt: skip
            return self.ahead_values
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
