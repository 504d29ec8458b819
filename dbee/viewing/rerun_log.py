"""A rollout recorded as a Rerun ``.rrd`` file through ``newton.viewer.ViewerRerun`` (the ``rerun-sdk`` package),
optionally also served live over gRPC and Rerun's web viewer on localhost.

Named ``rerun_log`` so that it does not shadow the ``rerun`` package. Entities of the recording (Z up, metres)::

    /model/shapes/shape_NN        ViewerRerun: the model's shapes, one Mesh3D + InstancePoses3D batch per geometry
    /terrain                      the terrain USD's render surface (/Terrain/surface) as one Mesh3D
    /thrust                       ViewerRerun's arrows (line strips): rotor thrust, ``thrust_scale`` [m/N]
    /bodies/world_000/base, ...   Transform3D per body of each shown world: translation [m], quaternion (xyzw)
    /plots/pitch_deg/world_000    Scalars: base pitch [deg], positive leaning forward
    /plots/thrust_n/world_000     Scalars: total rotor thrust [N]
    /plots/power_w/world_000      Scalars: electrical power, rotors + wheels [W]
    /dbee                         TextDocument (static): the scene description (controller, terrain, worlds)

Timelines: ``frame`` (sequence: the control step, 50 Hz) and ViewerRerun's ``time`` (timestamp [s]).

How the viewer is started: ``ViewerRerun``'s constructor always connects, serves or spawns a viewer unless it
runs in Jupyter, and in rerun-sdk 0.41 its ``record_to_rrd`` is replaced by the web server's sink
(``rr.serve_grpc`` replaces the recording's sinks), so a file and a server together lose the file. Here the
constructor runs as in a notebook (nothing is spawned), then the sinks are set with ``rr.set_sinks``: a
``FileSink``, plus a ``GrpcServerSink`` bound to ``host`` when ``serve`` is on.
"""

from __future__ import annotations

import importlib.util
import json
import socket
import time
from pathlib import Path
from typing import TYPE_CHECKING
from unittest import mock

import numpy as np
import warp as wp

from dbee.viewing.browser import TERRAIN_COLOR, terrain_mesh
from dbee.viewing.frames import BODIES, Frame, Scene, thrust_arrows

if TYPE_CHECKING:
    import pyarrow as pa

APP_ID = "dbee"
THRUST_COLOR = (1.0, 0.45, 0.0)
PLOTS = {"pitch_deg": "pitch [deg]", "thrust_n": "thrust [N]", "power_w": "power [W]"}  # entity -> title
FRAME_TIMELINE = "frame"
INSTALL = "pip install 'rerun-sdk~=0.41.0'"


def body_entity(world: int, body: str) -> str:
    """Entity path of one body's Transform3D."""
    return f"/bodies/world_{world:03d}/{body}"


def plot_entity(name: str, world: int) -> str:
    """Entity path of one world's time series ``name`` (a key of :data:`PLOTS`)."""
    return f"/plots/{name}/world_{world:03d}"


