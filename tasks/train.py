"""Train a stair-traversal policy: the command ``scripts/train.py`` runs (its logic lives here, in
``dbee.tasks.train``, for ``scripts/main.py`` and the tests to call in-process).

    python scripts/train.py --algo ppo --device cuda --worlds 4096 --iterations 1500 --out runs/ppo_hybrid
    python scripts/train.py --algo ppo --device cuda --actuation propellers_only --out runs/ppo_prop
    python scripts/train.py --resume --out runs/ppo_hybrid --time-budget 540   # continue in a 10-minute call
    python scripts/train.py --init runs/ppo_hybrid --energy-weight 0.5 --out runs/ppo_hybrid_ew  # PPO warm start
    python scripts/train.py --algo shac --terrain single_stair --device cuda --worlds 1024 --out runs/shac
    python scripts/train.py --algo refine --init runs/ppo_hybrid/policy.pt --terrain single_stair --out runs/refine
    python scripts/train.py --recipe ppo_gpu --time-budget 400 --out runs/ppo_hybrid   # a named recipe, overridable
    torchrun --nproc_per_node=4 scripts/train.py --device cuda --worlds 4096 --out runs/ppo_4gpu  # 4 x 4096 worlds

``--recipe NAME`` starts from a named recipe (``dbee.learning.recipes``: ``default``, ``ppo_gpu``,
``paired_gains``, ``wheel_gains``); the flags given beside it override it.

Writes ``OUT/config.json`` (the full configuration, commit, device, and these arguments, the recipe's name
among them), ``OUT/log.jsonl`` (one line per iteration), ``OUT/tensorboard/``, ``OUT/checkpoint.pt`` (atomic,
resumable; the one it replaced stays as ``OUT/checkpoint_previous.pt``), ``OUT/policy.pt`` (TorchScript:
normaliser + network + mean action, for scripts/evaluate.py) and ``OUT/summary.json``.

``--resume`` continues the run in OUT from its checkpoint (``checkpoint_previous.pt`` where ``checkpoint.pt`` is
damaged), cuts ``log.jsonl`` back to the checkpoint's iteration (rows an interrupted run logged after it, and a
torn last line, would otherwise stand twice), and keeps the run's configuration: every flag but --iterations,
--time-budget, --checkpoint-every, --no-tensorboard and --device comes from the run's config.json, and one given
with another value is refused by name. Bad flags exit 2 with one line saying which and what to give.

``--algo shac`` (short-horizon actor-critic through the differentiable dynamics) and ``--algo refine`` (the
same, starting from ``--init POLICY.pt`` with a trust-region anchor) train on
``dbee.tasks.differentiable`` (the fused solver at 1e-3 s, ``--differentiable-solver``; surrogate reward;
fixed-goal terrains, default single_stair) and write the same files; see ``dbee.learning.shac``.

Under torchrun (``WORLD_SIZE`` > 1; several nodes through torchrun's usual rendezvous) every rank simulates its
own ``--worlds`` worlds (the count is per rank) on its own device: ``cuda:LOCAL_RANK`` over NCCL (NVLink multicast
off: ``NCCL_NVLS_ENABLE=0`` unless set) or, with ``--device cpu``, the CPU over gloo. Rank r is seeded
``--seed + r``; only rank 0 prints and writes OUT (the others build their terrain in a temporary folder); the
env-step counts and steps/s are totals over ranks; ``--resume`` loads OUT/checkpoint.pt on every rank, so OUT
must be visible to every node. See docs/design.md, "Multi-GPU training".

``--algo ppo --init POLICY.pt`` warm-starts a new PPO run: the policy's observation normaliser and actor MLP
are copied in, the critic starts fresh and learns alone for ``--critic-warmup`` iterations (default 10) while
the actor is frozen, and the action std starts at ``--init-std`` (default 0.4). It is for continuing a policy
under a changed reward (``--energy-weight``) or terrain; the observation must match its run. Its actuation
may grow: from a wheels-only run, ``--actuation hybrid`` starts the rotor and tilt actions at exactly 0 (off,
level), since that run never trained them (a ground-first curriculum; the policy run's config.json says which).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

from dbee.tasks.rsl import train_stair
from dbee.tasks.stair import TERRAIN_LAYOUTS, StairTaskConfig

from dbee.actuation import ACTION_GROUPS, newly_enabled_actions
from dbee.learning import distributed
from dbee.learning.ppo import PPOConfig, TrainConfig, TrainingDivergedError
from dbee.learning.recipes import RECIPES, settings_of
from dbee.learning.resume import given_fields, plain_arguments, resumed_arguments
from dbee.learning.shac import REFINE_PARAMETERS, ShacConfig, ShacTrainConfig, train_shac
from dbee.observation import NO_SENSING_NOISE, SensingNoise

ALGOS = ("ppo", "shac", "refine")


@dataclass(frozen=True)
class Args:
    algo: str = "ppo"
    device: str | None = None
    worlds: int = 4096
    iterations: int = 1500
    time_budget: float = math.inf  # [s]
    actuation: str = "hybrid"
    terrain: str | None = None  # None: pyramid for ppo, single_stair for shac/refine
    # [m] the single stair's step (any algo; 0.129 is the pyramid's top level, where refinement on the 0.10 m
    # stair lost episodes: docs/notebook/2026-12-24.md, 2026-12-24)
    stair_height: float = StairTaskConfig().stair_height
    # ppo: the pyramid's layout (StairTaskConfig.terrain_layout): "shared_grid" (dbee's level grid) or "per_world"
    # (the paper's one pyramid per world, difficulty by the goal-distance curriculum; issue 41)
    terrain_layout: str = StairTaskConfig().terrain_layout
    observation: str = "scan6x6"
    # clamp the measured observation terms to the sensor ranges; --no-observation-limits: the ablation
    saturate_observation: bool = True
    seed: int = 0
    out: Path = Path("runs/ppo")
    resume: bool = False
    steps_per_env: int = 24
    checkpoint_every: int = 50
    tensorboard: bool = True
    init: Path | None = None  # refine, or ppo warm start: the TorchScript policy to start from (or its run directory)
    horizon: int = ShacConfig().horizon  # shac/refine window [control steps]
    anchor_weight: float | None = None  # shac/refine; None: 0 for shac, 1.0 for refine
    energy_weight: float | None = None  # energy term weight (ppo: task; shac/refine: surrogate); None: SPEC's 0.05
    target_term: str = StairTaskConfig().target_term  # "level" (SPEC) or "progress" (StairTaskConfig; any algo)
    progress_speed: float = StairTaskConfig().progress_speed  # [m/s] ppo, progress target: the pace that earns 1
    gamma: float | None = None  # ppo discount per control step; None: PPOConfig's 0.99
    asset: Path | None = None  # ppo: the robot USD or an override layer over it; None: the shipped asset
    critic_warmup: int | None = None  # [iterations] None: 0 from scratch, 10 from --init (refine, ppo)
    actor_learning_rate: float | None = None  # shac/refine; None: 1e-3 for shac, 1e-4 for refine
    init_std: float | None = None  # exploration std; None: ppo 1.0 (0.4 from --init), shac 0.3, refine 0.05
    # shac/refine: the action groups (dbee.actuation.ACTION_GROUPS) the analytic gradient trains; None: all
    gradient_actions: tuple[str, ...] | None = None
    action_bound_weight: float = ShacConfig().action_bound_weight  # shac/refine: pull of the means into [-1, 1]
    randomization: float = StairTaskConfig().randomization  # [-] domain-randomisation half-width (any algo)
    sensing_noise: bool = True  # the task's sensing noise, bias and delay (dbee.observation.SensingNoise); any algo
    friction_combination: str = StairTaskConfig().friction_combination  # "product" (the paper) or "solver"
    refine_parameters: str = ShacConfig().refine_parameters  # refine: "policy" (every weight), "gains", "paired_gains"
    gain_bounds: tuple[float, float] | None = ShacConfig().gain_bounds  # refine, gains: [-] the box they stay in
    # shac/refine: the differentiable task's spawn jitter [m], yaw jitter [rad], friction calibration [-] and
    # episode timeout [s] (DifferentiableTaskConfig's defaults; fields PPO has no use for are refused for ppo)
    spawn_jitter: float | None = None
    yaw_jitter: float | None = None
    friction_scale: float | None = None
    episode_length_s: float | None = None
    solver: str | None = None  # shac/refine: the differentiable task's solver (DifferentiableTaskConfig: fused)
    # the named recipe (dbee.learning.recipes) whose arguments these start from; recorded in config.json
    recipe: str = "default"
    # (0.4: the action std the converged 4096-world hybrid PPO run ended with, runs/ppo_hybrid/log.jsonl)
    # the fields set on the command line (parse fills it); None: those that differ from their defaults. A resume
    # takes every other one from the run (resolve_resume)
    given: tuple[str, ...] | None = None


RESUME_CHANGEABLE = ("iterations", "time_budget", "checkpoint_every", "tensorboard", "device", "resume", "out")
"""The flags a resume may change: the budget, the bookkeeping and the device. The run keeps every other one, and
these too where the resume leaves them out, except RESUME_FRESH."""
RESUME_FRESH = ("time_budget", "resume", "out", "device")
"""This invocation's own, whatever the run recorded: its time budget, the resume itself, its folder, its device."""
FLAGS = {"saturate_observation": "--no-observation-limits", "tensorboard": "--no-tensorboard",
         "episode_length_s": "--episode-length"}  # fmt: skip
