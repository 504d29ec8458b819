"""Terrain tiles for the stair task (SPEC §2), as axis-aligned boxes, a triangle mesh and USD.

Geometry follows the inverted-pyramid stairs of Isaac Lab's terrain generator, which the paper trained
on: a flat border frame of width ``border_width`` on top (z = 0), then rings of width ``step_width``
each one step height ``h`` lower towards the centre, and the central platform lowest, at
``-(n + 1) h``. The ring count is Isaac Lab's ``n = floor((size - 2 border - platform) / (2 step)) + 1``,
so with SPEC's 10 m tile, 2 m border, 0.40 m steps and 4.0 m nominal platform there are 3 rings and the
platform comes out 3.6 m wide (the nominal 4.0 m does not divide into whole 0.40 m rings).

Every box is a convex collider: MuJoCo collides a triangle mesh as its convex hull, so the boxes, not the
mesh, are what the simulator collides with; the mesh is for looking at and editing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class TerrainConfig:
    """Inverted-pyramid tile parameters (SPEC §2)."""

    size: float = 10.0  # [m] tile edge
    border_width: float = 2.0  # [m] flat frame at the top
    step_width: float = 0.40  # [m] ring width
    platform_width: float = 4.0  # [m] nominal central platform (actual: see module docstring)
    step_height_min: float = 0.01  # [m] at difficulty 0
    step_height_max: float = 0.18  # [m] at difficulty 1 (SPEC: h = 0.01 + d*(0.18 - 0.01))
    difficulty_range: tuple[float, float] = (0.01, 0.70)  # [-]
    friction: float = 0.8  # [-] static and dynamic (SPEC §2)

    def step_height(self, difficulty: float) -> float:
        """Step height [m] at ``difficulty`` in [0, 1]."""
        if not 0.0 <= difficulty <= 1.0:
            raise ValueError(f"difficulty = {difficulty}: must lie in [0, 1]")
        return self.step_height_min + difficulty * (self.step_height_max - self.step_height_min)

    @property
    def ring_count(self) -> int:
        """Number of rings between platform and border (Isaac Lab's rounding)."""
        return int((self.size - 2 * self.border_width - self.platform_width) // (2 * self.step_width)) + 1


@dataclass(frozen=True)
class Terrain:
    """A tile as boxes: ``centers`` and ``half_extents`` of shape (box_count, 3) [m]; ``spawn`` [m]."""

    name: str
    centers: np.ndarray
    half_extents: np.ndarray
    spawn: np.ndarray = field(default_factory=lambda: np.zeros(3))
    friction: float = 0.8

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Top surface height [m] at points ``xy`` (..., 2); ``-inf`` where no box covers the point."""
        xy = np.asarray(xy, dtype=np.float64)
        lo = self.centers[:, :2] - self.half_extents[:, :2]
        hi = self.centers[:, :2] + self.half_extents[:, :2]
        top = self.centers[:, 2] + self.half_extents[:, 2]
        inside = np.all((xy[..., None, :] >= lo - 1e-12) & (xy[..., None, :] <= hi + 1e-12), axis=-1)
        return np.where(inside, top, -np.inf).max(axis=-1)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh of all boxes: vertices (8 B, 3) [m] and triangles (12 B, 3), CCW seen from outside."""
        corners = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], dtype=np.float64)
        faces = np.array([
            [0, 2, 1], [1, 2, 3],  # bottom (-z)
            [4, 5, 6], [5, 7, 6],  # top (+z)
            [0, 1, 4], [1, 5, 4],  # -y
            [2, 6, 3], [3, 6, 7],  # +y
            [0, 4, 2], [2, 4, 6],  # -x
            [1, 3, 5], [3, 7, 5],  # +x
        ])  # fmt: skip
        vertices = (self.centers[:, None, :] + corners[None] * self.half_extents[:, None, :]).reshape(-1, 3)
        triangles = (faces[None] + 8 * np.arange(len(self.centers))[:, None, None]).reshape(-1, 3)
        return vertices, triangles


