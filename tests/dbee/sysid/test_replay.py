"""Replay + identification on simulated flight logs with one undeclared effect each (issue 7 §2, §5).

One truth simulation (3 cases x 4 flights x 1.6 s, CPU-fast physics_dt 2.5e-3 s for truth and replay alike:
the coarsest step at which the tilt servos do not chatter, dbee.sysid.replay.MAX_PHYSICS_DT) and one replayer
are shared at module scope; each case's .tlog is analysed blind.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from script_module import load_script

from dbee.sim import DEFAULT_ASSET
from dbee.sysid.analysis import analyse_flight
from dbee.sysid.flight import ReplayError, label_regimes, read_flight
from dbee.sysid.replay import ReplayConfig, Replayer
from dbee.sysid.report import write_flight_report
from dbee.sysid.truth import CASES, TruthConfig, make_logs

DT = 2.5e-3  # [s] CPU-fast physics step, the same for the truth and the replay


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    config = TruthConfig(flights=4, duration_s=1.6, physics_dt=DT)
    return make_logs(tmp_path_factory.mktemp("truth"), config=config, ardupilot=True)


@pytest.fixture(scope="module")
def replayer():
    return Replayer(ReplayConfig(physics_dt=DT, world_count=64, bootstrap=60, segment_s=0.8))


@pytest.fixture(scope="module")
def analyses(logs, replayer):
    return {name: analyse_flight(read_flight(files["tlog"]), replayer) for name, files in logs.items()}


def _effects(analysis):
    return {(e["output"], e["name"]): e for e in analysis.summary()["effects"]}


def test_tlog_and_bin_read_the_same_flight(logs):
    a, b = read_flight(logs["supply_voltage"]["tlog"]), read_flight(logs["supply_voltage"]["bin"])
    assert len(a) == len(b) == 4 * 80
    assert np.array_equal(a.command, b.command)  # integer µs outputs, exact in both formats
    assert np.abs(a.position - b.position).max() < 1e-6
    assert np.nanmax(np.abs(a.power - b.power)) < 0.2  # tlog quantises V to mV and I to 10 mA
    assert np.sum(np.isfinite(a.power)) == np.sum(np.isfinite(b.power)) == 4 * 16  # 10 Hz battery, none invented


def test_null_log_yields_nothing(analyses):
    summary = analyses["null"].summary()
    assert summary["effects"] == []
    assert summary["unexplained"] == []


def test_null_replay_matches_in_every_regime(analyses, replayer):
    """The model is the truth: multi-step windows from every regime stay at the sensor-noise level (EKF
    velocity sigma 0.01 m/s, position 1 mm), and one-step thrust at the accelerometer's (0.1 m/s^2 x the mass).
    Measured on the 0.38 kg robot: height <= 2.8 mm, vertical speed <= 0.015 m/s per regime, one-step thrust
    0.039 N; at the old 5e-3 s step climbing windows were off by 76 mm / 0.79 m/s (the tilt servos chatter there).
    On the 3.22 kg robot of ec2c975 the thrust error is 0.327 N = 1.02 x 0.1 m/s^2 x 3.22 kg."""
    a = analyses["null"]
    for metric, bound in (("height_rmse", 0.01), ("vertical_speed_rmse", 0.04)):
        per = a.multi_step[metric]["per_regime"]
        assert set(per) == {"ground", "climbing", "airborne"}
        for regime, (before, _) in per.items():
            assert before < bound, (metric, regime, before)
    assert a.one_step["thrust"]["before"] < 1.6 * 0.1 * replayer.mass  # 1.6: 0.06 N on the 0.38 kg robot


def test_supply_voltage_named_and_recovered(analyses):
    found = _effects(analyses["supply_voltage"])
    assert set(found) == {("thrust", "supply_voltage"), ("power", "supply_voltage")}
    power = found[("power", "supply_voltage")]
    lo, hi = power["intervals"]["exponent"]
    assert lo <= CASES["supply_voltage"].power_exponent <= hi
    thrust = found[("thrust", "supply_voltage")]
    lo, hi = thrust["intervals"]["exponent"]
    # measured 1.602 [1.588, 1.621] vs 1.603 on the 0.38 kg robot; on the 3.22 kg robot of ec2c975 (its own 6S
    # pack, 21.2-24.8 V) 1.606 [1.594, 1.632], power 2.274 [2.259, 2.284] vs 2.275
    assert lo <= CASES["supply_voltage"].thrust_exponent <= hi
    for e in found.values():
        assert e["error_after"] < 0.5 * e["error_before"]  # held-out one-step error
    for metric in ("height_rmse", "vertical_speed_rmse"):
        multi = analyses["supply_voltage"].multi_step[metric]
        assert (
            multi["after"] < 0.3 * multi["before"]
        )  # measured 35 -> 2.6 mm, 0.22 -> 0.014 m/s (3.22 kg: 24 -> 2.3 mm)


def test_command_delay_named_and_recovered(analyses):
    """Named on thrust and on power (there through the rotor law on each row's command history,
    RotorCommandDelay: the 10 Hz power samples are too sparse for interpolation between rows), not as a
    lag. Measured: power 0.0199 s [0.0187, 0.0206], held-out 2.19 -> 0.57 W."""
    found = _effects(analyses["command_delay"])
    assert list(found) == [("thrust", "command_delay"), ("power", "command_delay")]
    for e in found.values():
        lo, hi = e["intervals"]["delay"]
        assert lo <= 0.02 <= hi  # truth: outputs one 20 ms control period late
        assert e["error_after"] < 0.8 * e["error_before"]
    for metric in ("height_rmse", "vertical_speed_rmse"):
        multi = analyses["command_delay"].multi_step[metric]
        assert multi["after"] < 0.7 * multi["before"]  # measured 5.1 -> 2.5 mm, 0.026 -> 0.014 m/s


def test_flight_report_and_asset_edits(analyses, tmp_path):
    """The identified voltage exponents become asset edits on both arms, written as an override the simulator
    loads; a total rotor delay above one 20 ms control period (declared + 20 ms) is reported as not storable,
    not clipped."""
    from dbee.asset import load_robot_params, open_stage

    a = analyses["supply_voltage"]
    written = write_flight_report(a, tmp_path / "sv", DEFAULT_ASSET)
    edits = json.loads((tmp_path / "sv" / "asset_edits.json").read_text())
    found = _effects(a)
    expected = {name: found[(output, "supply_voltage")]["parameters"]["exponent"]
                for output, name in (("thrust", "dbee:rotor:thrustVoltageExponent"),
                                     ("power", "dbee:rotor:powerVoltageExponent"))}  # fmt: skip
    assert set(edits["edits"]) == {f"{arm}.{n}" for arm in ("left_arm", "right_arm") for n in expected}
    for key, text in edits["edits"].items():
        assert float(text) == pytest.approx(expected[key.split(".", 1)[1]], rel=1e-5)
    robot = load_robot_params(open_stage(written["override"]))
    assert list(robot.thrust_voltage_exponent) == pytest.approx(
        [expected["dbee:rotor:thrustVoltageExponent"]] * 2, rel=1e-5
    )
    assert list(robot.power_voltage_exponent) == pytest.approx(
        [expected["dbee:rotor:powerVoltageExponent"]] * 2, rel=1e-5
    )
    report = (tmp_path / "sv" / "report.md").read_text()
    for png in ("flight_residuals.png", "flight_error_per_regime.png"):
        assert (tmp_path / "sv" / png).stat().st_size > 10_000 and f"]({png})" in report
    assert "| climbing |" in report  # the per-regime error table
    d = analyses["command_delay"]
    edits = json.loads((write_flight_report(d, tmp_path / "cd", DEFAULT_ASSET))["asset_edits"].read_text())
    assert edits["edits"] == {} and edits["written_override"] is None
    ((x,),) = [edits["not_storable"]]
    total = d.nominal["rotor_delay"] + found_delay(d)
    assert x["attribute"] == "dbee:rotor:commandDelay" and x["value"] == pytest.approx(total)
    # the declared delay + the truth's one 20 ms control period: 5 + 20 ms on the 5-inch robot, 20 + 20.7 ms on the
    # paper's robot of ec2c975 (its asset declares dbee:rotor:commandDelay = 20 ms)
    assert x["value"] > 0.02 and abs(x["value"] - (d.nominal["rotor_delay"] + 0.02)) < 0.003


def found_delay(analysis) -> float:
    return _effects(analysis)[("thrust", "command_delay")]["parameters"]["delay"]


def test_sysid_cli_on_a_flight_log(logs, analyses, tmp_path, monkeypatch):
    """scripts/sysid.py LOG --asset A --out D on a .bin: exit 0 with report, plots, summary and asset_edits.json
    (the replay itself is the fixture's analysis of the same case, to keep the test fast); a physics step
    above MAX_PHYSICS_DT is a clear error (exit 2) rather than a chattering replay."""
    sysid = load_script("scripts/sysid.py")

    import dbee.sysid.analysis as analysis

    seen = {}

    def analyse_log(path, config):
        seen["path"], seen["config"] = path, config
        return analyses["supply_voltage"]

    monkeypatch.setattr(analysis, "analyse_log", analyse_log)
    out = tmp_path / "cli"
    args = sysid.Args(path=logs["supply_voltage"]["bin"], out=out, asset=DEFAULT_ASSET, bootstrap=20, physics_dt=DT)
    assert sysid.main(args) == 0
    assert seen["path"] == logs["supply_voltage"]["bin"] and seen["config"].physics_dt == DT
    assert seen["config"].asset == DEFAULT_ASSET
    summary = json.loads((out / "summary.json").read_text())
    assert {(e["output"], e["name"]) for e in summary["effects"]} == {
        ("thrust", "supply_voltage"),
        ("power", "supply_voltage"),
    }
    edits = json.loads((out / "asset_edits.json").read_text())
    assert len(edits["edits"]) == 4 and Path(edits["written_override"]).is_file()
    assert (out / "flight_residuals.png").is_file() and (out / "report.md").is_file()
    monkeypatch.undo()
    bad = sysid.Args(path=logs["null"]["bin"], out=tmp_path / "bad", physics_dt=5.0e-3)
    assert sysid.main(bad) == 2


def test_regimes_are_labelled(analyses, replayer):
    counts = analyses["null"].regime_counts
    assert counts["ground"] > 0 and counts["climbing"] > 0 and counts["airborne"] > 0
    z = np.array([replayer.rest_height, replayer.rest_height + 0.2, replayer.rest_height + 0.2])
    vz = np.array([0.0, 0.5, 0.0])
    fake = type(
        "F", (), {"position": np.c_[np.zeros(3), np.zeros(3), z], "velocity": np.c_[np.zeros(3), np.zeros(3), vz]}
    )
    assert list(label_regimes(fake, replayer.rest_height)) == ["ground", "climbing", "airborne"]


def test_truncated_and_corrupt_logs(logs, tmp_path):
    data = logs["null"]["tlog"].read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 7])  # ends mid-packet
    flight = read_flight(cut)
    assert 0 < len(flight) < 4 * 80
    bad = bytearray(data)
    bad[len(bad) // 3 : len(bad) // 3 + 400] = b"\xff" * 400  # a corrupt stretch
    broken = tmp_path / "broken.tlog"
    broken.write_bytes(bytes(bad))
    flight = read_flight(broken)
    assert 0 < len(flight) < 4 * 80 and flight.skipped  # partial read, the drop reported
    empty = tmp_path / "junk.bin"
    empty.write_bytes(b"not a log" * 10)
    with pytest.raises((ReplayError, ValueError)):
        read_flight(empty)


def test_sysid_cli_null_result_on_an_ardupilot_layout_log(logs, replayer, tmp_path, capsys, monkeypatch):
    """The null truth as ArduPilot 4.x writes it (IMU[0]/[1], XKF1[0]/[1], BAT[0], PARM with docs/deploy.md's
    wiring; dbee.sysid.truth.write_ardupilot_log) through scripts/sysid.py: exit 0, no effect, finite errors.
    Before issue 39: "no ['BAT', 'IMU', 'XKF1'] in the log", exit 2. The module's replayer is shared with the
    real analyse_log to keep the test fast."""
    sysid = load_script("scripts/sysid.py")

    import dbee.sysid.analysis as analysis

    real = analysis.analyse_log
    monkeypatch.setattr(analysis, "analyse_log", lambda path, config: real(path, config, replayer=replayer))
    out = tmp_path / "null"
    assert sysid.main(sysid.Args(path=logs["null"]["ardupilot"], out=out, bootstrap=20, physics_dt=DT)) == 0
    assert "no effect proposed" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["effects"] == [] and summary["unexplained"] == []
    errors = [v["before"] for v in summary["one_step"].values()] + [v["before"] for v in summary["multi_step"].values()]
    assert errors and np.all(np.isfinite(errors))
    assert any(s.startswith("IMU: read from IMU[0]") for s in summary["skipped"])


def test_a_log_without_identification_rows_says_so(logs, replayer):
    """Long enough for windows but with no row any output can use (on the ground, no battery samples): refused
    as too short for any regime; before, the report said "unexplained: none" with NaN errors."""
    flight = read_flight(logs["null"]["tlog"])
    rows = np.flatnonzero(flight.segment == 0)[:40]
    cut = {k: getattr(flight, k)[rows] for k in ("time", "command", "position", "quaternion", "velocity",
                                                 "angular_velocity", "specific_force", "segment", "pwm")}  # fmt: skip
    cut["position"][:, 2] = replayer.rest_height  # resting on the wheels throughout
    ground = replace(flight, **cut, voltage=np.full(40, np.nan), power=np.full(40, np.nan), run=None)
    with pytest.raises(ReplayError, match=r"too short for any regime \(40 rows .*no output has 10 identification"):
        analyse_flight(ground, replayer)