"""The flags whose names are not their field's."""


def flag(name: str) -> str:
    return FLAGS.get(name, "--" + name.replace("_", "-"))


def recorded_arguments(out: Path) -> dict | None:
    """The arguments the run in ``out`` recorded (``config.json``'s ``config.arguments``); None where it has no
    config.json or recorded none (runs from before 2026-12-25: the checkpoint's configuration is checked)."""
    path = Path(out) / "config.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text()).get("config", {}).get("arguments")
    except (json.JSONDecodeError, AttributeError) as error:
        raise ValueError(f"--resume: {path} is not a run's JSON record ({error}); it holds the configuration "
                         "a resumed run keeps: restore it, or start a new --out") from None  # fmt: skip


def resolve_resume(args: Args) -> Args:
    """``--resume``: the run's own value (its config.json) for every flag this command leaves out, bar
    RESUME_CHANGEABLE; a ValueError naming every flag given with a value other than the run's."""
    if not args.resume:
        return args
    resumed, kept, conflicts = resumed_arguments(args, recorded_arguments(args.out), RESUME_CHANGEABLE,
                                                 fresh=RESUME_FRESH)  # fmt: skip
    if conflicts:
        listed = ", ".join(f"{flag(name)} {value} (the run's: {theirs})" for name, value, theirs in conflicts)
        raise ValueError(f"--resume: {listed}; a resumed run keeps its configuration ({args.out / 'config.json'}): "
                         "leave those flags out, or start a new --out")  # fmt: skip
    if kept and os.environ.get("RANK", "0") == "0":  # under torchrun every rank resolves; one says so
        print("resume: the run's own " + ", ".join(f"{flag(name)} {value}" for name, value in kept.items()))
    return resumed


