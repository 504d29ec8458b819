"""Pick a refinement's kept policy on validation sets, before any held-out evaluation: among the policies with
no more failed episodes than the start (plus ``--slack``) on every set, the one with the lowest mean paired change
of energy per success (``dbee.paired.select_validated``). The sets are ``runs.py eval-checkpoints`` sweeps of
the same runs on different episodes (a terrain or a seed each).

    python scripts/runs.py eval-checkpoints START RUN --terrain single_stair --seed 7 --out runs/val/stair7
    python scripts/runs.py eval-checkpoints START RUN --terrain pyramid --seed 1 --out runs/val/pyramid1
    python scripts/runs.py select-validated runs/val/stair7 runs/val/pyramid1 --json runs/val/select.json

Prints the chosen policy's path alone on stdout (for the shell) and every candidate on stderr; exits 1 where
none is eligible (nothing on stdout). ``--json`` writes the choice and the candidates.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from dbee.evaluation import write_json_atomic
from dbee.paired import select_validated
from dbee.runs import prog

PROG = prog(__name__)


@dataclass(frozen=True)
class Args:
    sweeps: tuple[Path, ...] = ()  # eval_checkpoints.py --out folders (their checkpoints.json)
    slack: int = 0  # [episodes] failures allowed beyond the start's on each set
    json: Path | None = None


def main(args: Args) -> int:
    try:
        if args.slack < 0:
            raise ValueError(f"--slack {args.slack}: give 0 or more episodes")
        tables = []
        for folder in args.sweeps:
            path = Path(folder) / "checkpoints.json"
            if not path.is_file():
                raise FileNotFoundError(f"{folder}: no checkpoints.json (give an eval_checkpoints.py --out folder)")
            tables.append(json.loads(path.read_text())["rows"])
        choice, candidates = select_validated(tables, args.slack)
    except (FileNotFoundError, ValueError, KeyError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    for c in candidates:
        changes = ", ".join(f"{100 * x:+.1f} %" for x in c["changes"])
        mark = "*" if c is choice else ("ok" if c["eligible"] else "--")
        print(f"{PROG}: {mark:>2} {c['run']} iteration {c['iteration']}: failures {c['failures']}, "
              f"changes {changes}, mean {100 * c['score']:+.1f} %", file=sys.stderr)  # fmt: skip
    if args.json is not None:
        write_json_atomic(args.json, {"sweeps": [str(s) for s in args.sweeps], "slack": args.slack,
                                      "choice": choice, "candidates": candidates})  # fmt: skip
    if choice is None:
        print(f"{PROG}: no kept policy kept the start's success on every set", file=sys.stderr)
        return 1
    print(choice["policy"])
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweeps", type=Path, nargs="+", help="eval_checkpoints.py --out folders of the same runs")
    p.add_argument("--slack", type=int, default=d.slack, help="failed episodes allowed beyond the start's per set")
    p.add_argument("--json", type=Path, default=d.json)
    a = vars(p.parse_args(argv))
    return Args(**{**a, "sweeps": tuple(a["sweeps"])})
