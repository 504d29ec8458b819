"""An animated USD stage of a rollout, written through ``newton.viewer.ViewerUSD``.

Layout of the stage (Z up, metres, ``timeCodesPerSecond`` = the control rate, one time code per frame)::

    /root                          ViewerUSD's root (its scale op, 1)
      terrain                      references the terrain USD (when worlds share it)
      world_000                    Xform, translated by the world's display offset
        terrain                    references the terrain USD (when worlds are spread apart)
        DoubleBee                  references assets/doublebee/doublebee.usda: nothing of the robot is copied
          base, left_arm, ...      overs: xformOp:translate + xformOp:orient time samples, kinematic bodies
      thrust                       ViewerUSD's time-sampled arrows (a PointInstancer): rotor thrust

Reference paths are relative to the stage, so a folder holding stage, asset and terrain can move. The
bodies are marked kinematic so that a physics engine (Omniverse's play button) follows the animation
instead of simulating the referenced rigid bodies.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import newton.viewer
import numpy as np
import warp as wp

from dbee.viewing.frames import BODIES, Frame, Scene, thrust_arrows

THRUST_COLOR = (1.0, 0.45, 0.0)
MIN_ARROW = 1.0e-4  # [m] ViewerUSD divides by the arrow length: a zero-thrust arrow stays this long


def relative_reference(target: Path, stage_dir: Path) -> str:
    """``target`` relative to ``stage_dir``, anchored (``./`` or ``../``) so USD resolves it next to the stage."""
    rel = os.path.relpath(Path(target).resolve(), Path(stage_dir).resolve())
    return rel if rel.startswith("..") else f"./{rel}"


class UsdRecorder:
    """A :class:`~dbee.viewing.frames.Sink` writing ``path`` (``.usda`` or ``.usdc``), atomically on close.

    ``spacing`` [m]: display offset between shown worlds along y; 0 keeps them where they are, on one
    shared terrain (pyramid worlds sit on their own tiles anyway), > 0 gives each world its own terrain
    reference. ``thrust_scale`` [m/N]: arrow length per newton of thrust.
    """

    def __init__(self, path: Path, spacing: float = 0.0, thrust_scale: float = 0.05):
        if spacing < 0.0 or thrust_scale <= 0.0:
            raise ValueError(f"UsdRecorder: spacing {spacing} must be >= 0 and thrust_scale {thrust_scale} > 0")
        self.path = Path(path)
        self.spacing = float(spacing)
        self.thrust_scale = float(thrust_scale)
        self.viewer: newton.viewer.ViewerUSD | None = None
        self.scene: Scene | None = None
        self.frames = 0

    @property
    def _tmp(self) -> Path:
        return self.path.with_name(self.path.stem + ".tmp" + self.path.suffix)

    def offset(self, slot: int) -> np.ndarray:
        """[m] display offset of the ``slot``-th shown world."""
        return np.array([0.0, slot * self.spacing, 0.0])

    def open(self, scene: Scene) -> None:
        from pxr import Gf, UsdGeom, UsdPhysics

        self.scene = scene
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = round(1.0 / scene.control_dt)
        self.viewer = newton.viewer.ViewerUSD(str(self._tmp), fps=self.fps, up_axis="Z", num_frames=None)
        stage = self.viewer.stage
        root = self.viewer._root_path
        here = self.path.parent
        asset = relative_reference(scene.asset_path, here)
        terrain = relative_reference(scene.terrain_path, here) if scene.terrain_path is not None else None
        if terrain is not None and self.spacing == 0.0:
            stage.DefinePrim(f"{root}/terrain", "Xform").GetReferences().AddReference(terrain)
        self.ops: list[list[tuple]] = []  # per shown world, per body: (translate op, orient op)
        for slot, world in enumerate(scene.worlds):
            group = UsdGeom.Xform.Define(stage, f"{root}/world_{world:03d}")
            group.AddTranslateOp().Set(Gf.Vec3d(*self.offset(slot)))
            if terrain is not None and self.spacing > 0.0:
                stage.DefinePrim(f"{group.GetPath()}/terrain", "Xform").GetReferences().AddReference(terrain)
            robot = stage.DefinePrim(f"{group.GetPath()}/DoubleBee", "Xform")
            robot.GetReferences().AddReference(asset)
            ops = []
            for name in BODIES:
                prim = stage.GetPrimAtPath(f"{robot.GetPath()}/{name}")
                if not prim.IsValid():
                    raise ValueError(f"{scene.asset_path}: no body prim /DoubleBee/{name} to animate")
                body = UsdGeom.Xformable(prim)
                body.ClearXformOpOrder()
                ops.append((body.AddTranslateOp(), body.AddOrientOp()))
                UsdPhysics.RigidBodyAPI(prim).CreateKinematicEnabledAttr(True)
            self.ops.append(ops)
        data = {f"dbee:{k}": str(v) for k, v in scene.info.items()}
        data["dbee:worlds"] = ",".join(str(w) for w in scene.worlds)
        stage.GetRootLayer().customLayerData = data

    def frame(self, frame: Frame) -> None:
        from pxr import Gf

        scene, viewer = self.scene, self.viewer
        code = round(frame.time * self.fps)
        viewer.begin_frame(frame.time)
        for slot, world in enumerate(scene.worlds):  # poses are local to the world's group, which holds the offset
            for (translate, orient), body in zip(self.ops[slot], scene.bodies[world], strict=True):
                q = frame.body_q[body]
                translate.Set(Gf.Vec3d(*q[:3]), code)
                orient.Set(Gf.Quatf(float(q[6]), float(q[3]), float(q[4]), float(q[5])), code)
        starts, ends = thrust_arrows(scene, frame, self.thrust_scale)  # under /root: they carry the offsets
        offsets = np.repeat([self.offset(slot) for slot in range(len(scene.worlds))], 2, axis=0)
        starts, ends = starts + offsets, ends + offsets
        short = np.linalg.norm(ends - starts, axis=1) < MIN_ARROW
        ends[short] = starts[short] + np.array([0.0, 0.0, MIN_ARROW])
        viewer.log_arrows(
            "thrust",
            wp.array(starts.astype(np.float32), dtype=wp.vec3, device="cpu"),
            wp.array(ends.astype(np.float32), dtype=wp.vec3, device="cpu"),
            THRUST_COLOR,
            width=0.006,
        )
        viewer.end_frame()
        self.frames += 1

    def close(self) -> None:
        if self.viewer is None:
            return
        viewer, self.viewer = self.viewer, None
        if self.frames == 0:  # nothing recorded: leave no half-written stage behind
            viewer.stage = None
            self._tmp.unlink(missing_ok=True)
            return
        viewer.stage.SetEndTimeCode(self.frames - 1)
        log = logging.getLogger(type(viewer).__module__)
        level = log.level
        log.setLevel(logging.WARNING)  # ViewerUSD announces the temporary file's name; the caller reports the real one
        try:
            viewer.close()  # saves the layer
        finally:
            log.setLevel(level)
        os.replace(self._tmp, self.path)
