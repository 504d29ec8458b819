"""The weighted reward terms per control step of training runs, from their ``log.jsonl``: what a policy
pays each step (tilt, heading, energy) against what it earns (target, align), over the last iterations.

    python scripts/runs.py reward-terms runs/flat_spec runs/flat_progress_init_ew1 --last 50

Prints one row per run; ``--json`` also writes them. The control period is the run's asset's
(``dbee:control:rate``; the default asset when the run names none).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

from dbee.asset import load_robot_params, open_stage
from dbee.evaluation import write_json_atomic
from dbee.learning.runlog import per_step_terms, read_log
from dbee.runs import prog
from dbee.sim import DEFAULT_ASSET

PROG = prog(__name__)


@dataclass(frozen=True)
class Args:
    runs: list[Path] = field(default_factory=list)
    last: int = 50  # [iterations] the window at the end of each log
    json: Path | None = None


def control_dt(run: Path) -> float:
    """[s] the control period of the asset the run trained on."""
    config = json.loads((run / "config.json").read_text()) if (run / "config.json").is_file() else {}
    asset = config.get("config", {}).get("task", {}).get("asset") or DEFAULT_ASSET
    return 1.0 / load_robot_params(open_stage(asset)).control_rate


def main(args: Args) -> int:
    rows = {}
    try:
        for run in args.runs:
            rows[str(run)] = per_step_terms(read_log(run), control_dt(Path(run)), args.last)
    except (FileNotFoundError, ValueError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    names = [k for k in next(iter(rows.values())) if k not in ("rows", "steps")] if rows else []
    print(f"{'run':40s} {'steps':>6s} " + " ".join(f"{n:>8s}" for n in names))
    for run, terms in rows.items():
        print(f"{run:40s} {terms['steps']:6.0f} " + " ".join(f"{terms.get(n, float('nan')):8.3f}" for n in names))
    if args.json is not None:
        write_json_atomic(args.json, {"last": args.last, "per_step": rows})
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="run directories (with log.jsonl)")
    p.add_argument("--last", type=int, default=d.last, help="iterations at the end of each log")
    p.add_argument("--json", type=Path, default=d.json)
    return Args(**vars(p.parse_args(argv)))
