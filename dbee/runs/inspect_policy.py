"""Print a trained policy's observation normaliser per observation term: the running mean and standard deviation
PPO's normaliser learned, beside each term's sensor range (dbee.observation.ObservationLimits).

    python scripts/runs.py inspect-policy runs/ppo_hybrid/checkpoints/policy_00225.pt runs/ppo_hybrid/policy.pt

A standard deviation far above what the robot can do (base angular velocity in the hundreds of rad/s) says that
outliers reached the normaliser: the real signal is then scaled to almost nothing (docs/notebook/2026-12-24.md,
"Observation outliers"). ``--json`` writes the numbers too.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbee.evaluation import write_json_atomic
from dbee.observation import LAYOUTS, ObservationLayout
from dbee.runs import prog

PROG = prog(__name__)


@dataclass(frozen=True)
class Args:
    policies: tuple[Path, ...] = field(default_factory=tuple)
    json: Path | None = None


def normaliser(path: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """(mean, std, count) of the TorchScript policy's observation normaliser; a clear error where it has none."""
    import torch

    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such policy file")
    try:
        module = torch.jit.load(str(path), map_location="cpu")
    except RuntimeError as error:
        raise ValueError(f"{path}: not a TorchScript policy ({str(error).splitlines()[0]})") from error
    buffers = {name.rsplit(".", 1)[-1]: t for name, t in module.named_buffers() if "normalizer" in name}
    count = float(buffers["count"]) if "count" in buffers else float("nan")
    if "_mean" in buffers and "_std" in buffers:  # rsl-rl's, as PPO and refinement export it
        return buffers["_mean"].numpy().reshape(-1), buffers["_std"].numpy().reshape(-1), count
    if "mean" in buffers and "var" in buffers:  # dbee.learning.shac.Normalizer, as SHAC from scratch exports it
        from dbee.learning.shac import Normalizer

        std = np.sqrt(buffers["var"].numpy().reshape(-1) + Normalizer(1).eps)  # its forward's std
        return buffers["mean"].numpy().reshape(-1), std, count
    raise ValueError(f"{path}: the policy has no observation normaliser (no normalizer._mean/_std or .mean/.var "
                     "buffers)")  # fmt: skip


def describe(path: Path) -> dict:
    """Per observation term: mean and std per component, and the sensor limit."""
    mean, std, count = normaliser(path)
    variants = [v for v in LAYOUTS if ObservationLayout(v).size == mean.size]
    if not variants:
        raise ValueError(f"{path}: the normaliser has {mean.size} values; no observation layout has that size")
    layout = ObservationLayout(variants[0])
    terms = {}
    for term, part in zip(layout.terms, layout.slices().values(), strict=True):
        terms[term.name] = {"unit": term.unit, "limit": layout.limits.of(term.name),
                            "mean": [round(float(x), 4) for x in mean[part]],
                            "std": [round(float(x), 4) for x in std[part]]}  # fmt: skip
    return {"policy": str(path), "layout": layout.variant, "count": count, "terms": terms}


def main(args: Args) -> int:
    if not args.policies:
        print(f"{PROG}: error: name at least one policy file", file=sys.stderr)
        return 2
    try:
        reports = [describe(p) for p in args.policies]
    except (FileNotFoundError, ValueError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    for r in reports:
        print(f"{r['policy']} ({r['layout']}, {r['count']:.4g} samples)")
        for name, t in r["terms"].items():
            if name == "height_scan":  # 36 values: their range only
                print(f"  {name:24s} std {min(t['std']):.3g}..{max(t['std']):.3g} [{t['unit']}]")
                continue
            limit = "" if t["limit"] is None else f"  (sensor range +-{t['limit']:g})"
            print(f"  {name:24s} mean {t['mean']}  std {t['std']} [{t['unit']}]{limit}")
    if args.json is not None:
        write_json_atomic(args.json, {"policies": reports})
    return 0


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policies", nargs="*", type=Path)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    return Args(policies=tuple(a.policies), json=a.json)