def _ring(center: np.ndarray, outer: float, inner: float, top: float, bottom: float) -> list[tuple]:
    """Four boxes of a square frame between half-sizes ``inner`` and ``outer`` [m], from bottom to top."""
    half_t = 0.5 * (outer - inner)
    mid = 0.5 * (outer + inner)
    hz, cz = 0.5 * (top - bottom), 0.5 * (top + bottom)
    cx, cy = center
    return [
        ((cx, cy + mid, cz), (outer, half_t, hz)),
        ((cx, cy - mid, cz), (outer, half_t, hz)),
        ((cx + mid, cy, cz), (half_t, inner, hz)),
        ((cx - mid, cy, cz), (half_t, inner, hz)),
    ]


def _terrain(name: str, boxes: list[tuple], spawn, friction: float) -> Terrain:
    centers = np.array([b[0] for b in boxes], dtype=np.float64)
    halves = np.array([b[1] for b in boxes], dtype=np.float64)
    if np.any(halves <= 0.0):
        raise ValueError(f"terrain {name}: a box has a non-positive extent")
    return Terrain(name, centers, halves, np.asarray(spawn, dtype=np.float64), friction)


def inverted_pyramid(difficulty: float, cfg: TerrainConfig = TerrainConfig(), origin=(0.0, 0.0)) -> Terrain:
    """The inverted-pyramid tile centred at ``origin`` [m]; spawn at the platform centre."""
    h = cfg.step_height(difficulty)
    n = cfg.ring_count
    half = 0.5 * cfg.size
    inner = half - cfg.border_width
    floor = -(n + 1) * h - h  # every box reaches one step below the platform top
    center = np.asarray(origin, dtype=np.float64)
    boxes = _ring(center, half, inner, 0.0, floor)
    for k in range(n):
        outer_k = inner - k * cfg.step_width
        boxes += _ring(center, outer_k, outer_k - cfg.step_width, -(k + 1) * h, floor)
    platform = inner - n * cfg.step_width
    if platform <= 0.0:
        raise ValueError(f"TerrainConfig leaves no central platform ({2 * platform:.2f} m)")
    top = -(n + 1) * h
    boxes.append(((center[0], center[1], 0.5 * (top + floor)), (platform, platform, 0.5 * (top - floor))))
    return _terrain(f"pyramid_d{difficulty:.3f}", boxes, (center[0], center[1], top), cfg.friction)


def with_skirt(terrain: Terrain, center, extent: float, top: float = 0.0) -> Terrain:
    """``terrain`` inside a flat frame of four boxes from its outer edge to the half-width ``extent`` [m] about
    ``center`` (x, y) [m], top at ``top`` [m] (the pyramid's border height), bottom at the terrain's lowest box
    bottom: a robot that leaves a lone tile drives on flat ground instead of falling off its edge, as it drives
    onto a neighbour's border in a grid (Isaac Lab's generator frames its terrain with a flat border too)."""
    lo = (terrain.centers - terrain.half_extents).min(axis=0)
    hi = (terrain.centers + terrain.half_extents).max(axis=0)
    c = np.asarray(center, dtype=np.float64)
    inner = float(np.max(np.abs(np.concatenate([lo[:2] - c, hi[:2] - c]))))
    if not extent > inner:
        raise ValueError(f"with_skirt: extent {extent} m must exceed the terrain's half-width {inner:.3f} m")
    boxes = _ring(c, extent, inner, top, float(lo[2]))
    skirt = _terrain(terrain.name, boxes, terrain.spawn, terrain.friction)
    return Terrain(terrain.name, np.vstack([terrain.centers, skirt.centers]),
                   np.vstack([terrain.half_extents, skirt.half_extents]), terrain.spawn, terrain.friction)  # fmt: skip


