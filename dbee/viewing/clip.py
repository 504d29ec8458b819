"""A rendered clip (GIF) of one world of a rollout, made without a GPU or OpenGL, for the docs.

How it is drawn: an orthographic camera and the painter's algorithm, in plain matplotlib (Agg). The
polygons are the model's own collision shapes: the terrain's static boxes, cropped to a window around
the path the robot took, their faces cut into tiles of ``tile_m`` and those hidden inside another box
dropped; the robot's box, spheres and propeller discs, posed by the recorded body poses. Faces turned
away from the camera are culled, the rest are Lambert-shaded, sorted far to near and filled. Rotor
thrust is drawn on top as orange arrows (``thrust_scale`` m per newton), struts join base and arms.
The camera is fixed for the whole clip (side-on to the direction of travel), so successive GIF frames
differ only where the robot moved and the file stays small.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import newton
import numpy as np

from dbee.atomic import replaced_atomically
from dbee.viewing.frames import BODIES, Frame, Scene, pitch_from_quaternion, rotate, thrust_arrows

LIGHT = np.array([0.35, -0.45, 0.82]) / np.linalg.norm([0.35, -0.45, 0.82])
BODY_COLORS = {"base": (0.17, 0.34, 0.59), "left_arm": (0.62, 0.66, 0.71), "right_arm": (0.62, 0.66, 0.71),
               "left_wheel": (0.13, 0.13, 0.13), "right_wheel": (0.13, 0.13, 0.13)}  # fmt: skip
THRUST_COLOR = (1.0, 0.45, 0.0)
TERRAIN_COLOR, EDGE = (0.62, 0.58, 0.52), (0.45, 0.43, 0.4)
SHADOW, STRUT = (0.3, 0.29, 0.27), (0.25, 0.25, 0.28)
STRUT_ROOTS = np.array([[0.0, 0.06, 0.04], [0.0, -0.06, 0.04]])  # [m] base frame: where the struts to the arms start
ARROW = {"arrowstyle": "-|>", "color": THRUST_COLOR, "lw": 2.0, "mutation_scale": 10}


@dataclass(frozen=True)
class ClipStyle:
    """How the clip looks: size, frame rate, camera and tessellation."""

    width_px: int = 800
    height_px: int = 480
    every: int = 1  # [control steps] per GIF frame: every control step (50 Hz)
    speed: float = 0.5  # playback speed relative to real time (the policy's climbs take about a second)
    hold_s: float = 1.0  # [s] the last frame stays this long before the GIF loops
    elevation_deg: float = 24.0  # camera above the horizon
    azimuth_deg: float = -105.0  # camera direction relative to the direction of travel (negative: its right)
    margin_m: float = 0.6  # terrain shown around the path
    depth_m: float = 0.35  # terrain shown below the lowest base height
    tile_m: float = 0.2  # face tessellation for the depth sort
    thrust_scale: float = 0.05  # [m/N]
    colors: int = 64  # GIF palette size


def _face_tiles(lo: np.ndarray, hi: np.ndarray, axis: int, sign: int, tile: float, levels: np.ndarray) -> np.ndarray:
    """One face of the box [lo, hi] (normal ``sign`` along ``axis``) as quads (T, 4, 3): no side longer than
    ``tile``, side faces also cut at the terrain's box levels ``levels`` [m] so that each quad is either
    hidden by a neighbour or not."""
    if axis == 2:
        u, v = 0, 1
        cuts_v = np.linspace(lo[v], hi[v], max(1, int(np.ceil((hi[v] - lo[v]) / tile))) + 1)
    else:
        u, v = 1 - axis, 2
        inner = levels[(levels > lo[2] + 1e-6) & (levels < hi[2] - 1e-6)]
        edges = np.unique(np.concatenate([[lo[2], hi[2]], inner]))
        cuts_v = np.unique(np.concatenate([np.linspace(a, b, max(1, int(np.ceil((b - a) / tile))) + 1)
                                           for a, b in zip(edges[:-1], edges[1:], strict=True)]))  # fmt: skip
    cuts_u = np.linspace(lo[u], hi[u], max(1, int(np.ceil((hi[u] - lo[u]) / tile))) + 1)
    a, b = np.meshgrid(cuts_u, cuts_v, indexing="ij")
    grid = np.zeros(a.shape + (3,))
    grid[..., u], grid[..., v], grid[..., axis] = a, b, hi[axis] if sign > 0 else lo[axis]
    return np.stack([grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]], axis=2).reshape(-1, 4, 3)


def terrain_polygons(model: newton.Model, lo: np.ndarray, hi: np.ndarray, tile: float):
    """The model's static boxes cropped to the window [lo, hi] (3,) [m], as tiled faces but the bottoms:
    quads (P, 4, 3) and outward normals (P, 3); quads buried in another (cropped) box are dropped."""
    body, kind = model.shape_body.numpy(), model.shape_type.numpy()
    xf, scale = model.shape_transform.numpy(), model.shape_scale.numpy()
    static = np.flatnonzero((body == -1) & (kind == int(newton.GeoType.BOX)))
    centers, halves = xf[static, :3].astype(np.float64), scale[static].astype(np.float64)  # axis-aligned boxes
    box_lo, box_hi = np.maximum(centers - halves, lo), np.minimum(centers + halves, hi)
    inside = np.all(box_hi - box_lo > 1e-9, axis=1)
    box_lo, box_hi = box_lo[inside], box_hi[inside]
    levels = np.unique(box_hi[:, 2])
    polys, normals = [], []
    for b_lo, b_hi in zip(box_lo, box_hi, strict=True):
        for axis, sign in ((0, -1), (0, 1), (1, -1), (1, 1), (2, 1)):
            quads = _face_tiles(b_lo, b_hi, axis, sign, tile, levels)
            normal = np.zeros(3)
            normal[axis] = sign
            polys.append(quads)
            normals.append(np.repeat(normal[None], len(quads), axis=0))
    if not polys:
        return np.zeros((0, 4, 3)), np.zeros((0, 3))
    polys, normals = np.concatenate(polys), np.concatenate(normals)
    probe = polys.mean(axis=1) + 2e-3 * normals  # just outside the face: inside another box means hidden
    buried = ((probe[:, None] > box_lo[None] + 1e-6) & (probe[:, None] < box_hi[None] - 1e-6)).all(-1).any(-1)
    return polys[~buried], normals[~buried]


def ground_height(model: newton.Model, xy: np.ndarray) -> float:
    """Top of the highest static box over ``xy`` (2,) [m]; 0 where none is."""
    body, kind = model.shape_body.numpy(), model.shape_type.numpy()
    static = (body == -1) & (kind == int(newton.GeoType.BOX))
    c, h = model.shape_transform.numpy()[static, :3], model.shape_scale.numpy()[static]
    over = np.all(np.abs(xy[None] - c[:, :2]) <= h[:, :2], axis=1)
    return float((c[over, 2] + h[over, 2]).max()) if over.any() else 0.0


def _shape_polygons(kind: int, scale: np.ndarray, segments: int = 14) -> list[np.ndarray]:
    """Polygons of one collision shape in its own frame (Newton's conventions: box half extents,
    sphere radius, cylinder radius and half height along z)."""
    if kind == int(newton.GeoType.BOX):
        return [_face_tiles(-scale, scale, a, sgn, np.inf, np.zeros(0))[0] for a in range(3) for sgn in (-1, 1)]
    angle = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    if kind == int(newton.GeoType.SPHERE):
        r, lat = scale[0], np.linspace(-np.pi / 2, np.pi / 2, segments // 2 + 1)
        ring = [r * np.stack([np.cos(p) * np.cos(angle), np.cos(p) * np.sin(angle), np.full_like(angle, np.sin(p))], 1)
                for p in lat]  # fmt: skip
        return [np.array([ring[i][j], ring[i][j + 1], ring[i + 1][j + 1], ring[i + 1][j]])
                for i in range(len(lat) - 1) for j in range(segments)]  # fmt: skip
    if kind in (int(newton.GeoType.CYLINDER), int(newton.GeoType.CAPSULE)):
        r, h = scale[0], scale[1]
        circle = np.stack([r * np.cos(angle[:-1]), r * np.sin(angle[:-1])], 1)
        top = np.column_stack([circle, np.full(segments, h)])
        bottom = np.column_stack([circle, np.full(segments, -h)])
        sides = [np.array([bottom[j], bottom[(j + 1) % segments], top[(j + 1) % segments], top[j]])
                 for j in range(segments)]  # fmt: skip
        return [top, bottom, *sides]
    return []


def robot_polygons(scene: Scene, world: int) -> list[tuple[int, np.ndarray, np.ndarray, tuple]]:
    """The robot's collision shapes in ``world`` as (body slot in BODIES, polygon in the body frame (k, 3),
    its outward normal (3,), colour)."""
    model = scene.model
    body, kind = model.shape_body.numpy(), model.shape_type.numpy()
    xf, scale = model.shape_transform.numpy().astype(np.float64), model.shape_scale.numpy().astype(np.float64)
    out = []
    for slot, b in enumerate(scene.bodies[world]):
        for s in np.flatnonzero(body == b):
            centre = xf[s, :3]
            for poly in _shape_polygons(int(kind[s]), scale[s]):
                p = centre + rotate(np.broadcast_to(xf[s, 3:], (len(poly), 4)), poly)
                n = np.cross(p, np.roll(p, -1, axis=0)).sum(0)  # Newell's normal: robust to repeated corners
                if np.linalg.norm(n) < 1e-12:
                    continue
                n /= np.linalg.norm(n)
                if n @ (p.mean(0) - centre) < 0:  # outward
                    n = -n
                out.append((slot, p, n, BODY_COLORS[BODIES[slot]]))
    return out


class ClipRecorder:
    """A :class:`~dbee.viewing.frames.Sink` keeping world ``world``'s frames and rendering them as a GIF
    at ``path`` on close (atomically). ``title``: the caption's first line."""

    def __init__(self, path: Path, world: int = 0, title: str = "", style: ClipStyle = ClipStyle()):
        self.path, self.world, self.title, self.style = Path(path), world, title, style
        self.scene: Scene | None = None
        self.frames: list[Frame] = []
        self.rendered = 0

    def open(self, scene: Scene) -> None:
        if not 0 <= self.world < scene.world_count:
            raise ValueError(f"--world {self.world}: the scene has worlds 0..{scene.world_count - 1}")
        self.scene = scene
        self.frames = []

    def frame(self, frame: Frame) -> None:
        keep = Frame(frame.index, frame.time, frame.body_q.copy(), frame.thrust.copy(), frame.power.copy(),
                     frame.active.copy())  # fmt: skip
        self.frames.append(keep)

    def close(self) -> None:
        if self.scene is None or not self.frames:
            return
        frames = self.frames[:: self.style.every]
        if frames[-1] is not self.frames[-1]:
            frames.append(self.frames[-1])
        images = self.render(frames)
        frame_ms = 1000.0 * self.scene.control_dt * self.style.every / self.style.speed
        durations = [frame_ms] * (len(images) - 1) + [max(frame_ms, 1000.0 * self.style.hold_s)]
        save_gif(images, self.path, durations, self.style.colors, swatch=[THRUST_COLOR, SHADOW, *BODY_COLORS.values()])
        self.rendered = len(images)

    def camera(self, frames: list[Frame]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit vectors (right, up, towards the camera) of the fixed orthographic camera."""
        base = np.array([f.body_q[self.scene.bodies[self.world, 0], :3] for f in frames])
        travel = base[-1, :2] - base[0, :2]
        heading = np.arctan2(travel[1], travel[0]) if np.linalg.norm(travel) > 0.05 else 0.0
        a, e = heading + np.radians(self.style.azimuth_deg), np.radians(self.style.elevation_deg)
        towards = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        right = np.cross(-towards, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        return right, np.cross(right, -towards), towards

    def render(self, frames: list[Frame]) -> list:
        """The frames as RGB images (PIL), all through one fixed camera. Layers, each depth-sorted within:
        terrain, the robot's shadow, the robot; then struts, thrust arrows and the caption."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection, PolyCollection
        from matplotlib.figure import Figure
        from PIL import Image

        scene, style, w = self.scene, self.style, self.world
        bodies = scene.bodies[w]
        base = np.array([f.body_q[bodies[0], :3] for f in frames])
        lo = np.append(base[:, :2].min(0) - style.margin_m, base[:, 2].min() - style.depth_m)
        hi = np.append(base[:, :2].max(0) + style.margin_m, base[:, 2].max() + 0.6)
        right, up, towards = self.camera(frames)

        def flat(points: np.ndarray) -> np.ndarray:
            return np.stack([points @ right, points @ up], axis=-1)

        polys, normals = terrain_polygons(scene.model, lo, hi, style.tile_m)
        keep = normals @ towards > 0.0  # back faces culled
        polys, normals = polys[keep], normals[keep]
        order = np.argsort(polys.mean(1) @ towards, kind="stable")  # far to near
        polys, normals = polys[order], normals[order]
        heights = polys[:, :, 2].max(1)
        lift = 0.25 * (heights - heights.min()) / max(np.ptp(heights), 1e-3)  # higher terrain lighter
        colors = np.clip(_lit(TERRAIN_COLOR, normals) + lift[:, None], 0.0, 1.0)
        robot = robot_polygons(scene, w)
        figure = Figure(figsize=(style.width_px / 100, style.height_px / 100), dpi=100)
        canvas = FigureCanvasAgg(figure)
        axes = figure.add_axes((0, 0, 1, 1))
        axes.set_axis_off()
        corners = flat(np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]))
        # Limits with the figure's aspect ratio, so that a metre is as long across as up the picture.
        centre, half = corners.mean(0), np.ptp(corners, axis=0) / 2
        aspect = style.width_px / style.height_px
        half = 1.03 * np.array([max(half[0], half[1] * aspect), max(half[1], half[0] / aspect)])
        axes.set_xlim(centre[0] - half[0], centre[0] + half[0])
        axes.set_ylim(centre[1] - half[1], centre[1] + half[1])
        axes.add_collection(PolyCollection(flat(polys), facecolors=colors, edgecolors=EDGE, linewidths=0.2))
        axes.text(0.01, 0.97, self.title, transform=axes.transAxes, fontsize=11, va="top")
        images, artists = [], []
        for f in frames:
            for artist in artists:  # the terrain and the title stay; the robot and the status line are redrawn
                artist.remove()
            ground = ground_height(scene.model, f.body_q[bodies[0], :2]) + 1e-3
            faces, shades, shadow = [], [], []
            for slot, local, normal, color in robot:
                q = f.body_q[bodies[slot]]
                points = q[:3] + rotate(np.broadcast_to(q[3:], (len(local), 4)), local)
                n = rotate(q[3:], normal)
                if n[2] > 0.0:  # the upward faces, dropped straight down onto the ground under the base
                    shadow.append(np.column_stack([points[:, :2], np.full(len(points), ground)]))
                if n @ towards > 0.0:
                    faces.append(points)
                    shades.append(_lit(color, n))
            order = np.argsort([p.mean(0) @ towards for p in faces], kind="stable")
            q0 = f.body_q[bodies[0]]
            joints = q0[:3] + rotate(np.broadcast_to(q0[3:], (2, 4)), STRUT_ROOTS)
            struts = [flat(np.array([a, b])) for a, b in zip(joints, f.body_q[bodies[[1, 2]], :3], strict=True)]
            artists = [
                axes.add_collection(PolyCollection([flat(p) for p in shadow], facecolors=SHADOW, edgecolors="none")),
                axes.add_collection(
                    PolyCollection([flat(faces[i]) for i in order], facecolors=[shades[i] for i in order],
                                   edgecolors="face", linewidths=0.3)
                ),
                axes.add_collection(LineCollection(struts, colors=[STRUT], linewidths=2.0)),
            ]  # fmt: skip
            for start, end in zip(*thrust_arrows(scene, f, style.thrust_scale, [w]), strict=True):
                if np.linalg.norm(end - start) > 1e-3:
                    artists.append(axes.annotate("", xy=flat(end), xytext=flat(start), arrowprops=ARROW))
            artists.append(axes.text(0.01, 0.02, self.status(f), transform=axes.transAxes, fontsize=10,
                                     family="monospace"))  # fmt: skip
            canvas.draw()
            images.append(Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy()))
        return images

    def status(self, f: Frame) -> str:
        """The caption's second line: time, pitch, thrust against weight, power."""
        w, scene = self.world, self.scene
        pitch = np.degrees(pitch_from_quaternion(f.body_q[scene.bodies[w, 0], 3:]))
        thrust = f.thrust[w].sum()
        return (f"t = {f.time:4.2f} s   pitch {pitch:+5.1f}°   thrust {thrust:4.2f} N "
                f"({thrust / scene.weight:4.2f} × weight)   power {f.power[w]:5.1f} W")  # fmt: skip


