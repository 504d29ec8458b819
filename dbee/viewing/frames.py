"""Run a controller in the stair task and hand every control step to viewer sinks.

A rollout shows each world's *first* episode: the task resets a finished world in the same step, so a
world that has finished holds its last pose (and thrust, power) until the others finish or the step
budget runs out. Frames are at the control rate (50 Hz), frame 0 is the state after the reset.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import newton
import numpy as np
import warp as wp

from dbee.evaluation import Controller
from dbee.trace import advance

if TYPE_CHECKING:  # the task is passed in: dbee never imports dbee.tasks at run time
    from dbee.tasks.stair import StairTask

BODIES = ("base", "left_arm", "right_arm", "left_wheel", "right_wheel")  # the asset's body prims under /DoubleBee
ARMS = (1, 2)  # positions of the arms in BODIES, left first (the actuator pairs' order)


@dataclass(frozen=True)
class Scene:
    """What a rollout shows: the model, the worlds on display and where their bodies are."""

    model: newton.Model
    worlds: tuple[int, ...]  # the worlds shown
    bodies: np.ndarray  # (world_count, len(BODIES)) body index of each world's bodies, BODIES order
    asset_path: Path  # the robot USD the bodies come from (referenced by USD stages)
    terrain_path: Path | None  # the terrain USD (dbee.terrain.write_usd), None without one
    control_dt: float  # [s] one frame
    rotor_position: np.ndarray  # (2, 3) [m] propeller hub in the arm frame, left first
    weight: float  # [N] robot weight m g
    info: dict = field(default_factory=dict)  # description for records (controller, terrain, ...)

    @property
    def world_count(self) -> int:
        return int(self.bodies.shape[0])


@dataclass
class Frame:
    """One control step. Arrays cover every world of the model; SI units."""

    index: int
    time: float  # [s]
    body_q: np.ndarray  # (body_count, 7) [m, quaternion xyzw] world poses, finished worlds held
    thrust: np.ndarray  # (world_count, 2) [N] per rotor, left first
    power: np.ndarray  # (world_count,) [W] electrical, rotors + wheels
    active: np.ndarray  # (world_count,) bool: the world's first episode still runs
    state: newton.State | None = None  # a physics state holding ``body_q``, for Newton's viewers

    def pitch(self, scene: Scene) -> np.ndarray:
        """Base pitch [rad] per world, positive leaning forward (as ``dbee.baseline.pitch_from_gravity``)."""
        return pitch_from_quaternion(self.body_q[scene.bodies[:, 0], 3:])


class Sink(Protocol):
    """A viewer fed by :func:`run`: opened once, one call per frame, closed at the end."""

    def open(self, scene: Scene) -> None: ...

    def frame(self, frame: Frame) -> None: ...

    def close(self) -> None: ...


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` (..., 3) rotated by unit quaternions ``q`` (..., 4, xyzw)."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def pitch_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Pitch [rad] about body +y of orientations ``q`` (..., 4, xyzw): atan2(g_x, -g_z) of gravity in the body."""
    conjugate = np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)
    g = rotate(conjugate, np.broadcast_to(np.array([0.0, 0.0, -1.0]), q.shape[:-1] + (3,)))
    return np.arctan2(g[..., 0], -g[..., 2])


def robot_bodies(model: newton.Model) -> np.ndarray:
    """(world_count, len(BODIES)) body indices, found by label (``.../base``) and world."""
    labels = list(model.body_label)
    world = model.body_world.numpy()
    count = int(world.max()) + 1
    out = np.full((count, len(BODIES)), -1, np.int64)
    for i, label in enumerate(labels):
        name = label.rsplit("/", 1)[-1]
        if name in BODIES and world[i] >= 0:
            out[world[i], BODIES.index(name)] = i
    if (out < 0).any():
        raise ValueError(f"the model lacks some of the bodies {BODIES} in some world (labels: {labels[:6]} ...)")
    return out


def thrust_arrows(scene: Scene, frame: Frame, scale: float, worlds: Sequence[int] | None = None):
    """Rotor thrust as arrows: starts and ends (2 len(worlds), 3) [m], from each hub along the arm's +z,
    ``scale`` [m/N] long per newton of thrust."""
    worlds = np.asarray(scene.worlds if worlds is None else worlds, dtype=np.int64)
    arms = frame.body_q[scene.bodies[worlds][:, list(ARMS)]]  # (W, 2, 7)
    hubs = arms[..., :3] + rotate(arms[..., 3:], scene.rotor_position[None])
    axis = rotate(arms[..., 3:], np.broadcast_to(np.array([0.0, 0.0, 1.0]), hubs.shape))
    ends = hubs + axis * (scale * frame.thrust[worlds])[..., None]
    return hubs.reshape(-1, 3), ends.reshape(-1, 3)