def gradient_action_indices(groups: tuple[str, ...] | None) -> tuple[int, ...] | None:
    """Action indices of the named groups (``ACTION_GROUPS``), or None (all actions) for None or "all"."""
    if groups is None or "all" in groups:
        return None
    unknown = [g for g in groups if g not in ACTION_GROUPS]
    if unknown:
        raise ValueError(f"--gradient-actions {' '.join(unknown)}: choose from all {' '.join(ACTION_GROUPS)}")
    return tuple(sorted({i for g in groups for i in ACTION_GROUPS[g]}))


def terrain_of(args: Args) -> str:
    return args.terrain if args.terrain is not None else ("pyramid" if args.algo == "ppo" else "single_stair")


def policy_file(init: Path) -> Path:
    return Path(init) / "policy.pt" if Path(init).is_dir() else Path(init)


def init_neutral_actions(init: Path, actuation: str) -> tuple[int, ...]:
    """The actions a warm start from ``init`` should start at 0: those its run (``config.json`` beside the policy)
    held at their neutral and ``actuation`` enables. A policy without its run's config.json gives none."""
    run_config = init.parent / "config.json"
    if not run_config.is_file():
        return ()
    try:
        source = json.loads(run_config.read_text()).get("config", {}).get("task", {}).get("actuation")
    except json.JSONDecodeError as error:
        message = (f"--init {init}: {run_config} is not valid JSON ({error.msg}); it says which actuation the "
                   "policy was trained under: repair it, or move it away to start no action at 0")  # fmt: skip
        raise ValueError(message) from error
    if source is None:
        return ()
    neutral = newly_enabled_actions(source, actuation)
    if neutral:
        print(f"--init {init}: trained {source}; its actions {list(neutral)} (never trained there) start at 0")
    return neutral