def _lit(color, normal: np.ndarray) -> np.ndarray:
    """Lambert shading of ``color`` (RGB) for unit normals (..., 3), with a floor of ambient light."""
    return np.clip(np.asarray(color) * (0.45 + 0.55 * np.clip(normal @ LIGHT, 0.0, 1.0))[..., None], 0.0, 1.0)


def save_gif(images: list, path: Path, durations_ms: list[float], colors: int = 64, swatch: list | None = None) -> None:
    """Write RGB ``images`` as a looping GIF at ``path`` (atomically), every frame on one palette so that
    unchanged pixels keep their index and Pillow stores only the changed part of each frame. The palette
    comes from the first, middle and last frames plus the ``swatch`` colours (RGB in [0, 1])."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    width, height = images[0].size
    picks = [images[0], images[len(images) // 2], images[-1]]
    swatch = swatch or []
    strip = 8  # [px] rows of each swatch colour: enough weight for the quantizer to keep it
    sheet = Image.new("RGB", (width, height * len(picks) + strip * len(swatch)), "white")
    for i, im in enumerate(picks):
        sheet.paste(im, (0, i * height))
    for i, color in enumerate(swatch):
        top = len(picks) * height + i * strip
        sheet.paste(tuple(round(255 * c) for c in color), (0, top, width, top + strip))
    palette = sheet.quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
    frames = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    durations = [round(d) for d in durations_ms]
    with replaced_atomically(path) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=durations, loop=0)
