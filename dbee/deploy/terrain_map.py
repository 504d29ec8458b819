"""The known terrain map of a deployment, by name: the runtime computes the height scan and the wheel
contact flags against it, the simulated vehicle drives on it. Built as the task builds its evaluation
terrains (``dbee.tasks.stair.build_terrain`` without micro-geometry), without importing the task."""

from __future__ import annotations

from dataclasses import dataclass

from dbee import terrain as terrains

TERRAIN_NAMES = ("gap8", "single_stair", "flat", "pyramid")


@dataclass(frozen=True)
class TerrainSpec:
    """A named terrain: ``gap8`` (the hardware experiment: one 0.08 m step), ``single_stair``
    (``stair_height`` [m]), ``flat``, or ``pyramid`` (one inverted-pyramid tile at ``difficulty``).
    ``stair_distance`` [m]: from the spawn (map origin) to the step edge along +x."""

    name: str = "gap8"
    stair_distance: float = 1.0
    stair_height: float = 0.10
    difficulty: float = 0.3

    def __post_init__(self) -> None:
        if self.name not in TERRAIN_NAMES:
            raise ValueError(f"terrain {self.name!r}: choose one of {TERRAIN_NAMES}")

    def build(self) -> terrains.Terrain:
        if self.name == "gap8":
            return terrains.gap8(self.stair_distance)
        if self.name == "single_stair":
            return terrains.single_stair(self.stair_height, self.stair_distance)
        if self.name == "pyramid":
            return terrains.inverted_pyramid(self.difficulty)
        return terrains.flat()

    @property
    def step_height(self) -> float:
        """[m] of the step the trial must climb (0 for flat and pyramid tiles)."""
        return {"gap8": 0.08, "single_stair": self.stair_height}.get(self.name, 0.0)
