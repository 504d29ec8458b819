"""The idealised riser-crossing floors (dbee.crossing): closed forms of the hop, the face climb and the drive on
both robots' calibrated rotors (the shipped paper's robot and the frozen 5-inch one), and the base box's geometry
read back from each asset."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dbee.asset import load_robot_params, open_stage
from dbee.baseline import DEFAULT_ASSET, load_default_robot
from dbee.calibration import PWM_CENTER, PWM_HALF_RANGE
from dbee.crossing import (
    GRAVITY,
    UNCAPPED_WHEEL_TOP_RPM,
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
    wheel_top_rpm,
)
from dbee.description import RobotDescription
from dbee.sim import FIVE_INCH_ASSET


@pytest.fixture(scope="module")
def robot():
    """The shipped robot: the paper's 3.2182 kg DoubleBee (SPEC §6)."""
    return load_default_robot()


@pytest.fixture(scope="module")
def five_inch():
    """The frozen 0.38 kg 5-inch robot (assets/doublebee_5in), whose numbers docs/notebook/2026-12-24.md cites."""
    return load_robot_params(open_stage(FIVE_INCH_ASSET))


@pytest.fixture(scope="module", params=["paper", "5in"])
def any_robot(request, robot, five_inch):
    """The closed forms hold on any asset: both robots."""
    return robot if request.param == "paper" else five_inch


def ideal_hop_at(robot, pwm: float, rise: float, coast_thrust: float = 0.0) -> tuple[float, float, float, float]:
    """Both rotors' thrust [N] and power [W] at ``pwm`` from the asset's polynomials, and the lag-free burst [s]
    and energy [J] of a hop of ``rise`` there: t^2 a (1 + a / g') / 2 = rise, the coast decelerating at
    g' = g - coast_thrust / m (0: ballistic, as nominal_hop_floor idealises it)."""
    x = (pwm - PWM_CENTER) / PWM_HALF_RANGE
    thrust = sum(np.polyval(robot.thrust_polynomial[side], x) for side in (0, 1))
    power = sum(np.polyval(robot.power_polynomial[side], x) for side in (0, 1))
    a = thrust / robot.total_mass - GRAVITY
    coast = GRAVITY - coast_thrust / robot.total_mass
    t = math.sqrt(2 * rise / (a * (1 + a / coast)))
    return thrust, power, t, power * t


def test_the_ideal_hop_has_its_closed_form(any_robot):
    """At one PWM a burst of length t rises a t^2 (1 + a/g) / 2 to the apex, so t and the energy grow with the
    square root of the rise, and the cheapest PWM on the 1 us grid has no cheaper neighbour."""
    robot = any_robot
    floor = nominal_hop_floor(robot, 0.05)
    pwm = floor["pwm_us"]
    thrust, power, t, energy = ideal_hop_at(robot, pwm, 0.05)
    assert thrust > robot.total_mass * GRAVITY
    assert floor["burst_s"] == pytest.approx(t) and floor["power_w"] == pytest.approx(power)
    assert floor["energy_j"] == pytest.approx(energy)
    for other in (pwm - 1.0, pwm + 1.0):
        if 1000.0 <= other <= 2000.0:
            assert ideal_hop_at(robot, other, 0.05)[3] >= energy
    assert nominal_hop_floor(robot, 0.2)["energy_j"] == pytest.approx(2.0 * floor["energy_j"])
    with pytest.raises(ValueError, match="rise"):
        nominal_hop_floor(robot, 0.0)


