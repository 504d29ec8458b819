"""Evaluate a controller on the differentiable stair task, the model refinement optimises; writes OUT/summary.json.

    python scripts/evaluate_differentiable.py --controller runs/ppo_hybrid/policy.pt --worlds 64 --out runs/deval

The gradient path's model (``dbee.tasks.differentiable``: SemiImplicit, randomised robots as the MuJoCo task's
but for the wheels, friction x --friction-scale) is not the MuJoCo task ``scripts/evaluate.py`` runs; set the
two side by side to see whether a change that pays on one pays on the other. Each world runs its first
episode; --airborne-wheel-scale applies the same ablation as evaluate.py. Exit status 0 after a completed
evaluation, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import warp as wp
from dbee.tasks.differentiable import DifferentiableStairTask, DifferentiableTaskConfig
from dbee.tasks.stair import StairTaskConfig

from dbee.evaluation import (
    AirborneWheelScale,
    PolicyLoadError,
    evaluate_differentiable,
    make_controller,
    write_json_atomic,
)
from dbee.provenance import record

TERRAINS = ("single_stair", "gap8", "flat")  # the fixed-goal tiles the differentiable task builds


@dataclass(frozen=True)
class Args:
    controller: str = "decoupled"  # decoupled, random, constant:a1,...,a6 or a TorchScript policy path
    terrain: str = "single_stair"
    worlds: int = 64
    device: str = "cpu"
    seed: int = 0  # randomisation and spawn jitter
    episode_length: float = DifferentiableTaskConfig().episode_length_s  # [s]
    randomization: float = StairTaskConfig().randomization  # [-] domain-randomisation half-width (the MuJoCo task's)
    spawn_jitter: float = DifferentiableTaskConfig().spawn_jitter  # [m]
    yaw_jitter: float = DifferentiableTaskConfig().yaw_jitter  # [rad]
    friction_scale: float = DifferentiableTaskConfig().friction_scale  # [-] SemiImplicit friction calibration
    airborne_wheel_scale: float | None = None  # ablation: wheel actions x this while both wheels are off the ground
    out: Path = Path("runs/eval_differentiable")


def main(args: Args) -> int:
    problem = None
    if args.terrain not in TERRAINS:
        problem = f"--terrain {args.terrain!r}: the differentiable task builds {', '.join(TERRAINS)}"
    elif args.worlds < 1 or not args.episode_length > 0.0:
        problem = "--worlds must be at least 1 and --episode-length a positive time in s"
    elif args.airborne_wheel_scale is not None and not math.isfinite(args.airborne_wheel_scale):
        problem = f"--airborne-wheel-scale {args.airborne_wheel_scale}: give a finite factor"
    if problem is not None:
        print(f"evaluate_differentiable.py: error: {problem}", file=sys.stderr)
        return 2
    try:
        task_cfg = StairTaskConfig(world_count=args.worlds, device=args.device, seed=args.seed, terrain=args.terrain,
                                   randomization=args.randomization, terrain_dir=args.out / "terrain")  # fmt: skip
        cfg = DifferentiableTaskConfig(task=task_cfg, episode_length_s=args.episode_length,
                                       spawn_jitter=args.spawn_jitter, yaw_jitter=args.yaw_jitter,
                                       friction_scale=args.friction_scale)  # fmt: skip
    except ValueError as error:
        print(f"evaluate_differentiable.py: error: {error}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    task = DifferentiableStairTask(cfg)
    try:
        controller, described = make_controller(args.controller, task.layout, args.worlds, task.torch_device)
    except (PolicyLoadError, ValueError) as error:
        print(f"evaluate_differentiable.py: error: {error}", file=sys.stderr)
        return 2
    if args.airborne_wheel_scale is not None:
        controller = AirborneWheelScale(controller, task.layout, args.airborne_wheel_scale)
        described = {**described, "airborne_wheel_scale": args.airborne_wheel_scale}
    result = evaluate_differentiable(task, controller)
    arguments = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
    task_record = asdict(cfg)
    task_record["task"] = cfg.task.to_dict()
    summary = {**record(task.device), **result, "controller": described, "arguments": arguments, "task": task_record}
    write_json_atomic(args.out / "summary.json", summary)
    energy = result["success_energy_j_mean"]
    print(f"{described['name']} on the differentiable {args.terrain}: success {result['success_rate']:.2f} over "
          f"{result['episodes']} episodes, energy per success "
          f"{energy if energy is not None else float('nan'):.1f} J; wrote {args.out / 'summary.json'}")  # fmt: skip
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default=d.controller)
    p.add_argument("--terrain", default=d.terrain, help=f"one of {', '.join(TERRAINS)}")
    p.add_argument("--worlds", type=int, default=d.worlds, help="worlds = episodes (each world's first)")
    p.add_argument("--device", default=d.device)
    p.add_argument("--seed", type=int, default=d.seed, help="randomisation and spawn jitter seed")
    p.add_argument("--episode-length", type=float, default=d.episode_length, help="[s] episode timeout")
    p.add_argument("--randomization", type=float, default=d.randomization,
                   help="[-] domain-randomisation half-width; 0: the nominal robot in every world")  # fmt: skip
    p.add_argument("--spawn-jitter", type=float, default=d.spawn_jitter, help="[m] spawn offset half-width")
    p.add_argument("--yaw-jitter", type=float, default=d.yaw_jitter, help="[rad] spawn yaw half-width")
    p.add_argument("--friction-scale", type=float, default=d.friction_scale,
                   help="[-] friction x this (SemiImplicit vs MuJoCo: docs/notebook/2026-12-24.md)")  # fmt: skip
    p.add_argument("--airborne-wheel-scale", type=float, default=d.airborne_wheel_scale,
                   help="ablation: wheel actions x this while both wheels are off the ground")  # fmt: skip
    p.add_argument("--out", type=Path, default=d.out)
    return Args(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
