"""Idealised energy floors of crossing one riser, from the asset's calibrated rotors and its base geometry.

Issue 4's 4x target needs a hybrid traversal of the pyramid cheaper than a quarter of the propellers-only
policy's energy. What a riser must cost at least depends on how it is crossed; two idealisations bracket the
ways the robot can do it (``experiments/riser_cost/riser_manoeuvres.py`` sets the measured crossings beside them):

* **A vertical hop.** Both rotors at one PWM, their thrust at its value at once (no spin-up lag), vertical,
  then ballistic to the apex: a burst of length t at net acceleration a rises a t^2 (1 + a/g) / 2. The PWM
  that minimises P(pwm) t, i.e. P / sqrt(T (T - m g)), is the floor. With momentum theory's P ~ T^1.5 it would
  be the thrust 2 m g. On the paper's robot (PWM2TE.csv) the power rises faster than that near the top, and the
  floor sits below it: 1911 µs, 57.9 N against 2 m g = 63.1 N. On the 5-inch robot's bench fit the energy falls
  all the way to full throttle (8.1 N, above 2 m g = 7.5 N).
* **A face climb.** The wheels roll up the riser's vertical face, pressed onto it by the thrust's forward
  part, friction carrying what the thrust's vertical part does not: T (cos lean + mu sin lean) >= m g, least
  at tan(lean) = mu, where T = m g / sqrt(1 + mu^2). Quasi-statically at climbing speed v it costs
  P(T) h / v. It needs the wheel to meet the face first: :func:`box_clear_rise` gives the tallest riser whose
  top passes under the base box's front edge at the deepest lean back the box allows (the 5-inch robot's box
  juts out ahead of its wheels), or says that the wheels meet every riser first (the paper's robot: its body's
  front face lies behind the wheel's rim at every height its floor spans).

Neither counts the drive, the approach or any margin: they are floors of the riser's extra cost.

Both also exist with the asset's own rotor lag (:func:`lagged_hop_floor`, :func:`lagged_face_climb_floor`): the
rotor speed follows its command through the first-order lag the simulator applies (``dbee:rotor:timeConstant``),
so thrust builds up over tens of milliseconds and decays after the cut, and the electrical power follows the
speed. The lagged floors charge the power above the rotors' idle draw, from the command until the rotors are back
at idle; the idle draw itself is the drive floor's. The pure command delay only shifts the burst in time and
costs nothing, so it is left out.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Usd, UsdGeom

from dbee.asset import ROOT, RobotParams, load_robot_params
from dbee.calibration import PWM_CENTER, PWM_HALF_RANGE
from dbee.description import RobotDescription
from dbee.sim import SimConfig, pair_friction
from dbee.terrain import TerrainConfig

GRAVITY = 9.81  # [m/s^2]

WHEEL_TOP_RPM = RobotDescription().wheel.top_speed.value
"""[1/min] the shipped robot's wheel top speed (its description: the last point of RPM2POWER.csv, which the asset
authors as ``dbee:wheel:powerSpeedLimit``)."""

UNCAPPED_WHEEL_TOP_RPM = 1000.0
"""[1/min] the top speed assumed for an asset that authors no ``dbee:wheel:powerSpeedLimit``: the 5-inch robot's
(``assets/doublebee_5in``, its description's ``wheel.no_load_rpm`` at 1d8f102, 3.1 m/s on 3 cm wheels)."""


def wheel_top_rpm(robot: RobotParams) -> float:
    """[1/min] the wheel motor's top speed for ``robot``: the speed its asset holds the wheel power at
    (``dbee:wheel:powerSpeedLimit``, "the motor cannot run faster"), else :data:`UNCAPPED_WHEEL_TOP_RPM`."""
    limit = float(min(robot.wheel_power_speed_limit))
    return limit if limit > 0.0 else UNCAPPED_WHEEL_TOP_RPM


WHEEL_FACE_FRICTION = float(
    pair_friction(RobotDescription().friction.value, TerrainConfig().friction, SimConfig().friction_combination)
)
"""[-] the wheel/terrain pair's coefficient as the simulator combines it by default (``dbee.sim.pair_friction``):
0.8 x 0.8 = 0.64 under the paper's product rule (SPEC §2)."""

PYRAMID_RISERS = 4
"""Risers between the pyramid's platform and its border, the 4 m evaluation goal (dbee.terrain's 10 m tile)."""

PYRAMID_GOAL_M = 4.0


def rotor_curves(robot: RobotParams, pwm_step: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PWM [µs] over the ESC range, both rotors' static thrust [N] and electrical power [W] there, shape (n,)."""
    lo, hi = (float(p) for p in robot.pwm_limits)
    pwm = np.arange(lo, hi + 0.5 * pwm_step, pwm_step)
    thrust, power = _both_rotors_at(robot, (pwm, pwm))
    return pwm, thrust, power


def _both_rotors_at(robot: RobotParams, pwm: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Static thrust [N] and electrical power [W] summed over both rotors at their PWMs [µs] (left, right)."""
    x = [(p - PWM_CENTER) / PWM_HALF_RANGE for p in pwm]
    thrust = sum(np.maximum(np.polyval(robot.thrust_polynomial[side], x[side]), 0.0) for side in (0, 1))
    power = sum(np.polyval(robot.power_polynomial[side], x[side]) for side in (0, 1))
    return thrust, power


def nominal_hop_floor(robot: RobotParams, rise: float, gravity: float = GRAVITY) -> dict:
    """The cheapest ideal vertical hop of ``rise`` [m]: its energy [J], PWM [µs], burst time [s], power [W]."""
    if not rise > 0.0:
        raise ValueError(f"nominal_hop_floor: rise = {rise} m must be positive")
    pwm, thrust, power = rotor_curves(robot)
    accel = thrust / robot.total_mass - gravity
    up = accel > 0.0
    if not up.any():
        raise ValueError("nominal_hop_floor: the rotors cannot lift the robot at any PWM")
    t = np.sqrt(2.0 * rise / (accel[up] * (1.0 + accel[up] / gravity)))
    energy = power[up] * t
    i = int(np.argmin(energy))
    return {
        "energy_j": float(energy[i]),
        "pwm_us": float(pwm[up][i]),
        "burst_s": float(t[i]),
        "power_w": float(power[up][i]),
    }


def face_climb_floor(robot: RobotParams, rise: float, speed: float, friction: float, gravity: float = GRAVITY) -> dict:
    """The ideal quasi-static climb of a riser face of ``rise`` [m] at ``speed`` [m/s] with wheel-face friction
    ``friction`` [-]: its energy [J], the least thrust [N], its PWM [µs] and power [W], the thrust lean [rad]."""
    if not (rise > 0.0 and speed > 0.0 and friction >= 0.0):
        raise ValueError(f"face_climb_floor: rise {rise} m, speed {speed} m/s, friction {friction}: need rise, "
                         "speed > 0 and friction >= 0")  # fmt: skip
    need = robot.total_mass * gravity / math.sqrt(1.0 + friction**2)
    pwm, thrust, power = rotor_curves(robot)
    if thrust.max() < need:
        raise ValueError(f"face_climb_floor: the rotors give at most {thrust.max():.2f} N, below {need:.2f} N")
    i = int(np.argmax(thrust >= need))
    return {"energy_j": float(power[i] * rise / speed), "thrust_n": need, "pwm_us": float(pwm[i]),
            "power_w": float(power[i]), "lean_rad": math.atan(friction)}  # fmt: skip


LAG_DT = 5.0e-4
"""[s] time step of the lagged floors' integration: the lag is discretised exactly; the flight's explicit steps
move the energies by < 0.5 % against 2e-4 s (tests/dbee/test_crossing.py). The rotor lag is 60 ms on the paper's
robot, 30 ms on the 5-inch one."""


def _both_rotors(robot: RobotParams, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Thrust [N] and power [W] summed over both rotors at their speeds ``speed`` [rad/s], shape (2, ...)."""
    lo, hi = (float(p) for p in robot.pwm_limits)
    return _both_rotors_at(robot, tuple(np.clip(robot.pwm_offset + robot.pwm_gain * speed[side], lo, hi)
                                        for side in (0, 1)))  # fmt: skip


def _lag_factors(robot: RobotParams, dt: float) -> np.ndarray:
    """Per-side exact discretisation of the first-order rotor lag over ``dt`` [s], shape (2, 1)."""
    tau = np.asarray(robot.rotor_time_constant, dtype=np.float64)
    if not (tau > 0.0).all():
        raise ValueError(f"dbee:rotor:timeConstant = {tuple(tau)} s: the lagged floors need positive time constants")
    return (1.0 - np.exp(-dt / tau))[:, None]


def lagged_hop_floor(
    robot: RobotParams,
    rise: float,
    pwm_step: float = 20.0,
    burst_step: float = 0.002,
    max_burst: float = 0.3,
    gravity: float = GRAVITY,
    dt: float = LAG_DT,
) -> dict:
    """The cheapest vertical hop of ``rise`` [m] from standstill on the ground with the asset's rotor lag: both
    rotors commanded to one PWM for a burst, then to idle; the thrust, vertical, lifts the robot once it exceeds
    the weight. Searched over PWM (``pwm_step`` [µs]) and burst length (``burst_step`` up to ``max_burst`` [s]).
    Returns its energy above idle [J], PWM [µs], burst [s], or raises if no hop in the search reaches ``rise``."""
    if not rise > 0.0:
        raise ValueError(f"lagged_hop_floor: rise = {rise} m must be positive")
    lo, hi = (float(p) for p in robot.pwm_limits)
    pwms = np.arange(lo + pwm_step, hi + 0.5 * pwm_step, pwm_step)
    bursts = np.arange(burst_step, max_burst + 0.5 * burst_step, burst_step)
    pwm, burst = (a.ravel() for a in np.meshgrid(pwms, bursts, indexing="ij"))
    command = (pwm - robot.pwm_offset) / robot.pwm_gain  # [rad/s]
    alpha = _lag_factors(robot, dt)
    idle = _both_rotors(robot, np.zeros((2, 1)))[1][0]
    tau = max(robot.rotor_time_constant)
    # Long enough for the longest burst, the rotors' decay and the climb to the apex of a 1 m hop.
    steps = int(math.ceil((max_burst + 10.0 * tau + math.sqrt(2.0 / gravity)) / dt))
    speed = np.zeros((2, pwm.size))
    z = np.zeros(pwm.size)
    v = np.zeros(pwm.size)
    apex = np.zeros(pwm.size)
    energy = np.zeros(pwm.size)
    for i in range(steps):
        target = np.where(i * dt < burst, command, 0.0)
        speed += alpha * (target - speed)
        thrust, power = _both_rotors(robot, speed)
        energy += (power - idle) * dt
        a = thrust / robot.total_mass - gravity
        grounded = (z <= 0.0) & (v <= 0.0) & (a <= 0.0)  # the ground holds the robot until the thrust lifts it
        v = np.where(grounded, 0.0, v + a * dt)
        z = np.maximum(z + v * dt, 0.0)
        apex = np.maximum(apex, z)
    reach = apex >= rise
    if not reach.any():
        raise ValueError(f"lagged_hop_floor: no burst up to {max_burst} s reaches {rise} m")
    j = int(np.argmin(np.where(reach, energy, np.inf)))
    return {"energy_j": float(energy[j]), "pwm_us": float(pwm[j]), "burst_s": float(burst[j])}


def lagged_face_climb_floor(robot: RobotParams, rise: float, speed: float, friction: float) -> dict:
    """The face climb of :func:`face_climb_floor` with the asset's rotor lag: full throttle until the thrust
    reaches the least that climbs (the fastest spin-up, and so the cheapest: the power rises with the speed),
    then that thrust held for ``rise`` / ``speed`` [s], then idle; the thrust below it lifts nothing. Returns its
    energy above idle [J], the spin-up time [s] and the thrust [N]."""
    ideal = face_climb_floor(robot, rise, speed, friction)
    need = ideal["thrust_n"]
    hold = (ideal["pwm_us"] - robot.pwm_offset) / robot.pwm_gain  # [rad/s]
    full = (float(robot.pwm_limits[1]) - robot.pwm_offset) / robot.pwm_gain
    alpha = _lag_factors(robot, LAG_DT)
    idle = _both_rotors(robot, np.zeros((2, 1)))[1][0]
    state = np.zeros((2, 1))
    energy, t, spin_up, climbed = 0.0, 0.0, None, 0.0
    tail = 10.0 * max(robot.rotor_time_constant)
    while True:
        if spin_up is None:
            target = full
        elif climbed < rise / speed:
            target = hold
        else:
            target = 0.0
        state += alpha * (target - state)
        thrust, power = _both_rotors(robot, state)
        energy += float(power[0] - idle) * LAG_DT
        t += LAG_DT
        if spin_up is None and thrust[0] >= need:
            spin_up = t
        elif spin_up is None and t > 100.0 * max(robot.rotor_time_constant):  # full thrust only just reaches it
            raise ValueError(
                f"lagged_face_climb_floor: the rotors' thrust does not reach the {need:.2f} N a climb needs"
            )
        elif spin_up is not None and climbed < rise / speed:
            climbed += LAG_DT
        elif spin_up is not None and t > spin_up + rise / speed + tail:
            break
    return {"energy_j": energy, "spin_up_s": spin_up, "thrust_n": need}


def base_box(stage: Usd.Stage) -> tuple[np.ndarray, np.ndarray]:
    """The base collider's centre and half extents [m] in the base frame (its origin on the axle), each (3,)."""
    prim = stage.GetPrimAtPath(f"{ROOT}/base/collision")
    if not prim or not prim.IsA(UsdGeom.Cube):
        raise ValueError(f"{ROOT}/base/collision: the base collider must be a Cube prim (as scripts/build_asset.py "
                         "authors it) to read its geometry")  # fmt: skip
    size = float(UsdGeom.Cube(prim).GetSizeAttr().Get())
    matrix = np.array(UsdGeom.Xformable(prim).GetLocalTransformation(), dtype=np.float64)  # row-vector convention
    center = matrix[3, :3]
    half = 0.5 * size * np.linalg.norm(matrix[:3, :3], axis=1)
    return center, half


def box_clear_rise(center: np.ndarray, half: np.ndarray, wheel_radius: float) -> dict:
    """The deepest lean back [rad] before the box's rear bottom edge touches flat ground (the axle at the wheel
    radius), and the height [m] of its front bottom edge above the ground there: the tallest riser whose top
    passes under the box, so that the wheels meet it first.

    Where the box's front face lies behind the wheel's rim at every height the box spans when upright, no riser
    meets the box first: a riser below the box's floor passes under it, and one reaching the floor meets the rim
    ahead of the face (the rim reaches x = sqrt(2 r h - h^2) at height h < r, x = r above). Then
    ``wheel_meets_every_riser`` is True, ``front_edge_height_m`` infinite and the lean 0 (none is needed)."""
    cx, cz = float(center[0]), float(center[2])
    hx, hz = float(half[0]), float(half[2])

    def height(x: float, z: float, lean: float) -> float:  # above the ground, leaning back (nose up) by lean
        return wheel_radius + x * math.sin(lean) + z * math.cos(lean)

    lo, hi = 0.0, 0.5 * math.pi
    if height(cx - hx, cz - hz, lo) <= 0.0:
        raise ValueError("box_clear_rise: the box reaches the ground when upright")
    front, floor = cx + hx, height(cx, cz - hz, 0.0)
    if front < wheel_radius and wheel_radius - math.sqrt(wheel_radius**2 - front**2) <= floor:
        return {"lean_rad": 0.0, "front_edge_height_m": math.inf, "upright_floor_height_m": floor,
                "wheel_meets_every_riser": True}  # fmt: skip
    for _ in range(60):  # bisection on the rear edge's height
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if height(cx - hx, cz - hz, mid) > 0.0 else (lo, mid)
    return {"lean_rad": lo, "front_edge_height_m": height(cx + hx, cz - hz, lo), "upright_floor_height_m": floor,
            "wheel_meets_every_riser": False}  # fmt: skip


def drive_floor(robot: RobotParams, distance: float, top_speed: float) -> dict:
    """The cheapest steady drive over ``distance`` [m] at a speed up to ``top_speed`` [m/s]: rotors idle at the
    ESC minimum, both wheels charged SPEC's P_rpm at the matching reference, held beyond the asset's
    ``dbee:wheel:powerSpeedLimit`` as the simulator holds it, no acceleration, no turning. Its energy [J] and
    speed [m/s]."""
    if not (distance > 0.0 and top_speed > 0.0):
        raise ValueError(f"drive_floor: distance {distance} m and top speed {top_speed} m/s must be positive")
    _, _, power = rotor_curves(robot)
    speed = np.linspace(top_speed / 200.0, top_speed, 200)
    rpm = speed / float(robot.wheel_radius[0]) * 60.0 / (2.0 * math.pi)
    wheels = 0.0
    for side in (0, 1):
        limit = float(robot.wheel_power_speed_limit[side])
        wheels = wheels + np.polyval(robot.wheel_power_polynomial[side], np.minimum(rpm, limit) if limit > 0 else rpm)
    energy = (power[0] + wheels) * distance / speed
    i = int(np.argmin(energy))
    return {"energy_j": float(energy[i]), "speed_m_s": float(speed[i])}


def pyramid_floor(
    stage: Usd.Stage,
    heights: list[float],
    measured_drive: float | None = None,
    reference: float | None = None,
    lag: bool = False,
) -> dict:
    """The idealised floor of a 4 m pyramid episode per level (riser height ``heights`` [m]): the ideal steady
    drive (up to the wheel motor's top speed) plus the cheapest of four ideal hops, one ideal hop over all four
    risers (4 h; the treads crossed in the air cost nothing), and, where the wheels meet the riser before the
    base box does, four ideal face climbs at the top speed. Returns the levels, their mean [J] and, with a
    ``reference`` energy [J], the largest ratio reference / hybrid it allows. Beside it: the same with the
    ``measured_drive`` [J] over 4 m, and with face climbs at every level (a base that lets the wheels meet every
    riser). ``lag``: the hops and climbs with the asset's rotor lag (:func:`lagged_hop_floor`,
    :func:`lagged_face_climb_floor`) instead of lag-free."""
    robot = load_robot_params(stage)
    center, half = base_box(stage)
    wheel_radius = float(robot.wheel_radius[0])
    clear = box_clear_rise(center, half, wheel_radius)
    top_speed = wheel_top_rpm(robot) * 2.0 * math.pi / 60.0 * wheel_radius  # [m/s]
    drive = drive_floor(robot, PYRAMID_GOAL_M, top_speed)
    n = PYRAMID_RISERS
    per_level = []
    hop_floor = lagged_hop_floor if lag else nominal_hop_floor
    climb_floor = lagged_face_climb_floor if lag else face_climb_floor
    for h in heights:
        hop = hop_floor(robot, h)["energy_j"]
        hop_all = hop_floor(robot, n * h)["energy_j"]
        climb = climb_floor(robot, h, top_speed, WHEEL_FACE_FRICTION)["energy_j"]
        risers = min([n * hop, hop_all] + ([n * climb] if h < clear["front_edge_height_m"] else []))
        per_level.append({"height_m": h, "hop_j": hop, "one_hop_over_four_j": hop_all, "face_climb_j": climb,
                          "risers_floor_j": risers, "episode_floor_j": drive["energy_j"] + risers})  # fmt: skip
    risers = float(np.mean([p["risers_floor_j"] for p in per_level]))
    everywhere = float(np.mean([n * p["face_climb_j"] for p in per_level]))
    out = {"rotor_lag": lag, "box": clear, "friction": WHEEL_FACE_FRICTION, "wheel_top_speed_m_s": top_speed,
           "drive_4m": drive, "per_level": per_level, "mean_j": drive["energy_j"] + risers,
           "mean_face_climb_everywhere_j": drive["energy_j"] + everywhere}  # fmt: skip
    if measured_drive is not None:
        out["measured_drive_4m_j"] = measured_drive
        out["mean_with_measured_drive_j"] = measured_drive + risers
    if reference:
        out["ratio_ceiling"] = reference / out["mean_j"]
        out["ratio_ceiling_face_climb_everywhere"] = reference / out["mean_face_climb_everywhere_j"]
        if measured_drive is not None:
            out["ratio_ceiling_with_measured_drive"] = reference / out["mean_with_measured_drive_j"]
            # [J] what a riser may cost on average for the ratio to reach 4, after the measured drive
            out["riser_budget_for_4x_j"] = (reference / 4.0 - measured_drive) / n
    return out
