"""Per-window means of a training log's keys, and the last value of others: how a run moved over its
iterations (docs/notebook/2026-12-24.md, 2026-12-23, the refinement's own-model table).

    python scripts/runs.py log-windows runs/refine_paired_s0 --every 50 \\
        --mean episode/success_rate episode/energy_j episode/length_s window_return --last gains/contact_0
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from dbee.learning.runlog import read_log
from dbee.runs import prog

PROG = prog(__name__)


@dataclass(frozen=True)
class Args:
    run: Path = Path("runs/refine")
    every: int = 50  # [iterations] per window
    mean: tuple[str, ...] = ("episode/success_rate", "episode/energy_j", "episode/length_s", "window_return")
    last: tuple[str, ...] = ()  # keys reported at each window's last row (e.g. gains)


def windows(rows: list[dict], every: int, mean: tuple[str, ...], last: tuple[str, ...]) -> list[dict]:
    """One dict per window of ``every`` rows: first/last iteration, the mean of each ``mean`` key over its rows
    with a finite value (NaN where none), and each ``last`` key at the window's last row."""
    if every < 1:
        raise ValueError(f"--every {every}: give at least 1 iteration")
    out = []
    for start in range(0, len(rows), every):
        chunk = rows[start : start + every]
        row = {"first": chunk[0].get("iteration", start), "last": chunk[-1].get("iteration", start + len(chunk) - 1)}
        for key in mean:
            values = [r[key] for r in chunk if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
            row[key] = sum(values) / len(values) if values else math.nan
        for key in last:
            row[key] = chunk[-1].get(key, math.nan)
        out.append(row)
    return out


def main(args: Args) -> int:
    try:
        table = windows(read_log(args.run), args.every, args.mean, args.last)
    except (FileNotFoundError, ValueError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    keys = [*args.mean, *args.last]
    print("iterations | " + " | ".join(keys))
    for row in table:
        print(f"{row['first']}-{row['last']} | " + " | ".join(f"{row[k]:.4g}" for k in keys))
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a run directory of scripts/train.py (log.jsonl)")
    p.add_argument("--every", type=int, default=d.every, help="iterations per window")
    p.add_argument("--mean", nargs="*", default=list(d.mean), help="keys averaged over each window")
    p.add_argument("--last", nargs="*", default=list(d.last), help="keys taken at each window's last row")
    a = p.parse_args(argv)
    return Args(run=a.run, every=a.every, mean=tuple(a.mean), last=tuple(a.last))
