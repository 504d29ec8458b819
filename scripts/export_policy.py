"""Export a trained PPO checkpoint, or a kept TorchScript policy with its _config.json, as a deployable policy.

    python scripts/export_policy.py runs/ppo_hybrid/checkpoint.pt --out runs/ppo_hybrid/deploy
    python scripts/export_policy.py docs/policies/h100_2026-12-25/ppo_hybrid_00300.pt --out runs/deploy_hybrid

Writes ``OUT/policy.onnx`` (normaliser + network + mean action; input ``obs`` (batch, N), output
``actions`` (batch, 6), float32, opset 18), ``OUT/policy.pt`` (TorchScript) and ``OUT/policy.json`` (the
observation layout with units and sources, the action -> command -> RC passthrough maps, the control
rate, versions, the training config and its sha256, the parity errors, the ArduPilot parameters).
Parity: ONNX Runtime against torch on --random random and --recorded observations recorded by running
the policy in its task (CPU, a few worlds); exits 3 if the largest error reaches --tolerance.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbee.export import CheckpointError, ExportConfig, export_policy


@dataclass(frozen=True)
class Args:
    checkpoint: Path
    out: Path | None = None  # default: <checkpoint folder>/deploy
    random: int = 1000
    recorded: int = 1000
    recorded_file: Path | None = None  # .npy (n, N) observations to use instead of recording them
    record_worlds: int = 4
    tolerance: float = 1.0e-5
    seed: int = 0


def main(args: Args) -> int:
    out = args.out if args.out is not None else Path(args.checkpoint).parent / "deploy"
    cfg = ExportConfig(random_count=args.random, recorded_count=args.recorded, record_worlds=args.record_worlds,
                       tolerance=args.tolerance, seed=args.seed)  # fmt: skip
    recorded = None
    if args.recorded_file is not None:
        if not args.recorded_file.is_file():
            print(f"error: --recorded-file {args.recorded_file}: not found", file=sys.stderr)
            return 2
        recorded = np.load(args.recorded_file)
    try:
        contract = export_policy(args.checkpoint, out, cfg, recorded=recorded)
    except CheckpointError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 3
    p = contract["parity"]
    print(f"ONNX Runtime vs torch: max |error| {p['random']['max_abs_error']:.3g} on {p['random']['count']} random, "
          f"{p['recorded']['max_abs_error']:.3g} on {p['recorded']['count']} recorded observations "
          f"(tolerance {p['tolerance']:g})")  # fmt: skip
    print(f"wrote {out / 'policy.onnx'}, {out / 'policy.pt'}, {out / 'policy.json'}")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = Args(checkpoint=Path("."))
    p.add_argument("checkpoint", type=Path, help="OUT/checkpoint.pt of a scripts/train.py run")
    p.add_argument("--out", type=Path, default=d.out, help="output folder (default: CHECKPOINT's folder/deploy)")
    p.add_argument("--random", type=int, default=d.random, help="random observations for the parity check")
    p.add_argument("--recorded", type=int, default=d.recorded, help="observations recorded in the task")
    p.add_argument("--recorded-file", type=Path, default=d.recorded_file, help=".npy observations instead")
    p.add_argument("--record-worlds", type=int, default=d.record_worlds, help="worlds of the recording task")
    p.add_argument("--tolerance", type=float, default=d.tolerance, help="largest allowed |ONNX - torch|")
    p.add_argument("--seed", type=int, default=d.seed)
    return Args(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
