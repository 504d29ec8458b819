"""Paired change of energy per successful episode between evaluations of the same episodes, with a bootstrap
interval: how docs/notebook/2026-12-24.md compares a refined policy with its start.

    python scripts/runs.py paired-change runs/eval/start runs/eval/refined [runs/eval/other ...]

Each argument is an ``evaluate.py --out`` folder (its summary.json). Evaluations with the same --seed,
--worlds and --episodes draw the same robots and starts, so episodes pair by (world, k-th episode of that
world). Over the pairs where both succeeded: the mean of (E_other - E_base) / mean(E_base) [%], its 95 %
bootstrap interval (4000 resamples, seed 0), how many pairs the other lowered, the median pair, and the 5
costliest pairs with their robot's thrust-to-weight factor, and the change within each quartile of that
factor (evaluations from 2026-12-24 on record each episode's randomised robot). Writes nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from dbee.paired import change_by_quartile, episodes, paired_change, thrust_to_weight
from dbee.runs import prog

PROG = prog(__name__)


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("base", type=Path, help="the start's evaluation folder")
    p.add_argument("others", type=Path, nargs="+", help="evaluation folders of the same episodes")
    return p.parse_args(argv)


def main(args: argparse.Namespace) -> int:
    try:
        base_summary, base = episodes(args.base)
        print(f"{args.base}: success {base_summary['success_rate']:.3f}, energy per success "
              f"{base_summary['success_energy_j_mean']:.1f} J")  # fmt: skip
        for folder in args.others:
            summary, other = episodes(folder)
            c = paired_change(base, other)
            print(f"{folder}: success {summary['success_rate']:.3f}, energy per success "
                  f"{summary['success_energy_j_mean']:.1f} J, paired change {100 * c['change']:.1f} % "
                  f"[{100 * c['ci95'][0]:.1f}, {100 * c['ci95'][1]:.1f}] over {c['pairs']} pairs, "
                  f"lower in {c['lower']}; median pair {100 * c['median']:.1f} %, the 5 costliest pairs "
                  f"{100 * c['tail_share']:+.1f} points of the change")  # fmt: skip
            for key in c["tail_keys"]:
                b, o = base[key], other[key]
                line = f"    world {key[0]} episode {key[1]}: {b['energy_j']:.1f} -> {o['energy_j']:.1f} J"
                if "duration_s" in b and "duration_s" in o:
                    line += f", {b['duration_s']:.2f} -> {o['duration_s']:.2f} s"
                if np.isfinite(thrust_to_weight(o)):
                    line += f"; its robot's thrust/weight {thrust_to_weight(o):.3f} of nominal"
                print(line)
            for row in change_by_quartile(base, other):
                print(f"    robots of thrust/weight {row['low']:.3f}-{row['high']:.3f}: {row['pairs']} pairs, change "
                      f"{100 * row['change']:+.1f} %, median pair {100 * row['median']:+.1f} %")  # fmt: skip
    except (FileNotFoundError, ValueError, KeyError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    return 0
