"""Author ``assets/doublebee/doublebee.usda`` from the parameter description and the bench calibration.

python scripts/build_asset.py --out assets/doublebee/doublebee.usda
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from dbee.asset import author_asset, load_robot_params
from dbee.atomic import replaced_atomically
from dbee.calibration import data_dir, select_rotor, wheel_power_model
from dbee.description import RobotDescription

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Args:
    out: Path = REPO / "assets" / "doublebee" / "doublebee.usda"
    bench: Path | None = None  # default: $DBEE_DATA/bench/strawson


def main(args: Args) -> dict:
    description = RobotDescription()
    bench = args.bench or data_dir() / "bench" / "strawson"
    choice = select_rotor(bench, description.total_mass)
    w = description.wheel
    wheel_power = wheel_power_model(w.idle_power.value, w.no_load_power.value, w.no_load_rpm.value)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with replaced_atomically(args.out) as tmp:
        author_asset(tmp, description, choice, wheel_power)
    from dbee.asset import open_stage

    params = load_robot_params(open_stage(args.out))
    cal = choice.calibration
    report = {
        "asset": str(args.out),
        "total_mass_kg": params.total_mass,
        "bench_run": cal.run,
        "candidates": choice.candidates,
        "supply_voltage_V": cal.voltage,
        "hover_pwm_us": choice.hover_pwm,
        "hover_power_total_W": choice.hover_power_total,
        "thrust_to_weight": choice.thrust_to_weight,
        "thrust_fit": {
            "rmse_N": cal.thrust.rmse,
            "max_error_N": cal.thrust.max_error,
            "range_us": cal.thrust.pwm_range,
        },
        "power_fit": {"rmse_W": cal.power.rmse, "max_error_W": cal.power.max_error, "range_us": cal.power.pwm_range},
        "paper_decoupled_hold": {"pwm_us": [1307, 1395], "power_total_W": [168, 192]},
    }
    print(json.dumps(report, indent=2))
    return report


def parse(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Args.out)
    parser.add_argument("--bench", type=Path, default=None, help="folder of RCbenchmark CSVs")
    ns = parser.parse_args(argv)
    return Args(out=ns.out, bench=ns.bench)


if __name__ == "__main__":
    main(parse())
