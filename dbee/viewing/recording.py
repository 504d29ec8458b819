"""Newton's recording of a rollout (``newton.viewer.ViewerFile``) and its replay into any other sink.

``ViewerFile`` stores the model and every frame's ``newton.State`` (body poses and velocities, joint
coordinates) as ``.json`` (or ``.bin`` CBOR where the ``cbor2`` package is installed). What Newton's state
does not hold, the rotor thrust and electrical power per frame and the scene (worlds shown, asset and
terrain paths, control period), goes into a sidecar ``<stem>.dbee.json`` beside it; a recording without
the sidecar replays with zero thrust, the default asset and no terrain reference.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import newton
import newton.viewer
import numpy as np

from dbee.evaluation import write_json_atomic
from dbee.sim import DEFAULT_ASSET
from dbee.viewing.frames import Frame, RunResult, Scene, Sink, robot_bodies, serving

FORMAT = "dbee-recording-1"
SUFFIXES = (".json", ".bin")


def sidecar_path(path: Path) -> Path:
    """The sidecar of recording ``path``: ``<stem>.dbee.json`` in the same folder."""
    path = Path(path)
    return path.with_name(path.stem + ".dbee.json")


class FileRecorder:
    """A :class:`~dbee.viewing.frames.Sink` recording every frame with ``ViewerFile`` into ``path``
    (``.json`` or ``.bin``), written atomically on close, with its sidecar."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if self.path.suffix not in SUFFIXES:
            raise ValueError(f"recording {self.path}: the name must end in {' or '.join(SUFFIXES)}")
        self.viewer: newton.viewer.ViewerFile | None = None
        self.scene: Scene | None = None
        self.columns: dict[str, list] = {}

    @property
    def _tmp(self) -> Path:
        return self.path.with_name(self.path.stem + ".tmp" + self.path.suffix)

    def open(self, scene: Scene) -> None:
        self.scene = scene
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.viewer = newton.viewer.ViewerFile(str(self._tmp), auto_save=False)
        self.viewer.set_model(scene.model)
        self.columns = {"time": [], "thrust": [], "power": [], "active": []}

    def frame(self, frame: Frame) -> None:
        if frame.state is None:
            raise ValueError("FileRecorder needs frames that carry a newton.State")
        self.viewer.begin_frame(frame.time)
        self.viewer.log_state(frame.state)
        self.viewer.end_frame()
        for key in self.columns:
            self.columns[key].append(np.asarray(getattr(frame, key)).tolist())

    def close(self) -> None:
        if self.viewer is None:
            return
        viewer, self.viewer = self.viewer, None
        if not self.columns["time"]:
            return
        self._tmp.unlink(missing_ok=True)
        viewer.save_recording(str(self._tmp))  # ViewerFile logs, rather than raises, a failed save: check
        if not self._tmp.is_file() or self._tmp.stat().st_size == 0:
            raise OSError(f"newton.viewer.ViewerFile could not write {self._tmp}")
        self._tmp.replace(self.path)
        scene = self.scene
        write_json_atomic(
            sidecar_path(self.path),
            {
                "format": FORMAT,
                "recording": self.path.name,
                "control_dt_s": scene.control_dt,
                "worlds": list(scene.worlds),
                "asset_path": str(scene.asset_path),
                "terrain_path": None if scene.terrain_path is None else str(scene.terrain_path),
                "rotor_position_m": scene.rotor_position.tolist(),
                "weight_n": scene.weight,
                "info": scene.info,
                "time_s": self.columns["time"],
                "thrust_n": self.columns["thrust"],
                "power_w": self.columns["power"],
                "active": self.columns["active"],
            },
        )


class Replay:
    """A loaded recording: its :class:`Scene` (on the recorded model) and its frames, one by one."""

    def __init__(self, path: Path, worlds: Sequence[int] | None = None):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"--replay {self.path}: recording not found (make one with --viewer file)")
        self.viewer = newton.viewer.ViewerFile(str(self.path), auto_save=False)
        try:
            self.viewer.load_recording()
        except (ValueError, KeyError, json.JSONDecodeError) as error:
            raise ValueError(f"--replay {self.path}: not a Newton ViewerFile recording ({error})") from error
        if not self.viewer.has_model() or self.viewer.get_frame_count() == 0:
            raise ValueError(f"--replay {self.path}: the recording holds no model or no frames")
        self.model = newton.Model()
        self.viewer.load_model(self.model)
        self.state = self.model.state()
        side = sidecar_path(self.path)
        self.meta = json.loads(side.read_text()) if side.is_file() else {}
        bodies = robot_bodies(self.model)
        n = bodies.shape[0]
        recorded = tuple(self.meta.get("worlds", range(n)))
        shown = recorded if worlds is None else tuple(worlds)
        if any(not 0 <= w < n for w in shown):
            raise ValueError(f"--world {list(shown)}: the recording has worlds 0..{n - 1}")
        asset = Path(self.meta.get("asset_path", DEFAULT_ASSET))
        terrain = self.meta.get("terrain_path")
        if "rotor_position_m" in self.meta:
            rotor, weight = np.asarray(self.meta["rotor_position_m"]), float(self.meta["weight_n"])
        else:
            from dbee.asset import load_robot_params, open_stage

            robot = load_robot_params(open_stage(asset))
            rotor, weight = np.asarray(robot.rotor_position, np.float64), robot.total_mass * 9.81
        self.scene = Scene(
            model=self.model,
            worlds=shown,
            bodies=bodies,
            asset_path=asset,
            terrain_path=None if terrain is None else Path(terrain),
            control_dt=float(self.meta.get("control_dt_s", 0.02)),
            rotor_position=rotor.reshape(2, 3),
            weight=weight,
            info={**self.meta.get("info", {}), "replay_of": str(self.path.resolve())},
        )

    @property
    def frame_count(self) -> int:
        return self.viewer.get_frame_count()

    def frame(self, k: int) -> Frame:
        """Frame ``k``: the recorded state, and thrust and power from the sidecar (zeros without one)."""
        self.viewer.load_state(self.state, k)
        n = self.scene.world_count
        meta = self.meta
        has = "thrust_n" in meta and k < len(meta["thrust_n"])
        return Frame(
            index=k,
            time=float(meta["time_s"][k]) if has else k * self.scene.control_dt,
            body_q=self.state.body_q.numpy().astype(np.float64),
            thrust=np.asarray(meta["thrust_n"][k], np.float64) if has else np.zeros((n, 2)),
            power=np.asarray(meta["power_w"][k], np.float64) if has else np.zeros(n),
            active=np.asarray(meta["active"][k], bool) if has else np.ones(n, bool),
            state=self.state,
        )


def replay(path: Path, sinks: Sequence[Sink], worlds: Sequence[int] | None = None, keep: bool = False) -> RunResult:
    """Feed recording ``path`` to ``sinks`` frame by frame; ``keep``: return the replayed body poses."""
    source = Replay(path, worlds)
    result = RunResult(0, ["replayed"] * source.scene.world_count)
    for sink in sinks:
        sink.open(source.scene)
    with serving(sinks):
        for k in range(source.frame_count):
            frame = source.frame(k)
            for sink in sinks:
                sink.frame(frame)
            result.frames += 1
            if keep:
                result.body_q.append(frame.body_q.copy())
    return result
