"""dbee.sysid.vehicle and the flight reader on current ArduPilot logs (issue 39 §1): instanced messages (IMU[0],
XKF1[0], BAT[0]) and EKF2's NKF1, a log from another vehicle refused with what it is, a log too short for any
regime, and the shipped ArduPlane log through scripts/sysid.py. No simulation: the flights here are built by hand."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from script_module import load_script

from dbee.calibration import DATA_ENV, data_dir
from dbee.deploy.channels import PassthroughMap
from dbee.sysid.analysis import check_length
from dbee.sysid.dataflash import DataFlashWriter
from dbee.sysid.flight import Flight, ReplayError, read_flight, resolve_message
from dbee.sysid.logs import read_log
from dbee.sysid.replay import ReplayConfig
from dbee.sysid.truth import TruthConfig, write_ardupilot_log, write_logs
from dbee.sysid.vehicle import log_vehicle

QUAD = {"FRAME_CLASS": 1.0, "FRAME_TYPE": 1.0, **{f"SERVO{n}_FUNCTION": 32.0 + n for n in range(1, 5)},
        **{f"SERVO{n}_FUNCTION": 0.0 for n in range(5, 17)}}  # fmt: skip


@pytest.fixture(scope="module")
def plane_log():
    path = data_dir() / "logs" / "arduplane_pixracer.BIN"
    if not path.is_file():
        pytest.skip(f"measured data not found at {path}; set {DATA_ENV}")
    return path


def hover(rows: int = 100, dt: float = 0.02) -> Flight:
    """A flight without a simulator: the robot hovering still at 0.3 m for ``rows`` control periods."""
    pwm = np.tile([1300, 1300, 1500, 1500, 1500, 1500], (rows, 1))
    command = np.array([PassthroughMap().to_command(p) for p in pwm])
    zero = np.zeros((rows, 3))
    return Flight(time=np.arange(rows) * dt, command=command, position=np.tile([0.0, 0.0, 0.3], (rows, 1)),
                  quaternion=np.tile([0.0, 0.0, 0.0, 1.0], (rows, 1)), velocity=zero, angular_velocity=zero,
                  specific_force=np.tile([0.0, 0.0, 9.81], (rows, 1)), voltage=np.full(rows, 11.1),
                  power=np.full(rows, 60.0), segment=np.zeros(rows, int), pwm=pwm)  # fmt: skip


def test_instanced_ardupilot_log_reads_as_the_plain_one(tmp_path):
    """An ArduPilot 4.x layout (two IMUs, two EKF3 cores, BAT with its instance column) reads from instance 0,
    the same samples the plain .bin holds; before issue 39 it was refused: "no ['BAT', 'IMU', 'XKF1']"."""
    flight, config = hover(), TruthConfig()
    plain = read_flight(write_logs(flight, tmp_path / "plain", config)["bin"])
    path = write_ardupilot_log(flight, tmp_path / "ap.bin", config)
    log = read_log(path)
    assert {"IMU[0]", "IMU[1]", "XKF1[0]", "XKF1[1]", "BAT[0]"} <= set(log) and "IMU" not in log
    assert [resolve_message(log, m) for m in ("IMU", "XKF1", "BAT", "ATT")] == ["IMU[0]", "XKF1[0]", "BAT[0]", "ATT"]
    modern = read_flight(path)
    assert len(modern) == len(plain) == 100 and np.array_equal(modern.command, plain.command)
    for name in ("position", "velocity", "angular_velocity", "specific_force", "quaternion"):
        np.testing.assert_allclose(getattr(modern, name), getattr(plain, name), atol=2e-6, err_msg=name)
    np.testing.assert_allclose(modern.power, plain.power, atol=1e-4, equal_nan=True)
    assert "IMU: read from IMU[0] (also in the log, unused: ['IMU[1]'])" in modern.skipped
    assert log_vehicle(log).replay_problem() is None  # docs/deploy.md's wiring: SERVO1..6_FUNCTION = 51..56


def test_ekf2_log_reads_position_from_nkf1(tmp_path):
    """ArduPilot 3.x-4.0 (and EKF2) logs carry position and velocity in NKF1, and define XKF1 without records."""
    path = tmp_path / "ekf2.bin"
    with DataFlashWriter(path) as log:
        for name in ("XKF1", "NKF1"):
            log.define(name, "Qff", ("TimeUS", "PN", "VN"), ("s", "m", "m/s"), (1e-6, None, None))
        log.write("NKF1", (1_000_000, 1.5, 0.25))
    assert resolve_message(read_log(path), "XKF1") == "NKF1"


def test_quad_log_is_refused_naming_the_vehicle(tmp_path):
    """Before: accepted, the quad's motors 3-4 drove the wheels, the tilt servos got PWM 0, "unexplained: none"."""
    path = write_ardupilot_log(hover(), tmp_path / "quad.bin", parameters=QUAD, firmware="ArduCopter V4.6.0 (3f0ea5e2)")
    with pytest.raises(ReplayError) as error:
        read_flight(path)
    message = str(error.value)
    assert "ArduCopter V4.6.0 (3f0ea5e2); quad X, 4 motors; outputs 1: motor 1, 2: motor 2" in message
    assert "dbee replays a bicopter with wheels" in message and "SERVO1..6_FUNCTION = 51..56" in message
    assert "still read into SI tables" in message and "\n" not in message


