"""The idealised riser-crossing floors (dbee.crossing): closed forms of the hop and the face climb on the shipped
asset's calibrated rotors, and the base box's geometry read back from the asset."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dbee.asset import open_stage
from dbee.baseline import DEFAULT_ASSET, load_default_robot
from dbee.calibration import PWM_CENTER, PWM_HALF_RANGE
from dbee.crossing import (
    WHEEL_FACE_FRICTION,
    base_box,
    box_clear_rise,
    drive_floor,
    face_climb_floor,
    lagged_face_climb_floor,
    lagged_hop_floor,
    nominal_hop_floor,
    pyramid_floor,
    rotor_curves,
)
from dbee.description import RobotDescription


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def test_the_ideal_hop_has_its_closed_form(robot):
    """At one PWM a burst of length t rises a t^2 (1 + a/g) / 2 to the apex, so t and the energy grow with the
    square root of the rise. On these rotors' fitted curves the energy falls all the way to full throttle (8.1 N,
    above momentum theory's optimum of twice the 3.73 N weight: their power rises less than T^1.5 up there)."""
    floor = nominal_hop_floor(robot, 0.05)
    assert floor["pwm_us"] == 2000.0
    x = (2000.0 - PWM_CENTER) / PWM_HALF_RANGE
    thrust = sum(np.polyval(robot.thrust_polynomial[side], x) for side in (0, 1))
    power = sum(np.polyval(robot.power_polynomial[side], x) for side in (0, 1))
    assert thrust > 2 * robot.total_mass * 9.81
    a = thrust / robot.total_mass - 9.81
    t = math.sqrt(2 * 0.05 / (a * (1 + a / 9.81)))
    assert floor["burst_s"] == pytest.approx(t)
    assert floor["energy_j"] == pytest.approx(power * t)
    assert nominal_hop_floor(robot, 0.2)["energy_j"] == pytest.approx(2.0 * floor["energy_j"])
    with pytest.raises(ValueError, match="rise"):
        nominal_hop_floor(robot, 0.0)


def test_the_face_climb_needs_the_weight_over_sqrt_one_plus_mu_squared(robot):
    weight = robot.total_mass * 9.81
    climb = face_climb_floor(robot, 0.10, 1.0, 0.64)
    assert climb["thrust_n"] == pytest.approx(weight / math.sqrt(1 + 0.64**2))
    assert climb["lean_rad"] == pytest.approx(math.atan(0.64))
    pwm, thrust, power = rotor_curves(robot)
    i = int(np.argmax(thrust >= climb["thrust_n"]))
    assert climb["pwm_us"] == pwm[i] and climb["energy_j"] == pytest.approx(power[i] * 0.10 / 1.0)
    # Linear in the rise, inverse in the speed; without friction the thrust carries the whole weight (hover).
    assert face_climb_floor(robot, 0.05, 2.0, 0.64)["energy_j"] == pytest.approx(climb["energy_j"] / 4)
    assert face_climb_floor(robot, 0.1, 1.0, 0.0)["pwm_us"] == pytest.approx(robot.hover_pwm(), abs=1.0)
    with pytest.raises(ValueError, match="speed"):
        face_climb_floor(robot, 0.1, 0.0, 0.64)


def test_without_lag_the_lagged_floors_fall_back_to_the_ideal_ones_less_idle(robot):
    """With a rotor time constant far below the step the rotors follow their command at once: the lagged hop is
    the ideal one on the search's grid and the lagged climb the quasi-static one, both less the idle draw the
    drive floor already charges."""
    instant = dataclasses.replace(robot, rotor_time_constant=(1e-6, 1e-6))
    _, _, power = rotor_curves(robot)
    hop = nominal_hop_floor(robot, 0.05)
    lagged = lagged_hop_floor(instant, 0.05, burst_step=0.0005, dt=1e-4)
    assert lagged["pwm_us"] == hop["pwm_us"] == 2000.0
    assert lagged["burst_s"] == pytest.approx(hop["burst_s"], abs=0.001)
    assert lagged["energy_j"] == pytest.approx(hop["energy_j"] * (1 - power[0] / power[-1]), rel=0.02)
    climb = face_climb_floor(robot, 1.0, 1.0, 0.64)  # a 1 s climb: the integration's 0.5 ms steps are small
    excess = climb["energy_j"] * (1 - power[0] / climb["power_w"])
    assert lagged_face_climb_floor(instant, 1.0, 1.0, 0.64)["energy_j"] == pytest.approx(excess, rel=0.01)


def test_the_rotor_lag_adds_the_spin_up_and_the_decay(robot):
    """Full throttle from idle: the speed rises as s_full (1 - exp(-t / tau)), so the climbing thrust arrives
    after -tau ln(1 - s_need / s_full). Lag makes every crossing dearer, and more so for the short ones."""
    climb = face_climb_floor(robot, 0.05, 3.14, 0.64)
    lagged = lagged_face_climb_floor(robot, 0.05, 3.14, 0.64)
    s_need = (climb["pwm_us"] - robot.pwm_offset) / robot.pwm_gain
    s_full = (2000.0 - robot.pwm_offset) / robot.pwm_gain
    expected = -robot.rotor_time_constant[0] * math.log(1 - s_need / s_full)
    assert lagged["spin_up_s"] == pytest.approx(expected, abs=1e-3)  # the thrust fit sits between PWM grid points
    assert lagged["energy_j"] > climb["energy_j"]
    dearer = []
    for rise in (0.03, 0.129):
        ideal = nominal_hop_floor(robot, rise)
        hop = lagged_hop_floor(robot, rise)
        assert hop["energy_j"] > ideal["energy_j"] and hop["burst_s"] > ideal["burst_s"]
        dearer.append(hop["energy_j"] / ideal["energy_j"])
    assert dearer[0] > dearer[1]
    # The step of the flight's explicit integration barely moves the floor.
    fine = lagged_hop_floor(robot, 0.129, pwm_step=10.0, dt=2e-4)["energy_j"]
    assert lagged_hop_floor(robot, 0.129)["energy_j"] == pytest.approx(fine, rel=5e-3)
    with pytest.raises(ValueError, match="no burst"):
        lagged_hop_floor(robot, 5.0, max_burst=0.05)
    _, thrust, _ = rotor_curves(robot)
    at_the_limit = dataclasses.replace(robot, total_mass=thrust.max() / 9.81)  # full thrust only approaches it
    with pytest.raises(ValueError, match="does not reach"):
        lagged_face_climb_floor(at_the_limit, 0.05, 1.0, 0.0)
    with pytest.raises(ValueError, match="timeConstant"):
        lagged_hop_floor(dataclasses.replace(robot, rotor_time_constant=(0.0, 0.03)), 0.05)