def read_rrd(path: Path) -> dict[str, pa.Table]:
    """Rows of recording ``path`` per entity path, read with rerun's own ``rerun.chunk.RrdReader`` (its first
    recording store): the time-varying chunks of each entity concatenated and sorted by the ``frame`` timeline
    (missing columns null), the static ones under ``"<entity>:static"``. Columns are named as rerun names them:
    ``frame``, ``time``, ``Transform3D:translation``, ``Scalars:scalars``, ..."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no rerun recording")
    parts: dict[str, list[pa.Table]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        key = chunk.entity_path + (":static" if chunk.is_static else "")
        parts.setdefault(key, []).append(pa.Table.from_batches([chunk.to_record_batch()]))
    tables = {}
    for key, pieces in parts.items():
        table = pa.concat_tables(pieces, promote_options="permissive")
        if FRAME_TIMELINE in table.column_names:
            table = table.sort_by(FRAME_TIMELINE)
        tables[key] = table
    return tables


def port_is_free(host: str, port: int) -> bool:
    """Whether a TCP server could bind ``host``:``port`` now."""
    with socket.socket() as probe:
        try:
            probe.bind((host, port))
        except OSError:
            return False
    return True


class RerunRecorder:
    """A :class:`~dbee.viewing.frames.Sink` recording ``path`` (``.rrd``), written under a temporary name and
    moved into place on close.

    ``serve``: also serve the recording live on ``host`` (localhost by default): the gRPC server on ``grpc_port``
    and Rerun's web viewer on ``web_port``; after the last frame they stay served ``linger`` [s] (``inf``: until
    Ctrl-C). ``thrust_scale`` [m/N]: arrow length per newton of thrust.
    """

    def __init__(
        self,
        path: Path,
        serve: bool = False,
        host: str = "127.0.0.1",
        web_port: int = 9090,
        grpc_port: int = 9876,
        linger: float = float("inf"),
        thrust_scale: float = 0.05,
        verbose: bool = True,
    ):
        if importlib.util.find_spec("rerun") is None:
            raise ImportError(f"--viewer rerun needs the rerun-sdk package: {INSTALL}")
        self.path = Path(path)
        if self.path.suffix != ".rrd":
            raise ValueError(f"rerun recording {self.path}: the name must end in .rrd")
        if thrust_scale <= 0.0 or linger < 0.0:
            raise ValueError(f"RerunRecorder: thrust_scale {thrust_scale} must be > 0 and linger {linger} >= 0")
        for port in (web_port, grpc_port):
            if not 0 < port < 65536:
                raise ValueError(f"RerunRecorder: port {port} is not in 1..65535")
        if serve and web_port == grpc_port:
            raise ValueError(f"RerunRecorder: the web viewer and the gRPC server need two ports (both {web_port})")
        if serve:  # rerun only logs a busy port, and serves nothing: refuse it here
            for bind, port, flag in ((host, grpc_port, "--grpc-port"), ("0.0.0.0", web_port, "--port")):
                if not port_is_free(bind, port):
                    raise ValueError(f"port {port} on {bind} is in use: choose another with {flag}")
        self.serve, self.host, self.web_port, self.grpc_port = serve, host, web_port, grpc_port
        self.linger = float(linger)
        self.thrust_scale = float(thrust_scale)
        self.verbose = verbose
        self.viewer = None
        self.scene: Scene | None = None
        self.frames = 0
        self.url: str | None = None  # the web viewer's address, when serving

    @property
    def _tmp(self) -> Path:
        return self.path.with_name(self.path.stem + ".tmp" + self.path.suffix)

    def open(self, scene: Scene) -> None:
        try:
            import newton.viewer
            import rerun as rr
            import rerun.blueprint as rrb
            from newton._src.viewer import viewer_rerun
        except ImportError as error:
            raise ImportError(f"--viewer rerun needs the rerun-sdk package: {INSTALL}") from error
        if viewer_rerun.rr is None:
            raise ImportError(f"newton.viewer.ViewerRerun could not import rerun: {INSTALL}")
        self.scene = scene
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp.unlink(missing_ok=True)
        # As in a notebook, the constructor spawns and serves nothing; the sinks are set below.
        with mock.patch.object(viewer_rerun, "is_jupyter_notebook", return_value=True):
            viewer = newton.viewer.ViewerRerun(app_id=APP_ID, keep_historical_data=True, keep_scalar_history=True)
        viewer.is_jupyter_notebook = False
        self.viewer = viewer
        blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(name="DoubleBee", origin="/"),
                rrb.Vertical(*(rrb.TimeSeriesView(name=title, origin=f"/plots/{key}") for key, title in PLOTS.items())),
                column_shares=[3, 1],
            ),
            rrb.TimePanel(timeline=FRAME_TIMELINE),
        )
        sinks = [rr.FileSink(self._tmp)]
        if self.serve:
            server = rr.GrpcServerSink(bind_ip=self.host, port=self.grpc_port)
            sinks.append(server)
        rr.set_sinks(*sinks, default_blueprint=blueprint)
        if self.serve:
            rr.serve_web_viewer(web_port=self.web_port, open_browser=False, connect_to=server.uri)
            self.url = f"http://{self.host}:{self.web_port}/?url={server.uri}"
            if self.verbose:
                print(f"[play] rerun: open {self.url} in a browser, or: rerun --connect {server.uri}", flush=True)
        rr.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        description = {**scene.info, "worlds": list(scene.worlds), "control_dt_s": scene.control_dt,
                       "asset_path": str(scene.asset_path), "weight_n": scene.weight,
                       "terrain_path": None if scene.terrain_path is None else str(scene.terrain_path)}  # fmt: skip
        rr.log("/dbee", rr.TextDocument(json.dumps(description, indent=2), media_type="text/plain"), static=True)
        self.terrain = terrain_mesh(scene.terrain_path) if scene.terrain_path is not None else None
        viewer.show_static = self.terrain is None  # without the render surface, the terrain's collider boxes
        viewer.set_model(scene.model)
        viewer.set_world_offsets((0.0, 0.0, 0.0))  # worlds keep their places on the shared terrain
        if len(scene.worlds) < scene.world_count:
            viewer.set_visible_worlds(list(scene.worlds))

    def frame(self, frame: Frame) -> None:
        import rerun as rr

        viewer, scene = self.viewer, self.scene
        if frame.state is None:
            raise ValueError("RerunRecorder needs frames that carry a newton.State")
        viewer.begin_frame(frame.time)
        rr.set_time(FRAME_TIMELINE, sequence=frame.index)
        device = scene.model.device
        if self.terrain is not None and self.frames == 0:
            points, indices = self.terrain
            viewer.log_mesh("/terrain", wp.array(points, dtype=wp.vec3, device=device),
                            wp.array(indices, dtype=wp.int32, device=device), color=TERRAIN_COLOR)  # fmt: skip
        viewer.log_state(frame.state)
        starts, ends = thrust_arrows(scene, frame, self.thrust_scale)
        viewer.log_arrows(
            "/thrust",
            wp.array(starts.astype(np.float32), dtype=wp.vec3, device=device),
            wp.array(ends.astype(np.float32), dtype=wp.vec3, device=device),
            THRUST_COLOR,
            width=0.006,
        )
        pitch, thrust = np.degrees(frame.pitch(scene)), frame.thrust.sum(axis=1)
        for world in scene.worlds:
            for body, index in zip(BODIES, scene.bodies[world], strict=True):
                q = frame.body_q[index]
                pose = rr.Transform3D(translation=q[:3], quaternion=rr.Quaternion(xyzw=q[3:]))
                rr.log(body_entity(world, body), pose)
            values = {"pitch_deg": pitch[world], "thrust_n": thrust[world], "power_w": frame.power[world]}
            for key, value in values.items():
                rr.log(plot_entity(key, world), rr.Scalars(float(value)))
        viewer.end_frame()
        self.frames += 1

    def stop(self) -> None:
        """End the lingering after the last frame."""
        self.linger = 0.0

    def close(self) -> None:
        if self.viewer is None:
            return
        try:
            if self.serve and self.frames > 0 and self.linger > 0.0:
                if self.verbose:
                    hold = "until Ctrl-C" if self.linger == float("inf") else f"for {self.linger:.0f} s"
                    print(f"[play] rollout finished; serving {self.url} {hold}", flush=True)
                end = time.monotonic() + self.linger
                while time.monotonic() < end and self.linger > 0.0:
                    time.sleep(0.1)
        except KeyboardInterrupt:
            pass
        finally:
            viewer, self.viewer = self.viewer, None
            viewer.close()  # rr.disconnect: flushes the file sink (with its footer), stops the servers
        if self.frames == 0:
            self._tmp.unlink(missing_ok=True)
            return
        if not self._tmp.is_file() or self._tmp.stat().st_size == 0:
            raise OSError(f"rerun wrote no recording to {self._tmp}")
        self._tmp.replace(self.path)
