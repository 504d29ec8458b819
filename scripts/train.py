"""Train a stair-traversal policy.

    python scripts/train.py --algo ppo --device cuda --worlds 4096 --iterations 1500 --out runs/ppo_hybrid
    python scripts/train.py --algo ppo --device cuda --actuation propellers_only --out runs/ppo_prop
    python scripts/train.py --resume --out runs/ppo_hybrid --time-budget 540   # continue in a 10-minute call
    torchrun --nproc_per_node=4 scripts/train.py --device cuda --worlds 4096 --out runs/ppo_4gpu  # 4 x 4096 worlds

Writes ``OUT/config.json`` (the full configuration, commit, device), ``OUT/log.jsonl`` (one line per
iteration), ``OUT/tensorboard/``, ``OUT/checkpoint.pt`` (atomic, resumable), ``OUT/policy.pt``
(TorchScript: normaliser + network + mean action, for scripts/evaluate.py) and ``OUT/summary.json``.

Under torchrun (``WORLD_SIZE`` > 1; several nodes through torchrun's usual rendezvous) every rank simulates its
own ``--worlds`` worlds (the count is per rank) on its own device: ``cuda:LOCAL_RANK`` over NCCL (NVLink multicast
off: ``NCCL_NVLS_ENABLE=0`` unless set) or, with ``--device cpu``, the CPU over gloo. Rank r is seeded
``--seed + r``; only rank 0 prints and writes OUT (the others build their terrain in a temporary folder); the
env-step counts and steps/s are totals over ranks; ``--resume`` loads OUT/checkpoint.pt on every rank, so OUT
must be visible to every node. See docs/design.md, "Multi-GPU training".
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import warp as wp
from dbee.tasks.rsl import train_stair
from dbee.tasks.stair import StairTaskConfig

from dbee.learning import distributed
from dbee.learning.ppo import PPOConfig, TrainConfig, TrainingDivergedError


@dataclass(frozen=True)
class Args:
    algo: str = "ppo"
    device: str | None = None
    worlds: int = 4096
    iterations: int = 1500
    time_budget: float = math.inf  # [s]
    actuation: str = "hybrid"
    terrain: str = "pyramid"
    observation: str = "scan6x6"
    seed: int = 0
    out: Path = Path("runs/ppo")
    resume: bool = False
    steps_per_env: int = 24
    checkpoint_every: int = 50
    tensorboard: bool = True


def config(args: Args) -> tuple[StairTaskConfig, TrainConfig]:
    task = StairTaskConfig(world_count=args.worlds, device=args.device, actuation=args.actuation,
                           terrain=args.terrain, observation=args.observation,
                           terrain_dir=args.out / "terrain")  # fmt: skip
    return task, TrainConfig(ppo=replace(PPOConfig(), steps_per_env=args.steps_per_env), seed=args.seed,
                       iterations=args.iterations, time_budget_s=args.time_budget, out=args.out, resume=args.resume,
                       checkpoint_every=args.checkpoint_every, tensorboard=args.tensorboard)  # fmt: skip


def main(args: Args) -> int:
    if args.algo != "ppo":
        print(f"--algo {args.algo}: only 'ppo' exists so far", file=sys.stderr)
        return 2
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
    p.add_argument("--algo", default=d.algo, choices=["ppo"])
    p.add_argument("--device", default=d.device, help="cpu or cuda (default: Warp's default device)")
    p.add_argument("--worlds", type=int, default=d.worlds, help="worlds per process (per rank under torchrun)")
    p.add_argument("--iterations", type=int, default=d.iterations)
    p.add_argument("--time-budget", type=float, default=d.time_budget, help="[s] stop and checkpoint before this")
    p.add_argument("--actuation", default=d.actuation, choices=["hybrid", "wheels_only", "propellers_only"])
    p.add_argument("--terrain", default=d.terrain, choices=["pyramid", "single_stair", "gap8", "flat"])
    p.add_argument("--observation", default=d.observation, choices=["scan6x6", "paper23"])
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", type=Path, default=d.out)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--steps-per-env", type=int, default=d.steps_per_env)
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--no-tensorboard", dest="tensorboard", action="store_false")
    a = vars(p.parse_args(argv))
    return Args(**a)


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
