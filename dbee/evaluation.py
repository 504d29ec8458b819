"""Evaluation of a controller on the stair task (SPEC §3, §4): success, energy, power, failure modes and
per-difficulty results over a fixed number of finished episodes; the summary file and its plot.

Controllers share one small protocol (:class:`Controller`): ``reset(mask)`` for the worlds that start a
new episode and ``__call__(observation) -> action``, observation (N, layout.size), action (N, 6) in
[-1, 1]. Three kinds exist: the decoupled baseline (:mod:`dbee.baseline`), uniform random actions, and a
TorchScript policy file (:func:`load_torchscript_policy`, what ``scripts/train.py`` exports as ``policy.pt``).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
import torch

from dbee.atomic import replaced_atomically, write_text_atomic
from dbee.baseline import PRESETS, DecoupledController
from dbee.kernels.reward import END_REASONS
from dbee.observation import ObservationLayout

if TYPE_CHECKING:  # the task is passed in: dbee never imports dbee.tasks at run time
    from dbee.tasks.stair import StairTask

# Failure modes, disjoint: "asymmetric_contact" is a timeout stuck with one wheel on the upper tread and the other
# below (the paper's second failure mode): the terrain under the two wheel centres differs by more than
# StairTaskConfig.asymmetry_fraction of the step height (kernels/contact.py::asymmetric_contact), whether or not
# both wheels touch; "timeout" is every other timeout. Together with the successes they add up to the episodes.
# Until 2026-12-25 the class was "timeout_asymmetric_contact", a timeout whose two contact flags differed: it
# missed both wheels touching at different heights and counted one wheel lifted on flat ground.
FAILURE_MODES = ("timeout", "asymmetric_contact", "collision", "out_of_bounds", "non_finite")
CONTROLLER_KINDS = ("decoupled", "random")  # or a path to a TorchScript policy
# [m] evaluation goal distance per terrain: the stairs' 2.0 m is the task's own default (the goal sits 1 m
# beyond a step 1 m ahead); on the pyramid 4.0 m from the central platform puts the goal on the top border.
DEFAULT_GOAL_DISTANCE = {"pyramid": 4.0, "single_stair": 2.0, "gap8": 2.0, "flat": 2.0}


class Controller(Protocol):
    """What :func:`evaluate` drives: one action per world and step, state cleared per world on reset."""

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forget the state of the worlds in ``mask`` (bool (N,)); all when None."""

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Action in [-1, 1], shape (N, 6), from the observation (N, layout.size)."""


class RandomController:
    """Uniform actions in [-1, 1]^6 from a seeded generator on ``device``; stateless."""

    def __init__(self, world_count: int, seed: int = 0, device: str | torch.device = "cpu"):
        self.world_count = world_count
        self.device = torch.device(device)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def reset(self, mask: torch.Tensor | None = None) -> None:
        pass

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Action in [-1, 1], shape (world_count, 6)."""
        uniform = torch.rand(self.world_count, 6, generator=self.generator, device=self.device)
        return 2.0 * uniform - 1.0


class AirborneWheelScale:
    """An ablation wrapper: ``controller``'s wheel actions (0, 1) times ``scale`` in the worlds whose observation
    flags both wheels off the ground, every other action as it was. ``scale`` 0 asks whether a policy needs
    its wheel references in the air (spun-up wheels are reaction wheels for pitch: docs/notebook/2026-12-24.md)."""

    def __init__(self, controller: Controller, layout: ObservationLayout, scale: float):
        if not math.isfinite(scale):
            raise ValueError(f"airborne wheel scale = {scale}: give a finite factor (0 zeroes them)")
        self.controller, self.scale = controller, float(scale)
        self.contact = layout.slices()["wheel_contact"]

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self.controller.reset(mask)

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """The wrapped controller's action (N, 6), wheel columns scaled where both contact flags are 0."""
        action = self.controller(observation).clone()
        airborne = (observation[:, self.contact] < 0.5).all(dim=1)
        action[airborne, 0:2] = action[airborne, 0:2] * self.scale
        return action