def check_ignored_flags(args: Args) -> None:
    """``--progress-speed`` only acts on the progress target term, ``--stair-height`` only on the single stair:
    refuse them where they would be ignored."""
    if args.target_term != "progress" and args.progress_speed != StairTaskConfig().progress_speed:
        raise ValueError(f"--progress-speed {args.progress_speed} sets the progress target term's pace: add "
                         "--target-term progress, or leave --progress-speed out")  # fmt: skip
    if args.terrain_layout != StairTaskConfig().terrain_layout and args.algo != "ppo":
        raise ValueError(f"--terrain-layout {args.terrain_layout} lays out the PPO task's terrain; the differentiable "
                         "task (--algo shac or refine) builds its own: leave --terrain-layout out")  # fmt: skip
    if args.stair_height != StairTaskConfig().stair_height and terrain_of(args) != "single_stair":
        raise ValueError(f"--stair-height {args.stair_height} sets the single stair's step: add --terrain "
                         f"single_stair, or leave --stair-height out (the terrain is {terrain_of(args)})")  # fmt: skip


DIFFERENTIABLE_FIELDS = {
    "spawn_jitter": "--spawn-jitter",
    "yaw_jitter": "--yaw-jitter",
    "friction_scale": "--friction-scale",
    "episode_length_s": "--episode-length",
    "solver": "--differentiable-solver",
}
"""Args fields that only the differentiable task (shac/refine) reads, with their flags."""


def config(args: Args) -> tuple[StairTaskConfig, TrainConfig]:
    """The stair task's and the PPO run's configuration from the flags (``--init``: a warm start)."""
    check_ignored_flags(args)
    init = None if args.init is None else policy_file(args.init)
    if args.resume and "init" in given_fields(args):  # an --init the resumed run recorded is its own
        raise ValueError("--resume continues OUT/checkpoint.pt; --init starts a new run: give one of them")
    given = [f for f in DIFFERENTIABLE_FIELDS if getattr(args, f) is not None]
    if given:
        flags = " ".join(DIFFERENTIABLE_FIELDS[f] for f in given)
        raise ValueError(f"{flags}: settings of the differentiable task (--algo shac or refine), not of PPO's")
    if args.gain_bounds is not None:
        raise ValueError("--gain-bounds bounds a gain refinement's gains (--algo refine), not a PPO run's")
    task = StairTaskConfig(world_count=args.worlds, device=args.device, actuation=args.actuation,
                           terrain=terrain_of(args), observation=args.observation, target_term=args.target_term,
                           saturate_observation=args.saturate_observation,
                           progress_speed=args.progress_speed, terrain_dir=args.out / "terrain",
                           asset=args.asset, randomization=args.randomization,
                           stair_height=args.stair_height, friction_combination=args.friction_combination,
                           sensing=SensingNoise() if args.sensing_noise else NO_SENSING_NOISE,
                           terrain_layout=args.terrain_layout)  # fmt: skip
    if args.asset is not None and not Path(args.asset).is_file():
        raise FileNotFoundError(f"--asset {args.asset}: no such USD file (omit it for the shipped asset)")
    if args.energy_weight is not None:  # a stated departure from SPEC's 0.05, recorded in config.json
        task = replace(task, weights=replace(task.weights, energy=args.energy_weight))
    std = args.init_std if args.init_std is not None else (0.4 if init is not None else PPOConfig().init_std)
    warmup = args.critic_warmup if args.critic_warmup is not None else (10 if init is not None else 0)
    ppo = replace(PPOConfig(), steps_per_env=args.steps_per_env, init_std=std)
    if args.gamma is not None:
        ppo = replace(ppo, gamma=args.gamma)
    neutral = () if init is None else init_neutral_actions(init, args.actuation)
    return task, TrainConfig(ppo=ppo, seed=args.seed, iterations=args.iterations, time_budget_s=args.time_budget,
                             out=args.out, resume=args.resume, checkpoint_every=args.checkpoint_every,
                             tensorboard=args.tensorboard, init=init, critic_warmup=warmup,
                             init_neutral_actions=neutral, arguments=plain_arguments(args))  # fmt: skip


