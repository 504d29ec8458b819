"""Judge the robot model against the paper's own hardware figures (its three 8 cm gap trials, SPEC §4).

    python scripts/judge_hardware.py --out runs/hardware
    python scripts/judge_hardware.py --hil runs/hil --out runs/hardware    # beside the simulated MAVLink trials

Replays the trials' reported mean PWMs through the asset's propulsion table and fits each candidate effect of
``dbee.sysid.hardware`` on the two decoupled trials, checked on the RL trial's 119 W; prints the table (power per
trial, error before and after, the Decouple-1 hold PWM each implies) and writes ``OUT/hardware.json`` and the
both-rotors reading as an override layer, ``OUT/doublebee_both_rotors.usda`` (on the shipped robot the candidate
that predicts the RL trial best; the table says which candidate does on the asset given).
With ``--hil`` (a ``scripts/hil_demo.py`` output folder) the simulated trials' PWM, power, pitch and success are
listed beside the paper's.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from dbee.asset import AssetError, load_robot_params, open_stage, robot_heights
from dbee.atomic import write_text_atomic
from dbee.provenance import git_commit
from dbee.sim import DEFAULT_ASSET
from dbee.sysid.hardware import PAPER_TRIALS, decouple_1_hold_thrust, explain, write_both_rotors_override


@dataclass(frozen=True)
class Args:
    out: Path = Path("runs/hardware")
    asset: Path = DEFAULT_ASSET
    hil: Path | None = None  # a scripts/hil_demo.py --out folder (its summary.json)


def main(args: Args) -> int:
    try:
        stage = open_stage(args.asset)
        robot, heights = load_robot_params(stage), robot_heights(stage)
    except AssetError as exc:
        print(f"error: --asset: {exc}", file=sys.stderr)
        return 2
    hil = None
    if args.hil is not None:
        summary = Path(args.hil) / "summary.json"
        if not summary.is_file():
            print(
                f"error: --hil {args.hil}: no summary.json (run scripts/hil_demo.py --out {args.hil})", file=sys.stderr
            )
            return 2
        hil = json.loads(summary.read_text())["controllers"]
    hold = decouple_1_hold_thrust(robot, heights.com[2], heights.pivot, robot.wheel_radius[0])
    explanations = explain(robot, hold)
    names = [t.name for t in PAPER_TRIALS]
    print(
        f"Decouple-1's static balance at -80 deg needs {hold:.1f} N of thrust in total (hardware held 1307-1395 us)\n"
    )
    print("| candidate | parameter | P_aux [W] | " + " | ".join(f"{n}: measured {t.power_mean:.0f} W" for n, t in
          zip(names, PAPER_TRIALS, strict=True)) + " | Decouple-1 hold [us] |")  # fmt: skip
    print("|---|---|---|" + "---|" * len(names) + "---|")
    for e in explanations:
        cells = " | ".join(f"{e.predicted[n]:.0f} ({e.error[n]:+.0f})" for n in names)
        parameter = "-" if e.parameter is None else f"{e.parameter:.3g}"
        print(f"| {e.candidate} | {parameter} | {e.aux_power:.1f} | {cells} | {e.hold_pwm:.0f} |")
    if hil is not None:
        print("\n| trial | PWM range [us] | PWM mean | power [W] | pitch mean [deg] | success |")
        print("|---|---|---|---|---|---|")
        paper = {t.name: t for t in PAPER_TRIALS}
        for name, row in hil.items():
            t = paper.get(name)
            print(f"| {name} (model) | {row['pwm_min']:.0f}-{row['pwm_max']:.0f} | {row['pwm_mean']:.0f} | "
                  f"{row['power_w_mean']:.0f} | {row['pitch_deg_mean']:.1f} | {row['success']} |")  # fmt: skip
            if t is not None:
                print(f"| {name} (paper) | {t.pwm_range[0]:.0f}-{t.pwm_range[1]:.0f} | {t.pwm_mean:.0f} | "
                      f"{t.power_mean:.0f} | {t.pitch_mean:.1f} | {t.climbed} |")  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    override = args.out / "doublebee_both_rotors.usda"
    write_both_rotors_override(Path(args.asset).resolve(), override.resolve())
    report = {
        "commit": git_commit(),
        "asset": str(args.asset),
        "hold_thrust_N": hold,
        "trials": [t.__dict__ for t in PAPER_TRIALS],
        "explanations": [e.as_dict() for e in explanations],
        "override": str(override),
        "hil": hil,
    }
    write_text_atomic(args.out / "hardware.json", json.dumps(report, indent=2))
    print(f"\nwrote {args.out / 'hardware.json'} and {override}")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Args.out)
    parser.add_argument("--asset", type=Path, default=Args.asset, help="robot USD (default: the shipped one)")
    parser.add_argument("--hil", type=Path, default=None, help="a scripts/hil_demo.py output folder")
    ns = parser.parse_args(argv)
    return Args(out=ns.out, asset=ns.asset, hil=ns.hil)


if __name__ == "__main__":
    sys.exit(main(parse()))