class ConstantController:
    """The same action in every world and step (open loop: standing still, driving straight); stateless."""

    def __init__(self, action: tuple[float, ...], world_count: int, device: str | torch.device = "cpu"):
        values = torch.as_tensor(action, dtype=torch.float32)
        if values.shape != (6,) or not torch.isfinite(values).all() or values.abs().max() > 1.0:
            raise ValueError(
                f"constant action {tuple(action)}: give six finite values in [-1, 1] (wheel L, wheel R, "
                "tilt L, tilt R, rotor L, rotor R), e.g. constant:0.1,0.1,0,0,0,0"
            )
        self.action = values.to(device).expand(world_count, 6).clone()

    def reset(self, mask: torch.Tensor | None = None) -> None:
        pass

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Action in [-1, 1], shape (world_count, 6)."""
        return self.action


class PolicyLoadError(ValueError):
    """A checkpoint that cannot serve as a controller; the message names the file and the fix."""


class NonFiniteActionError(ValueError):
    """The controller returned a NaN or infinite action; the message names the world, its episode and step.
    :func:`evaluate` stops there, before the task is stepped with it: its episodes so far are not a summary."""


class TorchScriptController:
    """A stateless TorchScript policy: ``module(observation (N, size)) -> action (N, 6)``."""

    def __init__(self, module: torch.jit.ScriptModule, layout: ObservationLayout, path: Path):
        self.module = module
        self.layout = layout
        self.path = path

    def reset(self, mask: torch.Tensor | None = None) -> None:
        pass

    @torch.no_grad()
    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Action, shape (N, 6); the task clips it to [-1, 1]."""
        action = self.module(observation)
        if not isinstance(action, torch.Tensor) or action.shape != (observation.shape[0], 6):
            shape = tuple(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__
            raise PolicyLoadError(
                f"{self.path}: the policy returned {shape} for observations {tuple(observation.shape)}; "
                "expected one action tensor of shape (N, 6)"
            )
        return action


def load_torchscript_policy(
    path: str | Path, layout: ObservationLayout, device: str | torch.device
) -> TorchScriptController:
    """The TorchScript policy in ``path``, on ``device``, checked on one zero observation of ``layout``."""
    path = Path(path)
    if not path.is_file():
        raise PolicyLoadError(f"{path}: checkpoint not found (give --controller decoupled, random or a policy file)")
    try:
        module = torch.jit.load(str(path), map_location=torch.device(device))
    except (RuntimeError, ValueError, OSError) as exc:
        raise PolicyLoadError(
            f"{path}: not a TorchScript policy; export one with torch.jit.script(policy).save(path), a module "
            f"mapping observations (N, {layout.size}) of the {layout.variant} layout to actions (N, 6) "
            "(scripts/train.py writes OUT/policy.pt)"
        ) from exc
    module.eval()
    controller = TorchScriptController(module, layout, path)
    try:
        controller(torch.zeros(1, layout.size, device=torch.device(device)))
    except PolicyLoadError:
        raise
    except RuntimeError as exc:
        raise PolicyLoadError(
            f"{path}: the policy fails on an observation of {layout.size} values ({layout.variant} layout): {exc}"
        ) from exc
    return controller


def end_reason(code: int, asymmetric: int) -> str:
    """The name of an episode's end: ``END_REASONS[code]``, or "asymmetric_contact" for a timeout that the task
    flagged ``asymmetric`` (its ``last_asymmetric``)."""
    reason = END_REASONS[int(code)]
    return "asymmetric_contact" if reason == "timeout" and int(asymmetric) != 0 else reason


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def is_builtin_controller(name: str) -> bool:
    """Whether ``name`` is one of :func:`make_controller`'s named controllers rather than a file path."""
    return name in ("decoupled", "random") or name.startswith(("constant:", "drivehop:"))


def make_controller(
    name: str,
    layout: ObservationLayout,
    world_count: int,
    device: str | torch.device,
    seed: int = 0,
    decoupled_preset: int = 1,
) -> tuple[Controller, dict]:
    """The one loader of the task's controllers: by name (``decoupled``, ``random``, ``constant:a1,...,a6``,
    ``drivehop:SCHEDULE.json``, the scripted drive-and-hop controller of :mod:`dbee.manoeuvre`), a TorchScript
    policy path (``policy.pt``) or an exported ``policy.onnx`` (:class:`dbee.export.OnnxController`), and its
    description for records. (The MAVLink runtime's controllers, numpy and one vehicle, are
    :func:`dbee.deploy.policy.load_runtime_controller`'s.)"""
    if name == "decoupled":
        if decoupled_preset not in PRESETS:
            raise ValueError(f"decoupled preset {decoupled_preset}: choose one of {sorted(PRESETS)}")
        cfg = PRESETS[decoupled_preset]
        controller = DecoupledController(cfg, layout, world_count, device=device)
        return controller, {"name": "decoupled", "preset": decoupled_preset, "config": asdict(cfg)}
    if name == "random":
        return RandomController(world_count, seed, device), {"name": "random", "seed": seed}
    if name.startswith("constant:"):
        try:
            action = tuple(float(v) for v in name.removeprefix("constant:").split(","))
        except ValueError:
            raise ValueError(f"controller {name!r}: write six numbers after 'constant:', e.g. "
                             "constant:0.1,0.1,0,0,0,0") from None  # fmt: skip
        return ConstantController(action, world_count, device), {"name": "constant", "action": list(action)}
    if name.startswith("drivehop:"):
        from dbee.manoeuvre import load_drive_hop

        path = Path(name.removeprefix("drivehop:")).resolve()
        controller, data = load_drive_hop(path, layout, world_count, device)
        return controller, {"name": "drivehop", "path": str(path), "sha256": file_sha256(path), **data}
    if name.endswith(".onnx"):
        from dbee.export import OnnxController

        path = Path(name)
        if not path.is_file():
            raise ValueError(f"{path}: ONNX policy not found (export one with scripts/export_policy.py)")
        return OnnxController(path, layout, world_count), {"name": "onnx", "path": str(path.resolve())}
    controller = load_torchscript_policy(name, layout, device)
    path = Path(name).resolve()
    return controller, {"name": "torchscript", "path": str(path), "sha256": file_sha256(path)}


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode."""

    world: int
    level: int
    reason: str  # one of END_REASONS, or "asymmetric_contact" (see FAILURE_MODES)
    energy_j: float  # [J]
    length_steps: int  # [control steps]
    duration_s: float  # [s]
    # [J] the part of energy_j the wheels drew, P_rpm(|reference|) summed over the episode's control steps (the
    # reference, and so its power, holds for a whole control step); NaN where it was not recorded
    wheel_energy_j: float = math.nan
    # the world's robot in this episode (DomainRandomization.world_factors: mass_factor, friction_factor [-],
    # thrust_scale and servo_speed_factor [-] per side); empty where it was not recorded
    robot: dict = field(default_factory=dict)

    @property
    def power_w(self) -> float:
        """Average electrical power [W] over the episode."""
        return self.energy_j / self.duration_s if self.duration_s > 0.0 else math.nan


def evaluate(
    task: StairTask,
    controller: Controller,
    episodes: int,
    progress: bool = True,
    progress_every_s: float = 5.0,
    level: int | None = None,
) -> dict:
    """Run ``controller`` in ``task`` until ``episodes`` episodes have finished; returns the summary (see
    :func:`summarize`). Without the terrain curriculum, worlds are spread over the difficulty levels
    round-robin (the task keeps a world's level between episodes); ``level`` puts every world on that one level.

    Each world contributes a fixed quota of its first episodes (``episodes`` spread evenly over the worlds:
    with as many episodes as worlds, one each). Counting episodes as they end, whichever world they come
    from, would over-sample short ones: a world that fails in 1 s would be counted several times while a
    slow success in another world is still running, biasing the success rate and the per-level counts."""
    if episodes < 1:
        raise ValueError(f"episodes = {episodes}: need at least one")
    n = task.world_count
    if level is not None and not 0 <= level < task.level_count:
        raise ValueError(f"level = {level}: the terrain has levels 0..{task.level_count - 1}")
    if not task.cfg.terrain_curriculum and task.level_count > 1:
        levels = np.arange(n) % task.level_count if level is None else np.full(n, level)
        task.level.assign(levels.astype(np.int32))
    controller.reset(None)
    obs, _ = task.reset()
    robots = task.randomizer.world_factors()  # the running episodes' robots, refreshed after each auto-reset
    records: list[EpisodeRecord] = []
    quota = np.full(n, episodes // n) + (np.arange(n) < episodes % n)  # episodes each world contributes
    counted = np.zeros(n, dtype=np.int64)
    wheel_power = task.sim.views.wheel_power  # (N, 2) [W], this control step's, read after the step
    wheel_energy = torch.zeros(n, dtype=torch.float64, device=wheel_power.device)  # [J] per running episode
    started = last_report = time.monotonic()
    steps = 0
    episode_of = np.ones(n, dtype=np.int64)  # each world's running episode, 1 for its first
    step_of = np.zeros(n, dtype=np.int64)  # control steps into it
    while len(records) < episodes:
        level = task.level.numpy().copy()  # the level of the episode that may end in this step
        action = controller(obs)
        check_finite_action(action, obs, episode_of, step_of, level, len(records), episodes)
        obs, _, terminated, truncated, _ = task.step(action)
        step_of += 1
        steps += 1
        # An auto-reset at the step's end leaves this reading as the step drew it (Simulator.reset_worlds).
        wheel_energy += wheel_power.sum(dim=1).double() * task.control_dt
        done_t = terminated | truncated
        done = done_t.cpu().numpy()
        if done.any():
            reasons, energy = task.last_reason.numpy(), task.last_energy.numpy()
            asymmetric = task.last_asymmetric.numpy()
            lengths = task.last_length.numpy()
            wheel = wheel_energy.cpu().numpy()
            for w in np.flatnonzero(done):
                if counted[w] >= quota[w]:
                    continue  # this world's quota is full: later episodes would over-sample short ones
                counted[w] += 1
                reason = end_reason(reasons[w], asymmetric[w])
                length = int(lengths[w])
                records.append(
                    EpisodeRecord(
                        int(w),
                        int(level[w]),
                        reason,
                        float(energy[w]),
                        length,
                        length * task.control_dt,
                        float(wheel[w]),
                        {key: value[w].tolist() for key, value in robots.items()},
                    )
                )
            robots = task.randomizer.world_factors()
            episode_of[done] += 1
            step_of[done] = 0
            wheel_energy[done_t.to(wheel_energy.device)] = 0.0
            controller.reset(done_t)
        now = time.monotonic()
        if progress and (now - last_report >= progress_every_s or len(records) == episodes):
            print(f"[evaluate] episodes {len(records)}/{episodes}, {steps} steps, {now - started:.1f} s", flush=True)
            last_report = now
    summary = summarize(records, task.level_step_height, task.control_dt)
    summary.update(steps=steps, wall_time_s=time.monotonic() - started, world_count=n)
    # [m] per level: the terrain-height difference under the wheels above which a timeout is asymmetric_contact
    summary["asymmetric_contact_threshold_m"] = [float(h) for h in task.level_asymmetry_height.numpy()]
    return summary


def check_finite_action(
    action: torch.Tensor,
    observation: torch.Tensor,
    episode_of: np.ndarray,
    step_of: np.ndarray,
    level: np.ndarray,
    finished: int,
    episodes: int,
) -> None:
    """Raise :class:`NonFiniteActionError` naming the first world whose ``action`` row holds NaN or inf: its
    episode (``episode_of``, 1-based), control step into it (``step_of``), level, and whether its observation
    was finite (a policy fault) or not. One host sync per step, as the done flags already take."""
    finite = torch.isfinite(action).all(dim=1)
    if bool(finite.all()):
        return
    world = int(torch.nonzero(~finite)[0, 0])
    row = action[world].detach().cpu().tolist()
    seen = "a finite observation" if bool(torch.isfinite(observation[world]).all()) else "a non-finite observation"
    raise NonFiniteActionError(
        f"the controller returned a non-finite action {[round(v, 3) for v in row]} in world {world}'s episode "
        f"{int(episode_of[world])} (level {int(level[world])}, after {int(step_of[world])} control steps of it) "
        f"for {seen}; stopped after {finished} of {episodes} episodes, no summary written"
    )


def evaluate_differentiable(
    task, controller: Controller, window: int = 8, progress: bool = True, progress_every_s: float = 5.0
) -> dict:
    """Each world's first episode on the differentiable task (``dbee.tasks.differentiable``: the gradient
    path's nominal SemiImplicit model, no randomisation) under ``controller``, without gradients. Returns the
    success rate, energy and time-to-goal means and the per-episode records (world, success, energy [J],
    length [s]): what a refinement's own model says of a policy, to set beside :func:`evaluate` on MuJoCo.
    Episodes end inside ``window``-step windows; ended worlds restart at the next window (``task.cut``), where
    a timeout is also recognised, so a ``window`` that divides the episode's steps (8 into 200) keeps
    timeouts at their length."""
    n = task.world_count
    first: dict[int, dict] = {}
    controller.reset(None)
    obs = task.reset()
    task.take_finished()
    windows = 0
    limit = task.max_episode_steps // window + 2  # every episode times out by then
    started = last_report = time.monotonic()
    with torch.no_grad():
        while len(first) < n:
            if windows > limit:
                raise RuntimeError(f"evaluate_differentiable: {n - len(first)} worlds never ended an episode")
            obs = task.cut()
            restarted = torch.zeros(n, dtype=torch.bool, device=obs.device)
            for record in task.take_finished():
                restarted[record["world"]] = True
                first.setdefault(record["world"], record)
            if restarted.any():
                controller.reset(restarted)
            for _ in range(window):
                obs, _, _ = task.step(controller(obs))
            windows += 1
            now = time.monotonic()
            if progress and now - last_report >= progress_every_s:
                print(f"[evaluate_differentiable] episodes {len(first)}/{n}, {windows * window} steps, "
                      f"{now - started:.1f} s", flush=True)  # fmt: skip
                last_report = now
    records = [{**first[w], "length_s": first[w]["length"] * task.control_dt} for w in range(n)]
    goals = [r for r in records if r["success"]]
    return {
        "episodes": n,
        "success_rate": len(goals) / n,
        "energy_j_mean": float(np.mean([r["energy"] for r in records])),
        "success_energy_j_mean": _mean([r["energy"] for r in goals]),
        "time_to_goal_s_mean": _mean([r["length_s"] for r in goals]),
        "episode_records": records,
    }


def _mean(values: Sequence[float]) -> float | None:
    values = [v for v in values if math.isfinite(v)]
    return float(np.mean(values)) if values else None


def summarize(records: Sequence[EpisodeRecord], level_step_height: Sequence[float], control_dt: float) -> dict:
    """Success rate, energy [J] and power [W] means, failure modes, time to goal [s] and per-difficulty
    results (step height [m], episodes, success rate, mean energy [J]) of finished episodes."""
    count = len(records)
    valid = [r for r in records if r.reason != "non_finite"]  # their energy is not a number
    goals = [r for r in records if r.reason == "goal"]
    failures = {mode: sum(r.reason == mode for r in records) for mode in FAILURE_MODES}
    per_difficulty = []
    for level, height in enumerate(level_step_height):
        mine = [r for r in records if r.level == level]
        per_difficulty.append(
            {
                "level": level,
                "step_height_m": float(height),
                "episodes": len(mine),
                "success_rate": sum(r.reason == "goal" for r in mine) / len(mine) if mine else None,
                "energy_j_mean": _mean([r.energy_j for r in mine if r.reason != "non_finite"]),
                "power_w_mean": _mean([r.power_w for r in mine if r.reason != "non_finite"]),
            }
        )
    return {
        "episodes": count,
        "success_rate": len(goals) / count if count else None,
        "energy_j_mean": _mean([r.energy_j for r in valid]),
        "energy_j_std": float(np.std([r.energy_j for r in valid])) if valid else None,
        "power_w_mean": _mean([r.power_w for r in valid]),
        "duration_s_mean": _mean([r.duration_s for r in records]),
        "time_to_goal_s_mean": _mean([r.duration_s for r in goals]),
        "time_to_goal_s_min": min((r.duration_s for r in goals), default=None),
        "success_energy_j_mean": _mean([r.energy_j for r in goals]),
        "success_power_w_mean": _mean([r.power_w for r in goals]),
        # where the energy goes: the wheels' share (their reference's P_rpm), the rest is the rotors'
        "wheel_energy_j_mean": _mean([r.wheel_energy_j for r in valid]),
        "success_wheel_energy_j_mean": _mean([r.wheel_energy_j for r in goals]),
        "failures": failures,
        "failure_rates": {mode: k / count if count else None for mode, k in failures.items()},
        "per_difficulty": per_difficulty,
        "control_dt_s": control_dt,
        "episode_records": [
            {
                "world": r.world,
                "level": r.level,
                "reason": r.reason,
                "energy_j": r.energy_j,
                "wheel_energy_j": r.wheel_energy_j,
                "duration_s": r.duration_s,
                "robot": r.robot,
            }
            for r in records
        ],
    }


# ----------------------------------------------------------------------------------------------------
# output


def _json_safe(value):
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def keep_earlier(*paths: Path) -> int | None:
    """Move earlier files at ``paths`` (an evaluation's ``summary.json`` and ``summary.png``) aside to
    ``stem.K.suffix``, with one K for all of them, the first number from 1 that none of them uses yet, so that
    writing them anew loses nothing; returns K (None: none of them was there)."""
    paths = [Path(p) for p in paths]
    if not any(p.exists() for p in paths):
        return None

    def aside(path: Path, k: int) -> Path:
        return path.with_name(f"{path.stem}.{k}{path.suffix}")

    k = 1
    while any(aside(p, k).exists() for p in paths):
        k += 1
    for path in paths:
        if path.exists():
            path.rename(aside(path, k))
    return k


def write_json_atomic(path: Path, data: dict) -> None:
    """``data`` as indented JSON at ``path`` via a temporary file and ``os.replace`` (NaN/inf become null)."""
    write_text_atomic(path, json.dumps(_json_safe(data), indent=2) + "\n")


def plot_summary(summary: dict, path: Path, title: str = "") -> None:
    """Success rate and mean energy per difficulty level, and the outcome breakdown, as a PNG (atomic)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    levels = [row for row in summary["per_difficulty"] if row["episodes"] > 0]
    labels = [f"{row['step_height_m'] * 100:.1f} cm\n(n={row['episodes']})" for row in levels]
    figure = Figure(figsize=(12, 4), layout="constrained")
    FigureCanvasAgg(figure)
    success_axes, energy_axes, outcome_axes = figure.subplots(1, 3)
    positions = np.arange(len(levels))
    success_axes.bar(positions, [100.0 * row["success_rate"] for row in levels], color="tab:green")
    success_axes.set(ylim=(0, 100), ylabel="success [%]", xlabel="step height", title="success per difficulty")
    energy = [row["energy_j_mean"] if row["energy_j_mean"] is not None else 0.0 for row in levels]
    energy_axes.bar(positions, energy, color="tab:orange")
    energy_axes.set(ylabel="mean energy per episode [J]", xlabel="step height", title="energy per difficulty")
    for axes in (success_axes, energy_axes):
        axes.set_xticks(positions, labels)
    outcomes = {"goal": round((summary["success_rate"] or 0.0) * summary["episodes"]), **summary["failures"]}
    names = list(outcomes)
    outcome_axes.barh(
        np.arange(len(names)), list(outcomes.values()), color=["tab:green"] + ["tab:red"] * (len(names) - 1)
    )
    outcome_axes.set_yticks(np.arange(len(names)), [n.replace("_", " ") for n in names])
    outcome_axes.invert_yaxis()
    outcome_axes.set(xlabel="episodes", title=f"outcomes of {summary['episodes']} episodes")
    figure.suptitle(
        (f"{title}: " if title else "")
        + f"success {100.0 * (summary['success_rate'] or 0.0):.0f} %, mean per episode: energy "
        + f"{summary['energy_j_mean'] or 0.0:.0f} J, power {summary['power_w_mean'] or 0.0:.1f} W"
    )
    with replaced_atomically(path) as tmp:
        figure.savefig(tmp, format="png", dpi=100)