def quad_tlog(path: Path) -> Path:
    """A ground station's .tlog of a quad: the hover flight's telemetry, the quad's HEARTBEAT and the parameters
    the station fetched (PARAM_VALUE), as MAVProxy or Mission Planner record them."""
    from dbee.deploy.link import mavlink

    tlog = write_logs(hover(), path.with_suffix(""), TruthConfig())["tlog"]
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = [mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)]
    packets += [mav.param_value_encode(name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, len(QUAD), i)
                for i, (name, value) in enumerate(QUAD.items())]  # fmt: skip
    stamp = (0).to_bytes(8, "big")
    tlog.write_bytes(b"".join(stamp + p.pack(mav) for p in packets) + tlog.read_bytes())
    return tlog


def test_quad_tlog_is_refused_naming_the_vehicle(tmp_path):
    """Before: read as a DoubleBee flight (the quad's outputs 3-4 as wheel references, tilts from PWM 0)."""
    with pytest.raises(ReplayError, match=r"the log is MAV_TYPE 2; quad X, 4 motors; outputs 1: motor 1"):
        read_flight(quad_tlog(tmp_path / "quad.tlog"))


def test_vehicle_descriptions():
    from dbee.sysid.vehicle import LogVehicle

    hexa = LogVehicle("ArduCopter V4.5.7", None, {"FRAME_CLASS": 2, "FRAME_TYPE": 0,
                                                  **{f"SERVO{n}_FUNCTION": 32 + n for n in range(1, 7)}})  # fmt: skip
    assert hexa.describe().startswith("ArduCopter V4.5.7; hexa +, 6 motors; outputs 1: motor 1")
    quadplane = LogVehicle("ArduPlane V4.6.0", None, {"Q_ENABLE": 1, "Q_FRAME_CLASS": 1, "Q_FRAME_TYPE": 1})
    assert quadplane.frame() == "quadplane (quad X)"
    tlog = LogVehicle("", 2, {})  # a telemetry log: no firmware string, no parameters fetched
    assert tlog.describe() == "MAV_TYPE 2; quadrotor" and tlog.replay_problem() is None


def test_shipped_arduplane_log_is_refused_with_what_it_is(plane_log):
    """Before issue 39: "no ['XKF1'] in the log" (its EKF2 position is in NKF1). Now the vehicle is named."""
    with pytest.raises(ReplayError) as error:
        read_flight(plane_log)
    message = str(error.value)
    assert (
        "ArduPlane V3.8.2-dev (8178ab40); fixed wing, 1 motor; outputs 1: aileron, 2: elevator, 3: throttle" in message
    )
    assert "XKF1" not in message
    log = read_log(plane_log)
    assert resolve_message(log, "XKF1") == "NKF1" and resolve_message(log, "IMU") == "IMU"


def test_sysid_script_on_the_shipped_arduplane_log(plane_log, tmp_path, capsys):
    """scripts/sysid.py on the real log, end to end: exit 2, one line naming the vehicle, nothing written."""
    sysid = load_script("scripts/sysid.py")

    assert sysid.main(sysid.Args(path=plane_log, out=tmp_path / "out")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {plane_log}: the log is ArduPlane V3.8.2-dev") and "\n" not in err
    assert "Traceback" not in err and not (tmp_path / "out").exists()


def test_too_short_log_says_so(tmp_path):
    """A log shorter than one multi-step window: refused before a simulator is built (before: replayed, and the
    report said "unexplained: none" with NaN errors)."""
    config = ReplayConfig()
    check_length(hover(30), config)  # 0.6 s: one 0.4 s window and identification rows fit
    with pytest.raises(ReplayError, match=r"too short for any regime \(15 rows over 0.28 s\).*needs 21"):
        check_length(hover(15), config)
    with pytest.raises(ReplayError, match="too short for any regime"):
        check_length(replace(hover(1)), config)
    split = hover(40)
    split = replace(split, segment=np.repeat([0, 1, 2, 3], 10))  # four 0.2 s segments, none a window long
    with pytest.raises(ReplayError, match="longest segment has 10 row"):
        check_length(split, config)


def test_sysid_script_on_a_too_short_log(tmp_path, capsys):
    sysid = load_script("scripts/sysid.py")

    path = write_ardupilot_log(hover(15), tmp_path / "short.bin")
    assert sysid.main(sysid.Args(path=path, out=tmp_path / "out")) == 2
    err = capsys.readouterr().err.strip()
    assert "too short for any regime (15 rows over 0.28 s)" in err and "\n" not in err