def test_the_cheapest_hop_is_where_power_and_lift_balance(robot, five_inch):
    """E = P t with t ~ 1 / sqrt(T (T - m g)): d ln E / d pwm = P'/P - T' (2 T - m g) / (2 T (T - m g)), zero at
    momentum theory's T = 2 m g when P ~ T^1.5. The paper's robot's table power rises faster than T^1.5 near the
    top, so its floor is interior, below 2 m g (1911 us, 57.9 N of 63.1 N); the 5-inch robot's bench fit rises
    slower, so its energy falls all the way to full throttle (8.1 N, above twice its 3.73 N weight)."""

    def slope(r, pwm):  # d ln E / d pwm of both rotors at pwm
        x = (pwm - PWM_CENTER) / PWM_HALF_RANGE
        t_poly, p_poly = np.asarray(r.thrust_polynomial[0]), np.asarray(r.power_polynomial[0])
        thrust, d_thrust = np.polyval(t_poly, x), np.polyval(np.polyder(t_poly), x) / PWM_HALF_RANGE
        power, d_power = np.polyval(p_poly, x), np.polyval(np.polyder(p_poly), x) / PWM_HALF_RANGE
        weight = r.total_mass * GRAVITY / 2.0  # per rotor: both sides share one fit
        return d_power / power - d_thrust * (2 * thrust - weight) / (2 * thrust * (thrust - weight))

    np.testing.assert_array_equal(robot.thrust_polynomial[0], robot.thrust_polynomial[1])
    hop = nominal_hop_floor(robot, 0.05)
    assert slope(robot, hop["pwm_us"] - 1.0) < 0.0 < slope(robot, hop["pwm_us"] + 1.0)  # the root within 1 us
    assert hop["pwm_us"] == pytest.approx(1911.0, abs=2.0)
    thrust = ideal_hop_at(robot, hop["pwm_us"], 0.05)[0]
    assert thrust == pytest.approx(57.9, abs=0.2) and thrust < 2 * robot.total_mass * GRAVITY
    small = nominal_hop_floor(five_inch, 0.05)
    assert small["pwm_us"] == 2000.0 and slope(five_inch, 2000.0) < 0.0  # still falling at full throttle
    assert ideal_hop_at(five_inch, 2000.0, 0.05)[0] > 2 * five_inch.total_mass * GRAVITY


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


def test_without_lag_the_lagged_floors_fall_back_to_the_ideal_ones_less_idle(any_robot):
    """With a rotor time constant far below the step the rotors follow their command at once: the lagged hop is
    the ideal one on the search's grid and the lagged climb the quasi-static one, both less the idle draw the
    drive floor already charges. The lagged hop coasts on the idle rotors' thrust, which the ideal one leaves out:
    0.02 N on the 5-inch robot, but 4.6 N, 15 % of the weight, on the paper's (PWM2TE.csv: 2.3 N at 1000 us)."""
    robot = any_robot
    instant = dataclasses.replace(robot, rotor_time_constant=(1e-6, 1e-6))
    _, thrust, power = rotor_curves(robot)
    hop = nominal_hop_floor(robot, 0.05)
    lagged = lagged_hop_floor(instant, 0.05, burst_step=0.0005, dt=1e-4)
    # The search's 20 us grid holds the ideal optimum or a neighbour: the 5-inch robot's 2000 us itself; the
    # paper's robot's 1911 us between 1900 and 1920, whose energies differ by less than the 0.5 ms burst grid's.
    assert abs(lagged["pwm_us"] - hop["pwm_us"]) <= 20.0
    _, at, burst, energy = ideal_hop_at(robot, lagged["pwm_us"], 0.05, coast_thrust=thrust[0])
    assert lagged["burst_s"] == pytest.approx(burst, abs=0.001)
    assert lagged["energy_j"] == pytest.approx(energy * (1 - power[0] / at), rel=0.01)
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


def test_the_five_inch_box_reads_back_from_its_asset_and_clears_four_centimetres(five_inch):
    # The 5-inch robot's 12 x 12 x 6 cm box (its description at 1d8f102) juts 3 cm ahead of its 3 cm wheels: a
    # riser above the box's 2 cm floor meets the box first unless the robot leans back.
    center, half = base_box(open_stage(FIVE_INCH_ASSET))
    np.testing.assert_allclose(center, (0.0, 0.0, 0.02), atol=1e-6)
    np.testing.assert_allclose(half, (0.06, 0.06, 0.03), atol=1e-6)
    r = float(five_inch.wheel_radius[0])
    assert r == pytest.approx(0.03)
    clear = box_clear_rise(center, half, r)
    lean = clear["lean_rad"]
    assert clear["wheel_meets_every_riser"] is False
    # The rear bottom edge (x = -6 cm, z = -1 cm from the axle) is on the ground: 6 sin + cos = 3 (cm).
    assert 0.06 * math.sin(lean) + 0.01 * math.cos(lean) == pytest.approx(r, abs=1e-6)  # float32 USD
    assert math.degrees(lean) == pytest.approx(20.1, abs=0.1)
    assert clear["front_edge_height_m"] == pytest.approx(r + 0.06 * math.sin(lean) - 0.01 * math.cos(lean))
    assert 0.040 < clear["front_edge_height_m"] < 0.042 and clear["upright_floor_height_m"] == pytest.approx(0.02)
    with pytest.raises(ValueError, match="upright"):
        box_clear_rise(np.zeros(3), np.array([0.06, 0.06, 0.05]), r)


