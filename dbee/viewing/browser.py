"""A live browser view of a rollout through ``newton.viewer.ViewerViser`` (the ``viser`` package).

The page shows the 3D scene (terrain, robots, rotor thrust arrows) and, in the side panel, Newton's
"Simulation" folder (its *Pause* checkbox and *Step* button stop and advance the rollout), a "DoubleBee"
folder with the world selection and a status line, and live plots of the selected world's pitch [deg],
total thrust [N] and electrical power [W]. The server binds to localhost only.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import warp as wp

from dbee.viewing.frames import Frame, Scene, thrust_arrows

ALL = "all"
PLOTS = ("pitch [deg]", "thrust [N]", "power [W]")
HISTORY = 1000  # [frames] plotted: 20 s at 50 Hz
TERRAIN_COLOR = (0.62, 0.58, 0.52)


def terrain_mesh(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The render surface ``/Terrain/surface`` of a terrain USD (dbee.terrain.write_usd) as points (3 T, 3)
    [m] and indices (3 T,), every triangle with corners of its own so that the browser shades it flat;
    None when the file or the mesh is missing."""
    from pxr import Usd, UsdGeom

    if not Path(path).is_file():
        return None
    stage = Usd.Stage.Open(str(path))  # held: a prim outlives its stage only as an invalid handle
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Terrain/surface"))
    if not mesh:
        return None
    points = np.asarray(mesh.GetPointsAttr().Get(), np.float32)
    triangles = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int32)
    return points[triangles], np.arange(len(triangles), dtype=np.int32)