def shac_config(args: Args) -> tuple[object, ShacTrainConfig]:
    """The differentiable task's and the SHAC/refinement run's configuration from the flags."""
    from dbee.tasks.differentiable import DifferentiableTaskConfig

    check_ignored_flags(args)
    refine = args.algo == "refine"
    init = args.init
    if refine:
        if init is None:
            raise ValueError("--algo refine needs --init POLICY.pt (e.g. runs/ppo_hybrid/policy.pt)")
        init = policy_file(init)
    elif init is not None:
        raise ValueError("--init is for --algo refine; --algo shac trains from scratch")
    task = StairTaskConfig(world_count=args.worlds, device=args.device, actuation=args.actuation,
                           terrain=terrain_of(args), observation=args.observation, seed=args.seed,
                           target_term=args.target_term, progress_speed=args.progress_speed,
                           terrain_dir=args.out / "terrain", randomization=args.randomization,
                           saturate_observation=args.saturate_observation, stair_height=args.stair_height,
                           friction_combination=args.friction_combination)  # fmt: skip
    if args.gamma is not None:
        raise ValueError("--gamma is a PPO setting; shac/refine take their discount from ShacConfig")
    if args.asset is not None:
        raise ValueError("--asset is a PPO setting; the differentiable task (shac/refine) simulates the shipped asset")
    chosen = {f: getattr(args, f) for f in DIFFERENTIABLE_FIELDS}
    diff = DifferentiableTaskConfig(task=task, energy_weight=args.energy_weight,
                                    **{f: v for f, v in chosen.items() if v is not None})  # fmt: skip

    def pick(value, shac_default, refine_default):
        return value if value is not None else (refine_default if refine else shac_default)

    shac = ShacConfig(horizon=args.horizon, anchor_weight=pick(args.anchor_weight, 0.0, 1.0),
                      critic_warmup=pick(args.critic_warmup, 0, 10),
                      actor_learning_rate=pick(args.actor_learning_rate, 1.0e-3, 1.0e-4),
                      init_std=pick(args.init_std, 0.3, 0.05),
                      gradient_actions=gradient_action_indices(args.gradient_actions),
                      refine_parameters=args.refine_parameters,
                      gain_bounds=None if args.gain_bounds is None else tuple(args.gain_bounds),
                      action_bound_weight=args.action_bound_weight)  # fmt: skip
    neutral = () if init is None else init_neutral_actions(init, args.actuation)
    return diff, ShacTrainConfig(shac=shac, seed=args.seed, iterations=args.iterations,
                                 time_budget_s=args.time_budget, checkpoint_every=args.checkpoint_every,
                                 out=args.out, resume=args.resume, init=init,
                                 init_neutral_actions=neutral, arguments=plain_arguments(args))  # fmt: skip


def main_shac(args: Args) -> int:
    from dataclasses import asdict

    from dbee.tasks.differentiable import DifferentiableStairTask

    try:
        diff, cfg = shac_config(args)
        env = DifferentiableStairTask(diff)
        task_record = asdict(diff)
        task_record["task"] = diff.task.to_dict()
        summary = train_shac(cfg, env, task_record)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except TrainingDivergedError as error:
        print(f"error: {error}", file=sys.stderr)
        return 3
    print(f"{summary['status']}: {summary['iterations_done']} iterations, {summary['env_steps']} env steps, "
          f"{summary['wall_s']:.0f} s -> {args.out}")  # fmt: skip
    return 0


