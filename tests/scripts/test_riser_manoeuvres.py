"""experiments/riser_cost/riser_manoeuvres.py end to end on a two-point grid (CPU): the driving reference, a riser
the wheels roll over, the report and schedule it writes, the schedule run by evaluate.py, and its refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from script_module import load_script

from dbee.manoeuvre import ManoeuvreGrid
from dbee.sim import FIVE_INCH_ASSET

REPO = Path(__file__).resolve().parents[2]

evaluate = load_script("scripts/evaluate.py")
riser_manoeuvres = load_script("experiments/riser_cost/riser_manoeuvres.py")

# Drive only, and drive with a short burst: both cross a 1.2 cm riser (the wheels alone roll over it). On the
# 5-inch robot: a mechanism test needs a robot that rests on its wheels and whose 0.15 N*m wheels lift it over 1.2 cm;
# the paper's robot is an inverted pendulum (CoM 0.14 m above the axle) whose 0.51 N*m wheels climb no riser over 1 cm.
ASSET = str(FIVE_INCH_ASSET)
TINY_GRID = ManoeuvreGrid(wheel_speed=(50.0,), trigger_row=(5,), burst_delay=(0,), burst_steps=(0, 3),
                          burst_pwm=(1800.0,), burst_lean=(0.0,))  # fmt: skip


@pytest.fixture(scope="module")
def riser_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("riser")
    saved = riser_manoeuvres.GRIDS["quick"]
    riser_manoeuvres.GRIDS["quick"] = TINY_GRID
    try:
        args = riser_manoeuvres.parse_args(["--grid", "quick", "--heights", "0.012", "--repeats", "2",
                                            "--pyramid-reference", "170", "--asset", ASSET,
                                            "--out", str(out)])  # fmt: skip
        assert riser_manoeuvres.main(args) == 0
    finally:
        riser_manoeuvres.GRIDS["quick"] = saved
    return out


def test_the_report_prices_the_drive_and_the_riser(riser_run):
    report = json.loads((riser_run / "report.json").read_text())
    assert report["partial"] is False and report["heights_m"] == [0.012]
    drive = {d["goal_m"]: d["energy_j"] for d in report["level_drive"]}
    # Driving 4 m costs more than 2 m, and both are far below flight (the 5-inch robot's hover alone draws 70.8 W).
    assert 0.0 < drive[2.0] < drive[4.0] < 70.8 * 4.0 / 1.5 * 0.5
    (row,) = report["risers"]
    assert row["points"] == 2 and row["crossing_points"] == 2 and row["best_success"] == 1.0
    cheapest = row["cheapest"]
    # The burst costs energy the wheels did not need: the drive-only point is the cheapest crossing.
    assert cheapest["manoeuvre"]["burst_steps"] == 0
    assert row["cheapest_per_speed"]["50.0"]["riser_cost_j"] == pytest.approx(cheapest["energy_j"] - drive[2.0])
    estimate = report["pyramid_estimate"]["50.0"]
    assert estimate["mean_j"] == pytest.approx(drive[4.0] + 4 * max(cheapest["energy_j"] - drive[2.0], 0.0))
    assert report["ratio_to_reference"] == pytest.approx(170.0 / estimate["mean_j"])
    assert report["pyramid_estimate"]["any_speed"]["mean_j"] == pytest.approx(estimate["mean_j"])  # one speed
    assert row["ideal_hop"]["pwm_us"] == 2000.0
    ideal = report["ideal"]
    assert ideal["measured_drive_4m_j"] == drive[4.0]
    assert ideal["drive_4m"]["energy_j"] <= drive[4.0]  # the ideal steady drive is a floor of the measured one
    # A 1.2 cm riser passes under the base box, so the face climb (far below a hop) sets the floor.
    (level,) = ideal["per_level"]
    assert level["face_climb_j"] < level["hop_j"]
    assert level["episode_floor_j"] == pytest.approx(ideal["drive_4m"]["energy_j"] + 4 * level["face_climb_j"])
    assert ideal["ratio_ceiling"] == pytest.approx(170.0 / ideal["mean_j"])
    lagged = report["ideal_lagged"]  # the same floor with the rotor lag: dearer, so a lower ceiling
    assert lagged["rotor_lag"] is True and lagged["mean_j"] > ideal["mean_j"]


def test_the_schedule_runs_in_evaluate_and_re_derives_from_the_report(riser_run, tmp_path):
    schedule = json.loads((riser_run / "schedule.json").read_text())
    assert schedule["wheel_speed"] == 50.0 and schedule["schedule"]["heights"] == [0.012]
    args = evaluate.parse_args(["--controller", f"drivehop:{riser_run / 'schedule.json'}", "--terrain", "single_stair",
                                "--stair-height", "0.012", "--worlds", "2", "--episodes", "2", "--randomization", "0",
                                "--episode-length", "5", "--asset", ASSET, "--quiet",
                                "--out", str(tmp_path / "eval")])  # fmt: skip
    assert evaluate.main(args) == 0
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["success_rate"] == 1.0 and summary["config"]["controller"]["name"] == "drivehop"
    again = riser_manoeuvres.parse_args(["--from-report", str(riser_run / "report.json"), "--asset", ASSET,
                                         "--out", str(tmp_path / "d")])  # fmt: skip
    assert riser_manoeuvres.main(again) == 0
    assert json.loads((tmp_path / "d" / "schedule.json").read_text())["schedule"] == schedule["schedule"]


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--heights", "0.5"], "--heights"),
        (["--repeats", "0"], "--repeats"),
        (["--min-success", "1.5"], "--min-success"),
        (["--device", "tpu"], "--device"),
        (["--grid", "coarse"], "--grid"),
        (["--asset", "no/such.usda"], "--asset"),
    ],
)
def test_bad_arguments_fail_with_a_message(tmp_path, capsys, flags, message):
    args = riser_manoeuvres.parse_args([*flags, "--out", str(tmp_path)])
    assert riser_manoeuvres.main(args) == 2
    assert message in capsys.readouterr().err


def test_a_missing_report_fails_with_a_message(tmp_path, capsys):
    args = riser_manoeuvres.parse_args(["--from-report", str(tmp_path / "none.json"), "--out", str(tmp_path)])
    assert riser_manoeuvres.main(args) == 2
    assert "not a finished report" in capsys.readouterr().err