def test_the_base_box_reads_back_from_the_asset_and_clears_four_centimetres():
    center, half = base_box(open_stage(DEFAULT_ASSET))
    d = RobotDescription()
    np.testing.assert_allclose(center, d.base.box_center.value, atol=1e-6)
    np.testing.assert_allclose(half, d.base.box_half_extents.value, atol=1e-6)
    r = d.wheel.radius.value
    clear = box_clear_rise(center, half, r)
    lean = clear["lean_rad"]
    # The rear bottom edge (x = -6 cm, z = -1 cm from the axle) is on the ground: 6 sin + cos = 3 (cm).
    assert 0.06 * math.sin(lean) + 0.01 * math.cos(lean) == pytest.approx(r, abs=1e-6)  # float32 USD
    assert math.degrees(lean) == pytest.approx(20.1, abs=0.1)
    assert clear["front_edge_height_m"] == pytest.approx(r + 0.06 * math.sin(lean) - 0.01 * math.cos(lean))
    assert 0.040 < clear["front_edge_height_m"] < 0.042 and clear["upright_floor_height_m"] == pytest.approx(0.02)
    with pytest.raises(ValueError, match="upright"):
        box_clear_rise(np.zeros(3), np.array([0.06, 0.06, 0.05]), r)


def test_the_steady_drive_floor_sits_where_idle_and_wheel_power_balance(robot):
    """E(v) = d (P_idle + 2 P_rpm(k v)) / v with P_rpm = a n^2 + b n + c and k = 60 / (2 pi r): its minimum lies
    at v* = sqrt((P_idle + 2 c) / (2 a k^2)), 2.64 m/s for the shipped asset, below the 3.14 m/s top speed."""
    _, _, power = rotor_curves(robot)
    a, b, c = robot.wheel_power_polynomial[0]
    k = 60.0 / (2.0 * math.pi * robot.wheel_radius[0])
    best = math.sqrt((power[0] + 2 * c) / (2 * a * k**2))
    floor = drive_floor(robot, 4.0, 3.14)
    assert floor["speed_m_s"] == pytest.approx(best, abs=3.14 / 200)
    energy = (power[0] + 2 * (a * (k * best) ** 2 + b * k * best + c)) * 4.0 / best
    assert floor["energy_j"] == pytest.approx(energy, rel=1e-4)
    # Capped below v*, the floor sits at the cap.
    assert drive_floor(robot, 4.0, 1.0)["speed_m_s"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="distance"):
        drive_floor(robot, 0.0, 1.0)


def test_the_pyramid_floor_takes_the_cheapest_crossing_the_geometry_allows(robot):
    """Below the box's 4.1 cm clearance four face climbs win; above it one hop over all four risers (4 h, twice
    one hop's energy) beats four single hops."""
    floor = pyramid_floor(open_stage(DEFAULT_ASSET), [0.03, 0.129], measured_drive=23.0, reference=170.0)
    low, high = floor["per_level"]
    drive = floor["drive_4m"]["energy_j"]
    top = RobotDescription().wheel.top_speed.value * 2 * math.pi / 60 * robot.wheel_radius[0]
    assert floor["wheel_top_speed_m_s"] == pytest.approx(top) and WHEEL_FACE_FRICTION == pytest.approx(0.64)
    assert low["episode_floor_j"] == pytest.approx(drive + 4 * face_climb_floor(robot, 0.03, top, 0.64)["energy_j"])
    assert high["one_hop_over_four_j"] == pytest.approx(2 * high["hop_j"])
    assert high["episode_floor_j"] == pytest.approx(drive + high["one_hop_over_four_j"])
    assert floor["mean_j"] == pytest.approx((low["episode_floor_j"] + high["episode_floor_j"]) / 2)
    assert floor["ratio_ceiling"] == pytest.approx(170.0 / floor["mean_j"])
    assert floor["mean_with_measured_drive_j"] == pytest.approx(floor["mean_j"] - drive + 23.0)
    assert floor["riser_budget_for_4x_j"] == pytest.approx((170.0 / 4 - 23.0) / 4)
    lagged = pyramid_floor(open_stage(DEFAULT_ASSET), [0.03, 0.129], reference=170.0, lag=True)
    assert lagged["rotor_lag"] is True and floor["rotor_lag"] is False
    low, high = lagged["per_level"]
    assert low["face_climb_j"] == pytest.approx(lagged_face_climb_floor(robot, 0.03, top, 0.64)["energy_j"])
    assert high["hop_j"] == pytest.approx(lagged_hop_floor(robot, 0.129)["energy_j"])
    assert lagged["mean_j"] > floor["mean_j"] and lagged["ratio_ceiling"] < floor["ratio_ceiling"]