def main(args: Args) -> int:
    try:
        args = resolve_resume(args)
        if not distributed.launched():  # under torchrun, distributed.init checks each rank's device
            distributed.check_device(args.device)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.algo not in ALGOS:
        print(f"--algo {args.algo}: choose one of {ALGOS}", file=sys.stderr)
        return 2
    if not args.resume and (Path(args.out) / "log.jsonl").is_file():  # its log would run on into the old one's
        print(f"error: --out {args.out} already holds a run (log.jsonl): add --resume to continue it, or choose a "
              "new --out", file=sys.stderr)  # fmt: skip
        return 2
    if args.algo != "ppo":
        return main_shac(args)
    try:
        ctx = distributed.init(args.device) if distributed.launched() else distributed.context()
    except distributed.DistributedSetupError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    distributed.quiet_unless_main(ctx)
    scratch = None if ctx.is_main else tempfile.TemporaryDirectory(prefix=f"dbee-rank{ctx.rank}-")
    try:
        task, train_cfg = config(args)
        if ctx.is_distributed:  # this rank's GPU; only rank 0 writes under OUT
            task = replace(task, device=ctx.device, terrain_dir=task.terrain_dir if scratch is None else scratch.name)
        summary = train_stair(task, train_cfg, progress=ctx.is_main)
    except (ValueError, FileNotFoundError) as error:
        print(f"error (rank {ctx.rank}): {error}" if ctx.is_distributed else f"error: {error}", file=sys.stderr)
        return 2
    except TrainingDivergedError as error:  # raised on every rank together
        if ctx.is_main:
            print(f"error: {error}", file=sys.stderr)
        return 3
    finally:
        distributed.shutdown()
        if scratch is not None:
            scratch.cleanup()
    if not ctx.is_main:
        return 0
    print(f"{summary['status']}: {summary['iterations_done']} iterations, {summary['env_steps']} env steps, "
          f"{summary['wall_s']:.0f} s -> {args.out}")  # fmt: skip
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default=d.recipe, choices=list(RECIPES),
                   help="a named recipe (dbee.learning.recipes): its arguments replace the defaults, the flags "
                   "given here override it")  # fmt: skip
    p.add_argument("--algo", default=d.algo, choices=list(ALGOS))
    p.add_argument("--device", default=d.device, help="cpu or cuda (default: Warp's default device)")
    p.add_argument("--worlds", type=int, default=d.worlds, help="worlds per process (per rank under torchrun)")
    p.add_argument("--iterations", type=int, default=d.iterations)
    p.add_argument("--time-budget", type=float, default=d.time_budget, help="[s] stop and checkpoint before this")
    p.add_argument("--actuation", default=d.actuation, choices=["hybrid", "wheels_only", "propellers_only"])
    p.add_argument(
        "--terrain",
        default=d.terrain,
        choices=["pyramid", "single_stair", "gap8", "flat"],
        help="default: pyramid for ppo, single_stair for shac/refine (fixed-goal tiles only)",
    )
    p.add_argument("--stair-height", type=float, default=d.stair_height, help="[m] the single stair's step")
    p.add_argument("--terrain-layout", default=d.terrain_layout, choices=list(TERRAIN_LAYOUTS),
                   help="ppo: the level grid in world -1, or the paper's one pyramid per world (issue 41)")  # fmt: skip
    p.add_argument("--observation", default=d.observation, choices=["scan6x6", "paper23"])
    p.add_argument("--no-observation-limits", dest="saturate_observation", action="store_false",
                   help="no clamping to the sensor ranges (ablation: docs/notebook/2026-12-24.md)")  # fmt: skip
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", type=Path, default=d.out)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--steps-per-env", type=int, default=d.steps_per_env)
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--no-tensorboard", dest="tensorboard", action="store_false")
    p.add_argument("--init", type=Path, default=d.init, help="refine / ppo warm start: a policy.pt or its run dir")
    p.add_argument("--horizon", type=int, default=d.horizon, help="shac/refine window [control steps]")
    p.add_argument("--anchor-weight", type=float, default=d.anchor_weight, help="shac/refine trust region weight")
    p.add_argument("--energy-weight", type=float, default=d.energy_weight, help="energy term weight")
    p.add_argument(
        "--target-term",
        default=d.target_term,
        choices=["level", "progress"],
        help="level = SPEC's exp(-d^2/sigma^2) per step; progress = distance gained per step (shac/refine: the "
        "surrogate's same forms)",
    )
    p.add_argument(
        "--progress-speed",
        type=float,
        default=d.progress_speed,
        help="--target-term progress: the speed [m/s] whose distance per step earns 1",
    )
    p.add_argument("--gamma", type=float, default=d.gamma, help="ppo discount per control step (default 0.99)")
    p.add_argument("--asset", type=Path, default=d.asset, help="ppo: robot USD or override layer (edit_asset.py)")
    p.add_argument("--critic-warmup", type=int, default=d.critic_warmup, help="critic-only iterations")
    p.add_argument("--actor-learning-rate", type=float, default=d.actor_learning_rate)
    p.add_argument("--init-std", type=float, default=d.init_std, help="exploration noise std [-]")
    p.add_argument(
        "--action-bound-weight",
        type=float,
        default=d.action_bound_weight,
        help="shac/refine: weight of relu(|mean| - 1)^2, which pulls saturated means back where they have a gradient",
    )
    p.add_argument(
        "--gradient-actions",
        nargs="+",
        default=d.gradient_actions,
        help="shac/refine: action groups the analytic gradient trains (all, wheels, servos, rotors; default all)",
    )
    p.add_argument("--refine-parameters", default=d.refine_parameters, choices=list(REFINE_PARAMETERS),
                   help="refine: policy = every weight; gains = the policy frozen, per-action output gains with a "
                   "wheel on the ground and with both off it (dbee.learning.gains); paired_gains = left and right "
                   "share them")  # fmt: skip
    p.add_argument("--gain-bounds", nargs=2, type=float, default=d.gain_bounds, metavar=("LOW", "HIGH"),
                   help="refine with --refine-parameters gains or paired_gains: [-] keep every gain in [LOW, HIGH] "
                   "(projected after each step; default unbounded)")  # fmt: skip
    p.add_argument(
        "--no-sensing-noise",
        dest="sensing_noise",
        action="store_false",
        help="exact observations (the noise ablation's other arm; runs before 2026-12-25's second session)",
    )
    p.add_argument(
        "--friction-combination",
        default=d.friction_combination,
        choices=["product", "solver"],
        help="robot/terrain friction pair: the paper's product (0.64) or MuJoCo's larger of the two (0.8)",
    )
    p.add_argument("--randomization", type=float, default=d.randomization,
                   help="[-] randomisation half-width: mass, inertia, friction, thrust, servo speed")  # fmt: skip
    p.add_argument("--spawn-jitter", type=float, default=d.spawn_jitter, help="shac/refine: [m] spawn offset")
    p.add_argument("--yaw-jitter", type=float, default=d.yaw_jitter, help="shac/refine: [rad] spawn yaw")
    p.add_argument("--friction-scale", type=float, default=d.friction_scale,
                   help="shac/refine: the differentiable model's contact friction x this (default 1)")  # fmt: skip
    p.add_argument("--differentiable-solver", dest="solver", choices=["fused", "semi_implicit"], default=d.solver,
                   help="shac/refine: the differentiable task's solver (default fused, at 1e-3 s; semi_implicit at "
                        "5e-5 s, the task before 2026-12-25)")  # fmt: skip
    p.add_argument(
        "--episode-length",
        dest="episode_length_s",
        type=float,
        default=d.episode_length_s,
        help="shac/refine: [s] the differentiable task's episode timeout (default 4; MuJoCo's is 20)",
    )
    # Which flags were given: a namespace whose every field is already set keeps argparse from filling in the
    # defaults, so what is still UNSET afterwards was left out (a resume takes those from the run).
    unset = object()
    namespace = argparse.Namespace(**{name: unset for name in vars(p.parse_args([]))})
    a = vars(p.parse_args(argv, namespace=namespace))
    chosen = {name: value for name, value in a.items() if value is not unset}
    # --recipe: its arguments count as given (a resume refuses a recipe whose values differ from the run's)
    settings = settings_of(chosen.get("recipe"))
    given = tuple(sorted({*chosen, *settings}))
    return Args(**{**settings, **chosen}, given=given)
