"""Frames, RC passthrough maps, RC override field semantics and the ArduPilot parameter list."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import quat_axis_angle, quat_mul

from dbee.deploy import frames
from dbee.deploy.ardupilot import parse_override_field, release_field, required_parameters
from dbee.deploy.channels import PassthroughMap
from dbee.deploy.contract import PolicyContract, RobotGeometry


def test_ned_euler_round_trip_and_signs():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[3] >= 0 else -q
        back = frames.sim_quat_from_ned_euler(*frames.ned_euler_from_sim_quat(q))
        assert np.allclose(back, q, atol=1e-9)
    # Nose up by 10 degrees: a negative rotation about the simulator's +y (left), a positive ArduPilot pitch.
    nose_up = quat_axis_angle([0, 1, 0], -math.radians(10))
    roll, pitch, yaw = frames.ned_euler_from_sim_quat(nose_up)
    assert pitch == pytest.approx(math.radians(10)) and roll == pytest.approx(0, abs=1e-12)
    assert frames.pitch_down_positive(nose_up) == pytest.approx(-math.radians(10))
    # Yaw left (counter-clockwise from above, +z in the simulator) is a negative NED yaw.
    left = quat_axis_angle([0, 0, 1], math.radians(30))
    assert frames.ned_euler_from_sim_quat(left)[2] == pytest.approx(-math.radians(30))
    # The lean-back pitch keeps its sign past 90 degrees (the paper's Decouple-1 reached -124 degrees).
    deep = quat_mul(quat_axis_angle([0, 0, 1], 0.3), quat_axis_angle([0, 1, 0], -math.radians(120)))
    assert math.degrees(frames.pitch_down_positive(deep)) == pytest.approx(-120, abs=1e-6)


def test_passthrough_map_round_trip_and_neutral():
    m = PassthroughMap()
    assert m.neutral_pwm().tolist() == [1000, 1000, 1500, 1500, 1500, 1500]
    # Commands on the µs grid round-trip exactly: rotor 0.5 rad/s, wheel 1 rad/s, tilt 1/318.3 rad per µs.
    command = np.array([100.0, -250.0, 12.0, -7.0, 0.5 * math.pi / 2, -0.2 * math.pi / 2])
    pwm = m.to_pwm(command)
    assert pwm.tolist() == [1200, 1500, 1512, 1493, 1750, 1400]
    assert np.allclose(m.to_command(pwm), command, atol=1e-9)
    # Off the grid: within half a µs of the map.
    rng = np.random.default_rng(1)
    for _ in range(100):
        c = np.concatenate([rng.uniform(-500, 500, 2) * [1, -1], rng.uniform(-400, 400, 2), rng.uniform(-1.5, 1.5, 2)])
        c[1] = -abs(c[1])
        c[0] = abs(c[0])
        back = m.to_command(m.to_pwm(c))
        assert np.all(np.abs(back - c) <= np.array([0.25, 0.25, 0.5, 0.5, 0.5 / 318.3, 0.5 / 318.3]) + 1e-9)
    assert np.allclose(m.to_command(np.zeros(6)), 0.0)  # no pulse -> each actuator's neutral
    with pytest.raises(ValueError, match="not finite"):
        m.to_pwm(np.array([np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="six distinct"):
        PassthroughMap(rc_channels=(1, 1, 2, 3, 4, 5))


def test_override_field_semantics():
    assert parse_override_field(3, 65535) == "ignore" and parse_override_field(3, 0) == "release"
    assert parse_override_field(12, 0) == "ignore" and parse_override_field(12, 65535) == "ignore"
    assert parse_override_field(12, 65534) == "release" and parse_override_field(12, 1200) == 1200
    assert release_field(2) == 0 and release_field(9) == 65534


def test_required_parameters_cover_every_output():
    params = {p.name: p for p in required_parameters(PassthroughMap(), 0.03)}
    for n in range(1, 7):
        assert params[f"SERVO{n}_FUNCTION"].value == 50 + n
    assert params["SERVO1_TRIM"].value == 1000 and params["SERVO3_TRIM"].value == 1500
    assert params["SERVO_RC_FS_MSK"].value == 0b111111
    for name in ("RC_OVERRIDE_TIME", "SYSID_MYGCS", "BRD_SAFETYENABLE", "WENC_RADIUS"):
        assert params[name].why


def test_contract_round_trip():
    contract = PolicyContract.for_asset()
    assert contract.geometry == RobotGeometry.from_asset()
    assert contract.geometry.wheel_offsets[0][1] > 0 > contract.geometry.wheel_offsets[1][1]
    again = PolicyContract.from_dict(contract.to_dict())
    assert again.layout == contract.layout and again.channels == contract.channels
    assert again.geometry == contract.geometry and again.sensing == contract.sensing
    with pytest.raises(ValueError, match="format"):
        PolicyContract.from_dict({"format": "something-else"})
