"""Author ``assets/doublebee/doublebee.usda`` from the parameter description and the paper's own tables.

python scripts/build_asset.py --out assets/doublebee/doublebee.usda

The rotors come from ``$DBEE_DATA/reference/doublebee/PWM2TE.csv`` and the wheel power from ``RPM2POWER.csv``
beside it (SPEC §6), both fitted by ``dbee.calibration``. It prints what the robot is: mass, CoM and rotor
heights, hover PWM and power, thrust/weight under both PWM maps.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from dbee.asset import author_asset, load_robot_params, open_stage
from dbee.atomic import replaced_atomically
from dbee.calibration import REFERENCE_TABLES, data_dir, fit_propulsion_table, fit_wheel_power_table
from dbee.description import REFERENCE, RobotDescription

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Args:
    out: Path = REPO / "assets" / "doublebee" / "doublebee.usda"
    tables: Path | None = None  # default: $DBEE_DATA/reference/doublebee


def main(args: Args) -> dict:
    description = RobotDescription()
    tables = args.tables or data_dir() / REFERENCE_TABLES
    rotor = fit_propulsion_table(tables / "PWM2TE.csv", description.propulsion.reference_voltage.value)
    wheel_power, wheel_error, top_rpm = fit_wheel_power_table(tables / "RPM2POWER.csv")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with replaced_atomically(args.out) as tmp:
        author_asset(
            tmp,
            description,
            rotor,
            wheel_power,
            rotor_source=f"reference/doublebee/PWM2TE.csv ({REFERENCE})",
            wheel_power_speed_limit=top_rpm,
            wheel_power_source=f"data: SPEC §1's P_rpm fitted to reference/doublebee/RPM2POWER.csv ({REFERENCE}), "
            f"max error {wheel_error:.3f} W",
        )
    params = load_robot_params(open_stage(args.out))
    weight = params.total_mass * 9.81
    hover = params.hover_pwm()
    report = {
        "asset": str(args.out),
        "total_mass_kg": params.total_mass,
        "com_height_m": description.com_height,
        "rotor_height_m": description.rotor_height,
        "rotor_table": str(tables / "PWM2TE.csv"),
        "thrust_fit": {"rmse_N": rotor.thrust.rmse, "max_error_N": rotor.thrust.max_error},
        "power_fit": {"rmse_W": rotor.power.rmse, "max_error_W": rotor.power.max_error},
        "wheel_power_fit_max_error_W": wheel_error,
        "wheel_power_held_above_rpm": top_rpm,
        "hover_pwm_us": hover,
        "hover_power_total_W": 2.0 * float(rotor.power(hover)),
        "thrust_to_weight": {
            "paper_2000us": 2.0 * params.thrust(2000.0) / weight,
            "hybrid_mode_1650us": 2.0 * params.thrust(1650.0) / weight,
        },
        "paper_decoupled_hold": {"pwm_us": [1307, 1395], "power_total_W": [168, 192]},
    }
    print(json.dumps(report, indent=2))
    return report


def parse(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Args.out)
    parser.add_argument("--tables", type=Path, default=None, help="folder holding PWM2TE.csv and RPM2POWER.csv")
    ns = parser.parse_args(argv)
    return Args(out=ns.out, tables=ns.tables)


if __name__ == "__main__":
    main(parse())
