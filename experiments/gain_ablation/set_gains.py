"""Write a copy of a gain-refined policy (``train.py --algo refine --refine-parameters gains|paired_gains``) with
some of its output gains set by hand: an ablation that asks which of the refined gains carry a change.

    python experiments/gain_ablation/set_gains.py runs/refine/policy.pt --airborne 1 1 1 --out runs/abl/air_ones.pt
    python experiments/gain_ablation/set_gains.py runs/refine/policy.pt --airborne keep 1 1 \\
        --out runs/abl/air_wheel_only.pt

``--contact`` and ``--airborne`` give one value per gain column (paired gains: wheels, tilts, rotors; twelve
gains: one per action), each a number or ``keep`` (the refined value). Prints the gains before and after.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import torch

from dbee.atomic import save_torchscript_atomic


@dataclass(frozen=True)
class Args:
    policy: Path = Path("runs/refine/policy.pt")  # a TorchScript policy with a "gains" tensor (2, columns)
    contact: tuple[str, ...] | None = None  # row 0: a wheel on the ground
    airborne: tuple[str, ...] | None = None  # row 1: both wheels off it
    out: Path = Path("runs/set_gains/policy.pt")


def main(args: Args) -> int:
    try:
        policy = torch.jit.load(str(args.policy), map_location="cpu")
        gains = dict(policy.named_parameters()).get("gains")
        if gains is None or gains.dim() != 2 or gains.shape[0] != 2:
            raise ValueError(f"{args.policy}: no (2, columns) 'gains' parameter: give a gain-refined policy")
        before = gains.detach().clone()
        for row, values, flag in ((0, args.contact, "--contact"), (1, args.airborne, "--airborne")):
            if values is None:
                continue
            if len(values) != gains.shape[1]:
                raise ValueError(f"{flag}: give {gains.shape[1]} values (number or keep), got {len(values)}")
            for column, value in enumerate(values):
                if value == "keep":
                    continue
                try:
                    number = float(value)
                except ValueError:
                    raise ValueError(f"{flag}: {value!r} is neither a number nor keep") from None
                with torch.no_grad():
                    gains[row, column] = number
    except (RuntimeError, ValueError, OSError) as error:
        print(f"set_gains.py: error: {error}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_torchscript_atomic(policy, args.out)
    print(f"set_gains.py: gains (contact; airborne) {before.tolist()} -> {gains.detach().tolist()}; wrote {args.out}")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", type=Path, help="a gain-refined TorchScript policy")
    p.add_argument("--contact", nargs="+", default=d.contact, help="row 0 values (number or keep)")
    p.add_argument("--airborne", nargs="+", default=d.airborne, help="row 1 values (number or keep)")
    p.add_argument("--out", type=Path, default=d.out)
    a = vars(p.parse_args(argv))
    for k in ("contact", "airborne"):
        a[k] = tuple(a[k]) if a[k] is not None else None
    return Args(**a)


if __name__ == "__main__":
    sys.exit(main(parse()))