def test_the_paper_robot_s_wheels_meet_every_riser_before_its_body():
    # The paper's robot's body (9 x 18 x 32 cm, its floor 2 cm below the axle) has its front face at x = 4.5 cm,
    # behind the 5.8 cm wheel's rim: the rim reaches past it at heights above r - sqrt(r^2 - 4.5^2) = 2.1 cm,
    # below the body's 3.8 cm floor, so a riser either passes under the body or meets a wheel first.
    center, half = base_box(open_stage(DEFAULT_ASSET))
    d = RobotDescription()
    np.testing.assert_allclose(center, d.base.box_center.value, atol=1e-6)
    np.testing.assert_allclose(half, d.base.box_half_extents.value, atol=1e-6)
    r = d.wheel.radius.value
    front = center[0] + half[0]
    floor = r + center[2] - half[2]
    assert r - math.sqrt(r**2 - front**2) == pytest.approx(0.0214, abs=1e-4) and floor == pytest.approx(0.038)
    clear = box_clear_rise(center, half, r)
    assert clear["wheel_meets_every_riser"] is True and clear["front_edge_height_m"] == math.inf
    assert clear["upright_floor_height_m"] == pytest.approx(floor) and clear["lean_rad"] == 0.0
    # A 2 cm deeper floor (1.8 cm above the ground) would let a 2 cm riser reach the body's face first.
    lower = box_clear_rise(center - np.array([0.0, 0.0, 0.02]), half, r)
    assert lower["wheel_meets_every_riser"] is False


def test_the_steady_drive_floor_sits_where_idle_and_wheel_power_balance(five_inch):
    """E(v) = d (P_idle + 2 P_rpm(k v)) / v with P_rpm = a n^2 + b n + c and k = 60 / (2 pi r): its minimum lies
    at v* = sqrt((P_idle + 2 c) / (2 a k^2)), 2.64 m/s for the 5-inch robot (a > 0, no power cap), below its
    3.14 m/s top speed."""
    robot = five_inch
    assert robot.wheel_power_speed_limit == (0.0, 0.0) and wheel_top_rpm(robot) == UNCAPPED_WHEEL_TOP_RPM
    _, _, power = rotor_curves(robot)
    a, b, c = robot.wheel_power_polynomial[0]
    k = 60.0 / (2.0 * math.pi * robot.wheel_radius[0])
    best = math.sqrt((power[0] + 2 * c) / (2 * a * k**2))
    floor = drive_floor(robot, 4.0, 3.14)
    assert floor["speed_m_s"] == pytest.approx(best, abs=3.14 / 200)
    energy = (power[0] + 2 * (a * (k * best) ** 2 + b * k * best + c)) * 4.0 / best
    assert floor["energy_j"] == pytest.approx(energy, rel=1e-4)
    assert best == pytest.approx(2.64, abs=0.01)
    # Capped below v*, the floor sits at the cap.
    assert drive_floor(robot, 4.0, 1.0)["speed_m_s"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="distance"):
        drive_floor(robot, 0.0, 1.0)


def test_the_paper_robot_drives_cheapest_at_its_top_speed(robot):
    """RPM2POWER.csv falls with speed (72 W stalled, 8.7 W at 300 1/min: a < 0, b < 0), so E(v) = d ((P_idle + 2 c)
    / v + 2 b k + 2 a k^2 v) falls at every v, and beyond 300 1/min, where the asset holds P_rpm at 8.7 W as the
    simulator does, as d (P_idle + 2 P_rpm(300)) / v: the floor is the fastest drive allowed."""
    _, _, power = rotor_curves(robot)
    a, b, c = robot.wheel_power_polynomial[0]
    assert a < 0.0 and b < 0.0 and robot.wheel_power_speed_limit == (300.0, 300.0)
    assert wheel_top_rpm(robot) == RobotDescription().wheel.top_speed.value == 300.0
    k = 60.0 / (2.0 * math.pi * robot.wheel_radius[0])
    top = 300.0 / k  # [m/s] 1.82 on 5.8 cm wheels
    assert top == pytest.approx(1.822, abs=1e-3)
    floor = drive_floor(robot, 4.0, top)
    assert floor["speed_m_s"] == pytest.approx(top)
    held = np.polyval(robot.wheel_power_polynomial[0], 300.0)
    assert held == pytest.approx(8.7, abs=0.1)
    assert floor["energy_j"] == pytest.approx((power[0] + 2 * held) * 4.0 / top, rel=1e-9)
    # Past the top speed the wheel power is held, never extrapolated to the negative values the quadratic reaches.
    fast = drive_floor(robot, 4.0, 3.14)
    assert fast["speed_m_s"] == pytest.approx(3.14) and fast["energy_j"] == pytest.approx(
        (power[0] + 2 * held) * 4.0 / 3.14, rel=1e-9
    )