def select_worlds(world: int, world_count: int) -> tuple[int, ...]:
    """``world`` < 0: every world; else just that one (ValueError when out of range)."""
    if world >= world_count:
        raise ValueError(f"--world {world}: the task has worlds 0..{world_count - 1}")
    return tuple(range(world_count)) if world < 0 else (world,)


def make_scene(task: StairTask, worlds: Sequence[int] | None = None, info: dict | None = None) -> Scene:
    """The scene of ``task``'s simulator, showing ``worlds`` (all when None)."""
    sim = task.sim
    return Scene(
        model=sim.model,
        worlds=tuple(range(task.world_count)) if worlds is None else tuple(worlds),
        bodies=robot_bodies(sim.model),
        asset_path=Path(sim.config.asset).resolve(),
        terrain_path=Path(task.terrain_path).resolve(),
        control_dt=task.control_dt,
        rotor_position=np.asarray(sim.robot.rotor_position, np.float64).reshape(2, 3),
        weight=float(sim.robot.total_mass * sim.config.gravity),
        info=dict(info or {}),
    )


def set_levels(task: StairTask, level: int | None) -> None:
    """Put every world on difficulty ``level`` (None: spread round-robin over the levels, as evaluation does).
    The task keeps a world's level between episodes when its terrain curriculum is off."""
    if task.level_count <= 1:
        return
    if level is not None and not 0 <= level < task.level_count:
        raise ValueError(f"--level {level}: the terrain has levels 0..{task.level_count - 1}")
    levels = np.arange(task.world_count) % task.level_count if level is None else np.full(task.world_count, level)
    task.level.assign(levels.astype(np.int32))


@dataclass
class RunResult:
    """What :func:`run` did: frames shown, each world's end reason ("running" if it outlasted the run)."""

    frames: int
    end_reason: list[str]
    body_q: list[np.ndarray] = field(default_factory=list)  # per frame, when ``keep`` was set


@contextlib.contextmanager
def serving(sinks: Sequence[Sink]):
    """Close every sink when the block ends; on Ctrl-C or a failure first stop the live ones (a browser
    view stops serving) while the recorders keep and write what they have."""
    try:
        yield
    except BaseException:
        for sink in sinks:
            if hasattr(sink, "stop"):
                sink.stop()
        raise
    finally:
        for sink in sinks:
            sink.close()


def run(
    task: StairTask,
    controller: Controller,
    sinks: Sequence[Sink],
    max_steps: int,
    scene: Scene | None = None,
    keep: bool = False,
) -> RunResult:
    """Reset ``task``, run ``controller`` for at most ``max_steps`` control steps (fewer when every world's
    first episode has ended) and show each frame to ``sinks``; ``keep``: return the frames' body poses."""
    scene = scene if scene is not None else make_scene(task)
    sim, n = task.sim, task.world_count
    body_world = sim.model.body_world.numpy()
    views = sim.views
    shown = np.zeros(n, bool)
    shown[list(scene.worlds)] = True
    for sink in sinks:
        sink.open(scene)
    display = sim.model.state()  # what the viewers see: the simulator's state with finished worlds held
    controller.reset(None)
    obs, _ = task.reset()
    running = np.ones(n, bool)
    end = ["running"] * n
    previous: Frame | None = None
    result = RunResult(0, end)
    with serving(sinks):
        for k in range(max_steps + 1):
            frame = Frame(
                index=k,
                time=k * task.control_dt,
                body_q=sim.state.physics.body_q.numpy().astype(np.float64),
                thrust=views.thrust.detach().cpu().numpy().astype(np.float64),
                power=(views.rotor_power.sum(dim=1) + views.wheel_power.sum(dim=1)).detach().cpu().numpy(),
                active=running.copy(),
                state=display,
            )
            if previous is not None:  # finished worlds hold their last frame
                held = ~running
                bodies = held[body_world.clip(0)] & (body_world >= 0)
                frame.body_q[bodies] = previous.body_q[bodies]
                frame.thrust[held], frame.power[held] = previous.thrust[held], previous.power[held]
            _fill_state(display, sim.state.physics, frame.body_q)
            for sink in sinks:
                sink.frame(frame)
            result.frames += 1
            if keep:
                result.body_q.append(frame.body_q.copy())
            previous = frame
            if k == max_steps:
                break
            obs = advance(task, controller, obs, running, end)
            if not (running & shown).any():
                break
    return result


def _fill_state(display: newton.State, source: newton.State, body_q: np.ndarray) -> None:
    for name in ("body_qd", "joint_q", "joint_qd"):
        mine, theirs = getattr(display, name, None), getattr(source, name, None)
        if mine is not None and theirs is not None and mine.shape == theirs.shape:
            wp.copy(mine, theirs)
    display.body_q.assign(body_q.astype(np.float32))