def single_stair(height: float, distance: float = 1.0, size: float = 10.0, friction: float = 0.8) -> Terrain:
    """Flat ground at z = 0 with one step of ``height`` [m] rising ``distance`` [m] ahead (+x) of the spawn."""
    if not height > 0.0:
        raise ValueError(f"single_stair height = {height}: must be positive")
    half = 0.5 * size
    if not 0.0 < distance < half:
        raise ValueError(f"single_stair distance = {distance}: the step must lie inside the tile, in (0, {half})")
    depth = 0.1  # [m] slab thickness below z = 0; any positive value serves
    boxes = [
        ((0.5 * (distance - half), 0.0, -0.5 * depth), (0.5 * (distance + half), half, 0.5 * depth)),
        (
            (0.5 * (distance + half), 0.0, 0.5 * (height - depth)),
            (0.5 * (half - distance), half, 0.5 * (height + depth)),
        ),
    ]
    return _terrain(f"stair_{height:.3f}", boxes, (0.0, 0.0, 0.0), friction)


def gap8(distance: float = 1.0, friction: float = 0.8) -> Terrain:
    """The hardware experiment's 8 cm gap: a single 0.08 m step (SPEC §4)."""
    terrain = single_stair(0.08, distance, friction=friction)
    return Terrain("gap8", terrain.centers, terrain.half_extents, terrain.spawn, friction)


def flat(size: float = 10.0, friction: float = 0.8) -> Terrain:
    """A flat slab with its top at z = 0."""
    return _terrain("flat", [((0.0, 0.0, -0.05), (0.5 * size, 0.5 * size, 0.05))], (0.0, 0.0, 0.0), friction)