class ViserView:
    """A :class:`~dbee.viewing.frames.Sink` serving ``http://host:port``.

    ``speed``: frames are paced to at most ``speed`` x real time (0: as fast as they come); ``linger`` [s]:
    how long the page stays served after the last frame (``inf``: until Ctrl-C). ``thrust_scale`` [m/N].
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        speed: float = 1.0,
        linger: float = float("inf"),
        thrust_scale: float = 0.05,
        verbose: bool = True,
    ):
        if speed < 0.0 or linger < 0.0:
            raise ValueError(f"ViserView: speed {speed} and linger {linger} must be >= 0")
        self.host, self.port, self.speed, self.linger = host, port, speed, linger
        self.thrust_scale = thrust_scale
        self.verbose = verbose
        self.viewer = None
        self.scene: Scene | None = None
        self.last: Frame | None = None
        self.history: list[np.ndarray] = []  # per frame: (world_count, 3) pitch [deg], thrust [N], power [W]
        self._selected: str = ALL
        self._requested: str | None = None
        self._clock = 0.0
        self._stop = threading.Event()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.viewer.server.get_port() if self.viewer else self.port}"

    def open(self, scene: Scene) -> None:
        try:
            import newton.viewer

            viewer = newton.viewer.ViewerViser(
                host=self.host, port=self.port, verbose=False, label="DoubleBee", plot_history_size=HISTORY
            )
        except ImportError as error:
            raise ImportError("--viewer viser needs the viser package: pip install 'viser>=1.1,<1.2'") from error
        self.viewer, self.scene = viewer, scene
        # The terrain as one mesh (its USD's render surface): the collider boxes, each a size of its own,
        # would reach the browser as hundreds of separate meshes. Without the file, the boxes it is.
        self.terrain = terrain_mesh(scene.terrain_path) if scene.terrain_path is not None else None
        viewer.show_static = self.terrain is None
        viewer.set_model(scene.model)
        viewer.set_world_offsets((0.0, 0.0, 0.0))  # worlds keep their places on the shared terrain
        if len(scene.worlds) < scene.world_count:
            viewer.set_visible_worlds(list(scene.worlds))
        options = (ALL, *(str(w) for w in scene.worlds)) if len(scene.worlds) > 1 else (str(scene.worlds[0]),)
        self._selected = options[0]
        gui = viewer.server.gui
        # ViewerViser makes its "Plots" folder on the first plot, after its long "Visualization" folder;
        # made here first, the plots sit near the top of the panel, beside the 3D view.
        viewer._plot_folder = gui.add_folder("Plots", order=2.0)
        with gui.add_folder("DoubleBee", order=1.0):
            self.world_handle = gui.add_dropdown("World", options=options, initial_value=options[0])
            self.status = gui.add_markdown("waiting for the first frame")

        @self.world_handle.on_update
        def _on_world(event) -> None:  # viser's thread: hand the choice to the rollout's thread
            self._requested = str(event.target.value)

        if self.verbose:
            print(f"[play] viser: open {self.url} in a browser", flush=True)

    # -- the rollout's thread ---------------------------------------------------------------------

    def _plotted_world(self) -> int:
        return self.scene.worlds[0] if self._selected == ALL else int(self._selected)

    def _apply_selection(self) -> bool:
        """Switch worlds if the page asked; True when it did (plots refilled from the history)."""
        choice, self._requested = self._requested, None
        if choice is None or choice == self._selected:
            return False
        self._selected = choice
        worlds = list(self.scene.worlds) if choice == ALL else [int(choice)]
        self.viewer.set_visible_worlds(worlds if len(worlds) < self.scene.world_count else None)
        w = self._plotted_world()
        for i, name in enumerate(PLOTS):
            for k, row in enumerate(self.history[-HISTORY:]):
                self.viewer.log_scalar(name, float(row[w, i]), clear=k == 0)
        return True

    def _shown_worlds(self) -> list[int]:
        return list(self.scene.worlds) if self._selected == ALL else [int(self._selected)]

    def _render(self, frame: Frame, plot: bool) -> None:
        viewer, scene = self.viewer, self.scene
        viewer.begin_frame(frame.time)
        if self.terrain is not None and self.last is None:
            points, indices = self.terrain
            device = scene.model.device
            viewer.log_mesh("terrain", wp.array(points, dtype=wp.vec3, device=device),
                            wp.array(indices, dtype=wp.int32, device=device), color=TERRAIN_COLOR)  # fmt: skip
        viewer.log_state(frame.state)
        starts, ends = thrust_arrows(scene, frame, self.thrust_scale, self._shown_worlds())
        viewer.log_arrows(
            "thrust",
            wp.array(starts.astype(np.float32), dtype=wp.vec3, device=scene.model.device),
            wp.array(ends.astype(np.float32), dtype=wp.vec3, device=scene.model.device),
            (1.0, 0.45, 0.0),
        )
        if plot:
            w = self._plotted_world()
            for i, name in enumerate(PLOTS):
                viewer.log_scalar(name, float(self.history[-1][w, i]))
        w = self._plotted_world()
        state = "running" if frame.active[w] else "finished"
        self.status.content = f"t = {frame.time:.2f} s, frame {frame.index}; world {w} {state}"
        viewer.end_frame()

    def frame(self, frame: Frame) -> None:
        scene = self.scene
        if self.last is None:
            base = frame.body_q[scene.bodies[scene.worlds[0], 0], :3]
            self.viewer.set_camera(wp.vec3(*(base + np.array([-3.0, -3.0, 3.0]))), pitch=-35.0, yaw=45.0)
        thrust = frame.thrust.sum(axis=1)
        self.history.append(np.column_stack([np.degrees(frame.pitch(scene)), thrust, frame.power]))
        self._apply_selection()
        self._render(frame, plot=True)
        self.last = frame
        # Paused: keep the page live (selection, re-render) until Pause is cleared or Step is pressed.
        while self.viewer.is_running() and not self._stop.is_set() and not self.viewer.should_step():
            if self._apply_selection():
                self._render(frame, plot=False)
            time.sleep(0.05)
        if self.speed > 0.0:
            wait = self._clock + scene.control_dt / self.speed - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
        self._clock = time.monotonic()

    def stop(self) -> None:
        """End the lingering after the last frame (from any thread)."""
        self._stop.set()

    def close(self) -> None:
        if self.viewer is None:
            return
        try:
            if self.last is not None and self.linger > 0.0:
                if self.verbose:
                    hold = "until Ctrl-C" if self.linger == float("inf") else f"for {self.linger:.0f} s"
                    print(f"[play] rollout finished; serving {self.url} {hold}", flush=True)
                end = time.monotonic() + self.linger
                while time.monotonic() < end and self.viewer.is_running() and not self._stop.is_set():
                    self.viewer.should_step()  # handles the page's events
                    if self._apply_selection():
                        self._render(self.last, plot=False)
                    time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        finally:
            viewer, self.viewer = self.viewer, None
            viewer.close()
