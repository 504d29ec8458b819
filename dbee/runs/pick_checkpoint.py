"""Pick the best of a training run's kept policies (``RUN/checkpoints/policy_N.pt``) by its training log:
the one whose last ``--window`` iterations before it had the highest mean ``--metric``. A run's last
policy can be worse than an earlier one (docs/notebook/2026-12-24.md, "A PPO hybrid run that learned to loiter").

    python scripts/runs.py pick-checkpoint runs/ppo_hybrid                       # by training-time success
    python scripts/evaluate.py --controller "$(python scripts/runs.py pick-checkpoint runs/ppo_hybrid)" ...

Prints the policy's path alone on stdout (for the shell) and the choice on stderr; ``--json`` also writes it.
Training-time success is measured on the curriculum's own goals: evaluate the pick before trusting it.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from dbee.evaluation import write_json_atomic
from dbee.learning.runlog import best_checkpoint, read_log
from dbee.runs import prog

PROG = prog(__name__)


@dataclass(frozen=True)
class Args:
    run: Path = Path("runs/ppo_hybrid")
    metric: str = "episode/success_rate"  # any numeric key of log.jsonl
    window: int = 10  # [iterations] before each checkpoint
    json: Path | None = None


def main(args: Args) -> int:
    try:
        path, iteration, score = best_checkpoint(args.run, read_log(args.run), args.metric, args.window)
    except (FileNotFoundError, ValueError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    print(f"{PROG}: iteration {iteration}, mean {args.metric} {score:.4g} over the {args.window} "
          f"iterations before it", file=sys.stderr)  # fmt: skip
    print(path)
    if args.json is not None:
        write_json_atomic(args.json, {"run": str(args.run), "policy": str(path), "iteration": iteration,
                                      "metric": args.metric, "window": args.window, "score": score})  # fmt: skip
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a run directory of scripts/train.py (log.jsonl, checkpoints/)")
    p.add_argument("--metric", default=d.metric, help="a numeric key of log.jsonl")
    p.add_argument("--window", type=int, default=d.window, help="iterations before each checkpoint")
    p.add_argument("--json", type=Path, default=d.json)
    return Args(**vars(p.parse_args(argv)))