def write_usd(terrain: Terrain, path: str | Path, surface: Terrain | None = None) -> None:
    """Write the tile to USD: one Cube collider per box and one render-only triangle Mesh of them all (of
    ``surface``'s boxes instead where given: the per-world grid's colliders are one tile, its surface every tile)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade, Vt

    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    stage = Usd.Stage.CreateNew(str(tmp))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Terrain").GetPrim()
    stage.SetDefaultPrim(root)
    root.CreateAttribute("dbee:terrain:name", Sdf.ValueTypeNames.String, custom=True).Set(terrain.name)
    root.CreateAttribute("dbee:terrain:spawn", Sdf.ValueTypeNames.Double3, custom=True).Set(Gf.Vec3d(*terrain.spawn))
    material = UsdShade.Material.Define(stage, "/Terrain/material")
    api = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    api.CreateStaticFrictionAttr(float(terrain.friction))
    api.CreateDynamicFrictionAttr(float(terrain.friction))
    for i, (c, h) in enumerate(zip(terrain.centers, terrain.half_extents, strict=True)):
        cube = UsdGeom.Cube.Define(stage, f"/Terrain/colliders/box_{i:03d}")
        cube.CreateSizeAttr(1.0)
        cube.AddTranslateOp().Set(Gf.Vec3d(*c))
        cube.AddScaleOp().Set(Gf.Vec3f(*(2.0 * h)))
        cube.CreatePurposeAttr(UsdGeom.Tokens.guide)
        UsdPhysics.CollisionAPI.Apply(cube.GetPrim())
        UsdShade.MaterialBindingAPI.Apply(cube.GetPrim()).Bind(
            material, UsdShade.Tokens.weakerThanDescendants, "physics"
        )
    vertices, triangles = (terrain if surface is None else surface).mesh()
    mesh = UsdGeom.Mesh.Define(stage, "/Terrain/surface")
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, v)) for v in vertices]))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(triangles)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in triangles.ravel()]))
    mesh.CreatePurposeAttr(UsdGeom.Tokens.render)
    stage.GetRootLayer().Save()
    tmp.replace(path)


@dataclass(frozen=True)
class MicroGeometry:
    """Micro-geometry randomisation: edge irregularities and small bumps (SPEC §2), all in metres."""

    edge_jitter: float = 0.01  # [m] max growth of each box's horizontal half-extents (moves step edges)
    height_jitter: float = 0.003  # [m] max change of each box's top height
    bump_count: int = 40  # per tile
    bump_height: float = 0.006  # [m] max bump height above the local surface
    bump_size: tuple[float, float] = (0.05, 0.20)  # [m] range of bump half-widths


def roughen(terrain: Terrain, rng: np.random.Generator, micro: MicroGeometry = MicroGeometry()) -> Terrain:
    """A copy of ``terrain`` with jittered box edges and tops plus small bumps; bottoms stay put, no gaps."""
    centers, halves = terrain.centers.copy(), terrain.half_extents.copy()
    n = len(centers)
    # Boxes only grow: a higher box growing moves its riser edge, a lower one hides under its neighbour,
    # and no crack ever opens between neighbours.
    halves[:, :2] += rng.uniform(0.0, micro.edge_jitter, (n, 2))
    bottom = centers[:, 2] - halves[:, 2]
    top = centers[:, 2] + halves[:, 2] + rng.uniform(-micro.height_jitter, micro.height_jitter, n)
    centers[:, 2], halves[:, 2] = 0.5 * (top + bottom), 0.5 * (top - bottom)
    jittered = Terrain(terrain.name, centers, halves, terrain.spawn, terrain.friction)
    lo = (terrain.centers[:, :2] - terrain.half_extents[:, :2]).min(axis=0)
    hi = (terrain.centers[:, :2] + terrain.half_extents[:, :2]).max(axis=0)
    xy = rng.uniform(lo, hi, (micro.bump_count, 2))
    surface = jittered.height_at(xy)
    keep = np.isfinite(surface)
    xy, surface = xy[keep], surface[keep]
    size = rng.uniform(*micro.bump_size, (len(xy), 2))
    rise = rng.uniform(0.0, micro.bump_height, len(xy))
    embed = 0.02  # [m] bumps reach below the surface so no gap opens under them
    bump_c = np.column_stack([xy, surface + 0.5 * (rise - embed)])
    bump_h = np.column_stack([size, 0.5 * (rise + embed)])
    return Terrain(
        terrain.name, np.vstack([centers, bump_c]), np.vstack([halves, bump_h]), terrain.spawn, terrain.friction
    )


@dataclass(frozen=True)
class TerrainGrid:
    """Tiles laid out as difficulty levels (along x) × variations (along y), as terrain curricula do."""

    terrain: Terrain  # all tiles' boxes together
    origins: np.ndarray  # (levels, variations, 3) [m] spawn point of each tile
    difficulty: np.ndarray  # (levels,) [-]
    tile_boxes: int = 0  # boxes per tile, tile after tile in ``terrain`` (level-major); 0 where tiles differ


def pyramid_grid(
    levels: int,
    variations: int,
    cfg: TerrainConfig = TerrainConfig(),
    micro: MicroGeometry | None = MicroGeometry(),
    seed: int = 0,
    skirt: float | None = None,
) -> TerrainGrid:
    """``levels`` difficulties spread over the configured range × ``variations`` roughened copies each; with
    ``skirt`` [m], each tile framed by flat ground to that half-width (:func:`with_skirt`) and the tiles spaced
    ``2 skirt`` apart instead of edge to edge."""
    if levels < 1 or variations < 1:
        raise ValueError(f"pyramid_grid needs levels >= 1 and variations >= 1 (got {levels}, {variations})")
    rng = np.random.default_rng(seed)
    lo, hi = cfg.difficulty_range
    difficulty = np.linspace(lo, hi, levels) if levels > 1 else np.array([lo])
    centers, halves = [], []
    origins = np.zeros((levels, variations, 3))
    pitch = cfg.size if skirt is None else 2.0 * skirt
    for i, d in enumerate(difficulty):
        for j in range(variations):
            origin = ((i - 0.5 * (levels - 1)) * pitch, (j - 0.5 * (variations - 1)) * pitch)
            tile = inverted_pyramid(float(d), cfg, origin)
            if micro is not None:
                tile = roughen(tile, rng, micro)
            if skirt is not None:
                tile = with_skirt(tile, origin, skirt)
            centers.append(tile.centers)
            halves.append(tile.half_extents)
            origins[i, j] = tile.spawn
    terrain = Terrain(f"pyramid_grid_{levels}x{variations}", np.vstack(centers), np.vstack(halves),
                      origins[0, 0], cfg.friction)  # fmt: skip
    counts = {len(c) for c in centers}
    return TerrainGrid(terrain, origins, difficulty, counts.pop() if len(counts) == 1 else 0)