def test_the_five_inch_pyramid_floor_takes_the_cheapest_crossing_the_geometry_allows(five_inch):
    """Below the 5-inch robot's 4.1 cm box clearance four face climbs win; above it one hop over all four risers
    (4 h, twice one hop's energy) beats four single hops. Its wheels top out at 1000 1/min (3.14 m/s)."""
    robot = five_inch
    floor = pyramid_floor(open_stage(FIVE_INCH_ASSET), [0.03, 0.129], measured_drive=23.0, reference=170.0)
    low, high = floor["per_level"]
    drive = floor["drive_4m"]["energy_j"]
    top = UNCAPPED_WHEEL_TOP_RPM * 2 * math.pi / 60 * robot.wheel_radius[0]
    assert floor["wheel_top_speed_m_s"] == pytest.approx(top) and top == pytest.approx(3.14, abs=0.01)
    assert drive == pytest.approx(drive_floor(robot, 4.0, top)["energy_j"])
    assert low["episode_floor_j"] == pytest.approx(drive + 4 * face_climb_floor(robot, 0.03, top, 0.64)["energy_j"])
    assert high["one_hop_over_four_j"] == pytest.approx(2 * high["hop_j"])
    assert high["episode_floor_j"] == pytest.approx(drive + high["one_hop_over_four_j"])
    assert floor["mean_j"] == pytest.approx((low["episode_floor_j"] + high["episode_floor_j"]) / 2)
    assert floor["ratio_ceiling"] == pytest.approx(170.0 / floor["mean_j"])
    assert floor["mean_with_measured_drive_j"] == pytest.approx(floor["mean_j"] - drive + 23.0)
    assert floor["riser_budget_for_4x_j"] == pytest.approx((170.0 / 4 - 23.0) / 4)
    lagged = pyramid_floor(open_stage(FIVE_INCH_ASSET), [0.03, 0.129], reference=170.0, lag=True)
    assert lagged["rotor_lag"] is True and floor["rotor_lag"] is False
    low, high = lagged["per_level"]
    assert low["face_climb_j"] == pytest.approx(lagged_face_climb_floor(robot, 0.03, top, 0.64)["energy_j"])
    assert high["hop_j"] == pytest.approx(lagged_hop_floor(robot, 0.129)["energy_j"])
    assert lagged["mean_j"] > floor["mean_j"] and lagged["ratio_ceiling"] < floor["ratio_ceiling"]


def test_the_paper_robot_s_pyramid_floor_climbs_every_face(robot):
    """The paper's robot's wheels meet every riser first, so face climbs count at every level; at its 1.82 m/s
    top speed four climbs of 12.9 cm (26.6 N each, m g / sqrt(1 + 0.64^2)) cost less than any hop."""
    floor = pyramid_floor(open_stage(DEFAULT_ASSET), [0.03, 0.129], measured_drive=23.0, reference=170.0)
    top = RobotDescription().wheel.top_speed.value * 2 * math.pi / 60 * robot.wheel_radius[0]
    assert floor["wheel_top_speed_m_s"] == pytest.approx(top) and WHEEL_FACE_FRICTION == pytest.approx(0.64)
    assert floor["box"]["wheel_meets_every_riser"] is True
    drive = floor["drive_4m"]["energy_j"]
    assert drive == pytest.approx(drive_floor(robot, 4.0, top)["energy_j"]) and drive > 0.0
    for level in floor["per_level"]:
        climb = face_climb_floor(robot, level["height_m"], top, 0.64)
        assert climb["thrust_n"] == pytest.approx(26.6, abs=0.05)
        assert level["face_climb_j"] == pytest.approx(climb["energy_j"])
        options = [4 * level["hop_j"], level["one_hop_over_four_j"], 4 * level["face_climb_j"]]
        assert level["risers_floor_j"] == pytest.approx(min(options)) == pytest.approx(4 * level["face_climb_j"])
        assert level["episode_floor_j"] == pytest.approx(drive + 4 * level["face_climb_j"])
    assert floor["mean_face_climb_everywhere_j"] == pytest.approx(floor["mean_j"])
