"""Simulated flight logs with an undeclared effect: the "truth" the identification is tested against.

A truth case is the declared simulator plus at most one effect the declared model (the shipped asset) lacks:

- ``null``: none (the declared model exactly);
- ``supply_voltage``: thrust and power at a fixed PWM follow the battery voltage as (V/V_ref)^a, with the
  exponents identified on the real bench data (docs/notebook/2026-12-24.md: a = 1.603 thrust, 2.275 power), and a pack
  whose open-circuit voltage differs per flight (3.53-4.13 V a cell: a LiPo from nearly empty to full) behind the
  robot's internal resistance (:meth:`dbee.deploy.vehicle_backend.Battery.for_robot`: the cells its V_ref names,
  21.2-24.8 V and 21 mOhm for the paper's 6S robot, 10.6-12.4 V and 20 mOhm for the 5-inch 3S one), so the
  voltage also sags with load. Every case logs that pack's voltage and current (only this one's rotors feel it);
- ``command_delay``: the autopilot writes its outputs one control period late (20 ms on top of the declared
  5 ms ESC delay), done by applying the previous period's logged command;
- ``ground_effect``: the rotor kernel's Cheeseman-Bennett term (dbee.kernels.rotor) with R = the propeller
  radius (0.0635 m, 5 in), hub heights measured from the flat ground plane at z = 0 (the truth flights fly
  over flat ground; the kernel also measures them on a terrain mesh); these flights stay low (0.03-0.2 m
  above resting height, hubs ~0.1-0.3 m up) where the effect is +0.3 to +3 % of thrust;
- ``rotor_lag``: the rotors' first-order lag is 0.08 s instead of the declared 0.03 s (a heavier propeller
  or a slower ESC). The time constant is per rotor (ActuatorParams.rotor_time_constant, shape (2,)), not per
  world, so cases with their own time constant fly in their own Simulator (:func:`simulate_truth` groups
  cases by it); the other cases keep sharing one;
- ``rotor_drag_torque``: the propellers' aerodynamic drag pushes back on the body about each rotor axis,
  Q = -s k T (the rotor kernel's term, switched off in the declared model), with k = 0.016 m (the upper end of
  the 0.01-0.016 m typical of 5 in propellers, apart from the asset's 0.012 m so that a recovered value is
  not the declared one read back). With equal thrusts the two counter-rotating rotors' torques cancel, so
  these flights also hold roll with differential thrust and dither it (``roll_dither``): the yaw residual
  then follows T_left - T_right. The drag torque is a kernel switch (SimConfig.rotor_drag_torque), so these
  cases fly in their own Simulator too;
- ``rolling_resistance``: the wheel kernel's rolling resistance, tau = -C_rr N r clamp(w / w_db, -1, 1) on each
  wheel (dbee.kernels.drives.wheel_step, off in the declared model), C_rr = 0.04 (a hard floor under small
  rubber wheels: 0.01-0.05 is typical there; 0.03 left the held-out gain at 2 %, under identify's 5 %).
  C_rr is per wheel, not per world: its own Simulator. These
  flights drive on the ground instead of hopping (``drive``, see below);
- ``back_emf_torque_limit``: the wheel kernel's back-EMF band, torque in [-tau_s - b w, tau_s - b w] (off in the
  declared model), b = 0.0075 N*m*s/rad: with the asset's 0.15 N*m stall torque a free speed of 20 rad/s (190 rpm,
  a small 12 V gearmotor), where the asset's power model assumes 105 rad/s. Per wheel: its own Simulator. Its drive
  flights aim at 24-32 rad/s (forward on even flights, backward on odd ones, the reference ramped 1.5 rad/s every
  second period), so the wheel loop saturates at the free speed; faster free speeds (30 rad/s and up) need
  0.9 m/s and more, where these flights' pitch loop lets the box touch the floor and the wheels slip (measured:
  0.2 m/s slip, box 0.3 mm into the floor, with or without the band).

Drive flights (``TruthCase.drive``): resting on the wheels throughout, the rotors below hover at a PWM drawn
per 0.3 s from DRIVE_PWM (43-79 % of the weight on the rotors: the wheels' normal load varies, which separates
rolling resistance from a constant force), the wheel speed reference ramped (1 rad/s every second control
period: gentle enough not to slip the lightly loaded wheels) towards a target drawn per 0.3 s in
±DRIVE_SPEED (both directions: rolling resistance changes sign with the speed, an offset does not), and the
base's pitch held by the tilt servos (a PD loop on the logged pitch, PITCH_KP/PITCH_KD): base and arms sit
above the axle, and on idle tilts the drive torque's reaction tips the base onto its box edge, a contact no
replay knows about. The flights record the box's lowest corner and the wheels' slip (``Flight.diagnostics``).

Every other case flies the same kind of flight: vertical hops under a PD + integral height controller with random
height steps and a PWM dither (±25 µs held for random periods: excitation for identification); even
flights start resting on the wheels, odd ones hovering at 0.3 m, each holding its start command for
``TruthConfig.hold_s`` before the controller engages (a log opens in steady state, as replay assumes).
The log is what an autopilot would record:
RC outputs (integer µs), attitude, position/velocity (motion-capture-fed EKF), accelerometer (the centre of
mass's specific force, mean over the period ending at the sample) and battery voltage/current, with sensor
noise (:class:`SensorNoise`), the tlog field quantisation, 50 Hz state/outputs and a 10 Hz battery: written
as .tlog (MAVLink, as a ground station records it) and as .bin (DataFlash).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import newton
import numpy as np

from dbee.deploy import frames
from dbee.deploy.ardupilot import parameter_values
from dbee.deploy.channels import PassthroughMap
from dbee.deploy.link import TlogWriter, mavlink
from dbee.deploy.vehicle_backend import Battery
from dbee.sim import DEFAULT_ASSET, SimConfig, Simulator
from dbee.sysid.dataflash import DataFlashWriter, write_flight
from dbee.sysid.flight import GRAVITY, Flight
from dbee.sysid.replay import MAX_PHYSICS_DT, system_velocity

BENCH_THRUST_EXPONENT = 1.603  # [-] docs/notebook/2026-12-24.md, bench identification (2S vs 3S packs)
BENCH_POWER_EXPONENT = 2.275  # [-] same source
DRIVE_SPEED = 20.0  # [rad/s] largest wheel speed target of the drive flights (0.6 m/s on the 0.03 m wheels)
EPOCH_US = 1_765_000_000_000_000  # [µs] a fixed Unix time for the tlog's receive stamps (reproducible files)


@dataclass(frozen=True)
class TruthCase:
    """One undeclared effect (or none): ``name`` is what identification should report ("" for null)."""

    name: str
    thrust_exponent: float = 0.0  # [-] truth thrust ∝ (V/V_ref)^a; 0: no voltage dependence
    power_exponent: float = 0.0  # [-]
    delay_periods: int = 0  # whole control periods by which the outputs act late
    # [V] range of the pack's open-circuit voltage per cell per flight (x the robot's cells, Battery.for_robot):
    # 3.53-4.13 V is a LiPo from nearly empty to full (10.6-12.4 V for 3S, 21.2-24.8 V for 6S)
    cell_voltage: tuple[float, float] = (10.6 / 3, 12.4 / 3)
    ground_effect_radius: float = 0.0  # [m] Cheeseman-Bennett rotor radius of the truth; 0: no ground effect
    time_constant: float | None = None  # [s] truth rotor lag; None: the asset's (declared) value
    heights: tuple[float, float] = (0.15, 0.5)  # [m] range of the height steps above resting height
    airborne_start: float = 0.3  # [m] odd flights' start height above resting height
    drag_torque_coefficient: float = 0.0  # [m] truth rotor drag torque per unit thrust; 0: none
    # [µs] amplitude of a differential PWM dither (left +, right -) with a roll PD loop on differential thrust;
    # 0: both rotors get the same PWM and roll is not controlled (the hops are symmetric and stay level)
    roll_dither: float = 0.0
    rolling_resistance: float = 0.0  # [-] truth wheel rolling-resistance coefficient C_rr; 0: none
    torque_speed_slope: float = 0.0  # [N*m*s/rad] truth wheel-motor back-EMF slope b; 0: constant torque limit
    drive: bool = False  # ground-driving flights (module docstring) instead of hops
    # [rad/s] drive flights: range of the wheel speed targets drawn per DRIVE_PERIOD_S (negated on odd flights
    # with ``drive_alternate``), and the reference's largest step every second control period
    drive_speed: tuple[float, float] = (-DRIVE_SPEED, DRIVE_SPEED)
    drive_alternate: bool = False
    drive_ramp: float = 1.0

    @property
    def label(self) -> str:
        return self.name or "null"


CASES = {
    "null": TruthCase(""),
    "supply_voltage": TruthCase("supply_voltage", BENCH_THRUST_EXPONENT, BENCH_POWER_EXPONENT),
    "command_delay": TruthCase("command_delay", delay_periods=1),
}
PROPELLER_RADIUS = 0.0635  # [m] the shipped asset's 5 in propeller (dbee.description): the truth's R
TRUE_TIME_CONSTANT = 0.08  # [s] truth rotor lag, vs the declared 0.03 s: within the 10-100 ms of small rotors
TRUE_DRAG_COEFFICIENT = 0.016  # [m] truth drag torque per unit thrust, vs the asset's 0.012 m (switched off)
# Roll loop of the drag-torque flights, on differential PWM [µs] (left + u, right - u): ~10 rad/s bandwidth,
# damping ~0.7 on the ~4e-3 kg*m^2 roll inertia with ~5e-3 N/µs thrust slope at hover and 0.2 m arms.
ROLL_KP = 200.0  # [µs/rad]
ROLL_KD = 28.0  # [µs/(rad/s)]
TRUE_ROLLING_RESISTANCE = 0.04  # [-] truth C_rr: hard floor, small rubber wheels (typical 0.01-0.05)
# Drive flights: rotor PWM range [µs], 1300-1500 µs carry 43-79 % of the weight (hover at 1593 µs): enough thrust for
# the pitch loop's authority (tilted thrust about the axle; the box stays >= 5 mm up), wheels loaded 0.21-0.57 m g.
DRIVE_PWM = (1300.0, 1500.0)
DRIVE_PERIOD_S = 0.3  # [s] how long a drawn PWM and speed target hold
# Pitch loop of the drive flights, tilt reference [rad] per base pitch [rad] and pitch rate [rad/s]: measured on
# the shipped asset at 2.5e-3 s (50 Hz loop): these keep |pitch| < 0.25 rad and the box >= 5 mm off the floor;
# 2x the gain or 3x the damping oscillates (the servo lag in a 20 ms loop), half the gain lets the box touch.
PITCH_KP = 1.2  # [rad/rad]
PITCH_KD = 0.1  # [rad/(rad/s)]
PITCH_TILT_LIMIT = 0.8  # [rad] tilt reference bound of the pitch loop
TRUE_TORQUE_SPEED_SLOPE = 0.0075  # [N*m*s/rad] truth b: 0.15 N*m stall over a 20 rad/s (190 rpm) no-load speed
BACK_EMF_DRIVE_SPEED = (24.0, 32.0)  # [rad/s] its flights' targets: beyond the 20 rad/s free speed
# Cases for library effects beyond the first three, simulated apart (tests/dbee/sysid/test_truth_effects.py). Their
# truths are the 5-inch robot's (dbee.sim.FIVE_INCH_ASSET: 5 in propellers, hubs 0.1-0.3 m up, 0.15 N*m wheel
# motors, loops tuned on 0.38 kg) and they fly it (TruthConfig(asset=FIVE_INCH_ASSET)); on the paper's robot the
# hubs sit >= 0.44 m up (no ground effect to see) and its drive flights slip under these loops. CASES fly either.
EFFECT_CASES = {
    "ground_effect": TruthCase(
        "ground_effect", ground_effect_radius=PROPELLER_RADIUS, heights=(0.03, 0.2), airborne_start=0.08
    ),  # fmt: skip
    "rotor_lag": TruthCase("rotor_lag", time_constant=TRUE_TIME_CONSTANT),
    "rotor_drag_torque": TruthCase(
        "rotor_drag_torque", drag_torque_coefficient=TRUE_DRAG_COEFFICIENT, roll_dither=20.0
    ),
    "rolling_resistance": TruthCase("rolling_resistance", rolling_resistance=TRUE_ROLLING_RESISTANCE, drive=True),
    "back_emf_torque_limit": TruthCase(
        "back_emf_torque_limit",
        torque_speed_slope=TRUE_TORQUE_SPEED_SLOPE,
        drive=True,
        drive_speed=BACK_EMF_DRIVE_SPEED,
        drive_alternate=True,
        drive_ramp=1.5,
    ),  # fmt: skip
}


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the logged signals (white, Gaussian), with the reason for each."""

    position: float = 1e-3  # [m] motion capture
    velocity: float = 0.01  # [m/s] EKF velocity from motion capture
    attitude: float = 3e-3  # [rad] ~0.2 deg EKF attitude
    rate: float = 0.01  # [rad/s] gyro after filtering
    accel: float = 0.1  # [m/s^2] accelerometer with propeller vibration (dominates the MEMS noise floor)
    voltage: float = 0.01  # [V] ADC
    current: float = 0.05  # [A] hall sensor


@dataclass(frozen=True)
class TruthConfig:
    """How many flights per case, how long, and the simulator settings (same as the replay's)."""

    flights: int = 4
    duration_s: float = 1.6  # [s] per flight
    physics_dt: float = 1.0e-3  # [s]
    device: str = "cpu"
    asset: Path = DEFAULT_ASSET
    battery_rate_hz: float = 10.0  # [Hz] BATTERY_STATUS / BAT
    # [s] each flight's log opens with its start command held (armed, before the height controller engages):
    # replay starts a log's first row in steady state on that row's command, as no log shows what came
    # before it; a controller output at the very first row would start the truth from other rotor speeds.
    hold_s: float = 0.1
    noise: SensorNoise = field(default_factory=SensorNoise)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.physics_dt > MAX_PHYSICS_DT * (1 + 1e-9):
            raise ValueError(
                f"TruthConfig.physics_dt = {self.physics_dt} s: above {MAX_PHYSICS_DT} s the tilt servos chatter "
                "and the truth holds motion no log records (dbee.sysid.replay.MAX_PHYSICS_DT); use 2.5e-3 or 1e-3 s"
            )


def simulate_truth(cases: dict[str, TruthCase], config: TruthConfig = TruthConfig()) -> dict[str, Flight]:
    """Fly every case's flights (one world per flight) in one simulator per rotor time constant (a per-rotor
    parameter: cases declaring their own fly apart, in order of first appearance); returns noise-free
    :class:`Flight` rows on a 50 Hz clock per case (segments = flights, each flight's clock starting 1 s
    after the last), in the order of ``cases``."""
    groups: dict[tuple, dict[str, TruthCase]] = {}
    for name, case in cases.items():
        key = (case.time_constant, case.drag_torque_coefficient, case.rolling_resistance, case.torque_speed_slope)
        groups.setdefault(key, {})[name] = case
    out: dict[str, Flight] = {}
    for group in groups.values():
        out.update(_simulate_group(group, config))
    return {name: out[name] for name in cases}


def _simulate_group(cases: dict[str, TruthCase], config: TruthConfig) -> dict[str, Flight]:
    """:func:`simulate_truth` for cases sharing one rotor time constant and drag torque coefficient: one
    simulator, one world per flight."""
    names = list(cases)
    per = config.flights
    n = len(names) * per
    drag = cases[names[0]].drag_torque_coefficient
    sim = Simulator(SimConfig(asset=Path(config.asset), world_count=n, device=config.device,
                              physics_dt=config.physics_dt, rotor_drag_torque=drag > 0.0))  # fmt: skip
    if drag > 0.0:
        sim.params.drag_torque_coefficient.assign(np.full(2, drag, np.float32))
    robot, dt = sim.robot, sim.control_dt
    rng = np.random.default_rng(config.seed)
    channels = PassthroughMap.from_robot(robot)
    exps = {(c.thrust_exponent, c.power_exponent) for c in cases.values() if c.thrust_exponent or c.power_exponent}
    if len(exps) > 1:
        raise ValueError("simulate_truth: the voltage exponents are per rotor, not per world: one voltage case per run")
    a, b = exps.pop() if exps else (0.0, 0.0)
    sim.params.thrust_voltage_exponent.assign(np.full(2, a, np.float32))
    sim.params.power_voltage_exponent.assign(np.full(2, b, np.float32))
    tau = cases[names[0]].time_constant
    if tau is not None:
        sim.params.rotor_time_constant.assign(np.full(2, tau, np.float32))
    c_rr = cases[names[0]].rolling_resistance
    if c_rr > 0.0:
        sim.params.wheel_rolling_resistance.assign(np.full(2, c_rr, np.float32))
    slope = cases[names[0]].torque_speed_slope
    if slope > 0.0:
        sim.params.wheel_torque_speed_slope.assign(np.full(2, slope, np.float32))
    case_of = np.repeat(np.arange(len(names)), per)
    voltage_world = np.array([cases[names[c]].thrust_exponent != 0 or cases[names[c]].power_exponent != 0
                              for c in case_of])  # fmt: skip
    delay = np.array([cases[names[c]].delay_periods for c in case_of])
    # The robot's own pack (cells and resistance from its V_ref), not a fixed 3S one: on the 22.2 V paper robot a
    # 3S pack's (11.5/22.2)^1.6 = 35 % thrust left the supply_voltage flights on the ground, saturating at 2000 µs.
    pack = Battery.for_robot(sim.robot)
    v_oc = np.array([rng.uniform(*cases[names[c]].cell_voltage) for c in case_of]) * pack.cells
    batteries = [replace(pack, open_circuit_voltage=float(v)) for v in v_oc]
    radius = np.array([cases[names[c]].ground_effect_radius for c in case_of])
    sim.params.ground_effect_radius.assign(np.repeat(radius[:, None], 2, axis=1).astype(np.float32))
    low = np.array([cases[names[c]].heights[0] for c in case_of])
    high = np.array([cases[names[c]].heights[1] for c in case_of])
    lift = np.array([cases[names[c]].airborne_start for c in case_of])
    roll_dither = np.array([cases[names[c]].roll_dither for c in case_of])
    drive = np.array([cases[names[c]].drive for c in case_of])
    speed_low, speed_high = np.array([cases[names[c]].drive_speed for c in case_of]).T
    speed_sign = np.where([cases[names[c]].drive_alternate for c in case_of], 1 - 2 * (np.arange(n) % 2), 1)
    drive_ramp = np.array([cases[names[c]].drive_ramp for c in case_of])
    v_ref = float(robot.reference_voltage[0])
    base = sim.index.base_body.numpy()
    rest = float(sim.model.joint_q.numpy()[sim.index.free_q_start[0] + 2])
    airborne = ((np.arange(n) % 2) == 1) & ~drive
    start = np.zeros((n, 3))
    start[:, 2] = rest + np.where(airborne, lift, 0.0)
    hover = robot.hover_pwm()
    neutral = channels.neutral_pwm().astype(np.float64)

    def command_of(pwm: np.ndarray) -> np.ndarray:
        return np.array([channels.to_command(p) for p in pwm])

    pwm0 = np.tile(neutral, (n, 1))
    pwm0[:, 0:2] = np.where(airborne, round(hover), round(hover - 40.0))[:, None]
    pwm0[drive, 0:2] = round(np.mean(DRIVE_PWM))
    sim.reset(base_position=start, command=command_of(pwm0))
    steps = int(round(config.duration_s / dt))
    hold = int(round(config.hold_s / dt))
    log = {k: [] for k in ("pwm", "pos", "quat", "vel", "omega", "sf", "power", "volt")}
    z_ref = start[:, 2] + np.where(airborne, 0.0, np.minimum(0.25, high))
    integral = np.zeros(n)
    dither = np.zeros(n)
    differential = np.zeros(n)
    # One control period on the start command before the log opens: the first row then carries the power the
    # start command draws (and its battery sample that power's sag) and the accelerometer a real sample. Before,
    # row 0 logged 0 W at the open-circuit voltage beside a hovering or near-hovering rotor, an outlier in each
    # run's voltage-sag fit (dbee.sysid.flight.row_voltage) that grew with the 3.22 kg robot's kilowatt loads.
    v_prev = system_velocity(sim)
    sim.params.supply_voltage.assign(np.where(voltage_world, v_oc, v_ref).astype(np.float32))
    sim.set_command(command_of(pwm0))
    sim.step()
    sim.check_finite()
    q = sim.states[0].physics.body_q.numpy()[base].astype(np.float64)
    qd = sim.states[0].physics.body_qd.numpy()[base].astype(np.float64)
    v_sys = system_velocity(sim)
    act = sim.states[0].actuators
    power = act.rotor_power.numpy().sum(axis=1) + act.wheel_power.numpy().sum(axis=1)
    applied_prev = pwm0.copy()
    drive_rng = np.random.default_rng(config.seed + 2)  # its own stream: the hop cases' draws stay as they were
    drive_pwm, speed_target, wheel_ref = np.full(n, np.mean(DRIVE_PWM)), np.zeros(n), np.zeros(n)
    period = max(int(round(DRIVE_PERIOD_S / dt)), 1)
    box = _box_corners(sim)
    wheel_radius = float(robot.wheel_radius[0])
    wheels = sim.index.wheel_body.numpy()
    clearance, slip = np.full(n, np.inf), np.zeros(n)
    for k in range(steps):
        R = np.array([frames.quat_to_matrix(x) for x in q[:, 3:]])
        if k and k % 20 == 0:
            z_ref = rest + rng.uniform(low, high)
        change = rng.random(n) < 0.3
        dither = np.where(change, rng.choice([-25.0, 25.0], n), dither)
        err = z_ref - q[:, 2]
        integral = np.clip(integral + err * dt, -0.5, 0.5)
        collective = hover + 400.0 * err - 150.0 * qd[:, 2] + 300.0 * integral + dither
        pwm = np.tile(neutral, (n, 1))
        pwm[:, 0:2] = np.clip(np.round(collective), 1000, 2000)[:, None]
        if np.any(roll_dither > 0):
            flip = rng.random(n) < 0.3
            differential = np.where(flip, rng.choice([-1.0, 1.0], n) * roll_dither, differential)
            roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
            roll_rate = np.einsum("nji,nj->ni", R, qd[:, 3:])[:, 0]
            u = np.where(roll_dither > 0, differential - ROLL_KP * roll - ROLL_KD * roll_rate, 0.0)
            pwm[:, 0] = np.clip(np.round(collective + u), 1000, 2000)
            pwm[:, 1] = np.clip(np.round(collective - u), 1000, 2000)
        if drive.any():
            if (k - hold) % period == 0 and k >= hold:
                drive_pwm = drive_rng.uniform(*DRIVE_PWM, n)
                speed_target = drive_rng.uniform(speed_low, speed_high) * speed_sign
            if k >= hold and k % 2 == 0:
                wheel_ref = wheel_ref + np.clip(speed_target - wheel_ref, -drive_ramp, drive_ramp)
            pitch = np.arctan2(R[:, 0, 2], R[:, 2, 2])
            pitch_rate = np.einsum("nji,nj->ni", R, qd[:, 3:])[:, 1]
            tilt = np.clip(-PITCH_KP * pitch - PITCH_KD * pitch_rate, -PITCH_TILT_LIMIT, PITCH_TILT_LIMIT)
            command = np.zeros((n, 6))
            command[:, 2:4], command[:, 4:6] = wheel_ref[:, None], tilt[:, None]
            driven = np.array([channels.to_pwm(c) for c in command])
            driven[:, 0:2] = np.round(drive_pwm)[:, None]
            pwm = np.where(drive[:, None], driven, pwm)
        if k < hold:
            pwm, integral = pwm0.copy(), np.zeros(n)
        volt = np.array([bat.operating_point(float(p))[0] for bat, p in zip(batteries, power, strict=True)])
        sf = np.einsum("nji,nj->ni", R, (v_sys - v_prev) / dt + np.array([0.0, 0.0, GRAVITY]))
        omega_body = np.einsum("nji,nj->ni", R, qd[:, 3:])
        for key, value in (("pwm", pwm), ("pos", q[:, :3]), ("quat", q[:, 3:]), ("vel", qd[:, :3]),
                           ("omega", omega_body), ("sf", sf), ("power", power.copy()), ("volt", volt)):  # fmt: skip
            log[key].append(np.array(value, dtype=np.float64))
        applied = np.where((delay > 0)[:, None], applied_prev, pwm)
        applied_prev = pwm
        sim.params.supply_voltage.assign(np.where(voltage_world, volt, v_ref).astype(np.float32))
        sim.set_command(command_of(applied))
        v_prev = v_sys
        sim.step()
        sim.check_finite()
        q = sim.states[0].physics.body_q.numpy()[base].astype(np.float64)
        qd = sim.states[0].physics.body_qd.numpy()[base].astype(np.float64)
        v_sys = system_velocity(sim)
        if drive.any():  # the box's lowest corner [m] above z = 0 and the wheels' slip speed [m/s]
            body_qd = sim.states[0].physics.body_qd.numpy()
            R_end = np.array([frames.quat_to_matrix(x) for x in q[:, 3:]])
            corners = q[:, None, :3] + np.einsum("nij,cj->nci", R_end, box)
            clearance = np.minimum(clearance, corners[:, :, 2].min(axis=1))
            forward = np.einsum("ni,ni->n", R_end[:, :, 0], qd[:, :3])
            for j in range(2):
                rolling = np.einsum("ni,ni->n", R_end[:, :, 1], body_qd[wheels[:, j], 3:]) * wheel_radius
                slip = np.maximum(slip, np.abs(forward - rolling))
        act = sim.states[0].actuators
        power = act.rotor_power.numpy().sum(axis=1) + act.wheel_power.numpy().sum(axis=1)
    arrays = {k: np.stack(v, axis=1) for k, v in log.items()}  # (n_worlds, steps, ...)
    out = {}
    t = np.arange(steps) * dt
    for c, name in enumerate(names):
        worlds = np.flatnonzero(case_of == c)

        def cat(key: str, worlds: np.ndarray = worlds) -> np.ndarray:
            return np.concatenate([arrays[key][w] for w in worlds])

        pwm = cat("pwm")
        out[name] = Flight(
            time=np.concatenate([t + j * (config.duration_s + 1.0) for j in range(len(worlds))]),
            command=command_of(pwm), position=cat("pos"), quaternion=cat("quat"), velocity=cat("vel"),
            angular_velocity=cat("omega"), specific_force=cat("sf"), voltage=cat("volt"),
            power=cat("power"), segment=np.repeat(np.arange(len(worlds)), steps), source=f"truth:{name}", pwm=pwm,
            diagnostics={"min_box_clearance": float(clearance[worlds].min()), "max_slip": float(slip[worlds].max())}
            if drive[worlds].any() else {},
        )  # fmt: skip
    return out


def _box_corners(sim: Simulator) -> np.ndarray:
    """(8 * boxes, 3) [m] the corners of world 0's base-body box colliders in the base frame."""
    model = sim.model
    base = int(sim.index.base_body.numpy()[0])
    body, kind = model.shape_body.numpy(), model.shape_type.numpy()
    scale, xform = model.shape_scale.numpy().astype(np.float64), model.shape_transform.numpy().astype(np.float64)
    out = []
    for i in np.flatnonzero((body == base) & (kind == int(newton.GeoType.BOX))):
        R = frames.quat_to_matrix(xform[i, 3:])
        for signs in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3):
            out.append(xform[i, :3] + R @ (signs * scale[i]))
    if not out:
        raise ValueError("truth drive flights: the asset's base has no box collider to measure the clearance of")
    return np.array(out)


def _noisy(flight: Flight, noise: SensorNoise, rng: np.random.Generator) -> dict[str, np.ndarray]:
    n = len(flight)

    def g(shape, sigma):
        return rng.normal(0.0, sigma, shape)

    current = flight.power / flight.voltage
    return {
        "pos": flight.position + g((n, 3), noise.position), "vel": flight.velocity + g((n, 3), noise.velocity),
        "euler": np.array([frames.ned_euler_from_sim_quat(q) for q in flight.quaternion]) + g((n, 3), noise.attitude),
        "omega": flight.angular_velocity + g((n, 3), noise.rate), "sf": flight.specific_force + g((n, 3), noise.accel),
        "volt": flight.voltage + g(n, noise.voltage), "curr": current + g(n, noise.current),
    }  # fmt: skip


def _logged(flight: Flight, config: TruthConfig) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The noisy samples every log of ``flight`` records (the same draw for each format), and the rows that
    carry a battery sample (at ``config.battery_rate_hz``)."""
    s = _noisy(flight, config.noise, np.random.default_rng(config.seed + 1))
    every = max(int(round(1.0 / (config.battery_rate_hz * np.median(np.diff(flight.time))))), 1)
    return s, (np.arange(len(flight)) % every) == 0


def write_logs(flight: Flight, stem: Path, config: TruthConfig = TruthConfig()) -> dict[str, Path]:
    """Write ``flight`` with sensor noise as ``stem``.tlog and ``stem``.bin; returns both paths."""
    s, battery_row = _logged(flight, config)
    pwm = np.asarray(flight.pwm)
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    # tlog: one MAVLink 2 stream from system 1, receive stamps = the sample time on a fixed epoch.
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tlog = TlogWriter(stem.with_suffix(".tlog"), clock=None)
    ned, ned_v, frd, acc = frames.flip(s["pos"]), frames.flip(s["vel"]), frames.flip(s["omega"]), frames.flip(s["sf"])
    last_heartbeat = -np.inf
    for k, t in enumerate(flight.time):
        t_us, t_ms = int(round(t * 1e6)), int(round(t * 1e3))
        msgs = []
        if t - last_heartbeat >= 1.0:
            msgs.append(
                mav.heartbeat_encode(
                    mavlink.MAV_TYPE_GROUND_ROVER,
                    mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                )
            )
            last_heartbeat = t
        msgs.append(mav.attitude_encode(t_ms, *map(float, s["euler"][k]), *map(float, frd[k])))
        msgs.append(mav.local_position_ned_encode(t_ms, *map(float, ned[k]), *map(float, ned_v[k])))
        a = np.clip(np.rint(acc[k] / 9.80665 * 1000.0), -32767, 32767).astype(int)  # [mG]
        gy = np.clip(np.rint(frd[k] * 1000.0), -32767, 32767).astype(int)  # [mrad/s]
        msgs.append(mav.scaled_imu_encode(t_ms, *map(int, a), *map(int, gy), 0, 0, 0, 0))
        outputs = [int(v) for v in pwm[k]] + [0] * 10
        msgs.append(mav.servo_output_raw_encode(t_us & 0xFFFFFFFF, 0, *outputs))
        if battery_row[k]:
            cells = [int(np.clip(round(s["volt"][k] * 1000), 0, 65534))] + [65535] * 9
            msgs.append(mav.battery_status_encode(0, 0, 0, 32767, cells, int(round(s["curr"][k] * 100)), -1, -1, -1))
        for m in msgs:
            tlog.write(m.pack(mav), epoch_us=EPOCH_US + t_us)
    tlog.close()
    # bin: the same samples as DataFlash messages named as ArduPilot's (ATT, IMU, XKF1, RCOU, BAT), SI units.
    nan = np.where(battery_row, 1.0, np.nan)
    columns = {
        "ATT.Roll": s["euler"][:, 0], "ATT.Pitch": s["euler"][:, 1], "ATT.Yaw": s["euler"][:, 2],
        "IMU.GyrX": frd[:, 0], "IMU.GyrY": frd[:, 1], "IMU.GyrZ": frd[:, 2],
        "IMU.AccX": acc[:, 0], "IMU.AccY": acc[:, 1], "IMU.AccZ": acc[:, 2],
        "XKF1.PN": ned[:, 0], "XKF1.PE": ned[:, 1], "XKF1.PD": ned[:, 2],
        "XKF1.VN": ned_v[:, 0], "XKF1.VE": ned_v[:, 1], "XKF1.VD": ned_v[:, 2],
        **{f"RCOU.C{i + 1}": pwm[:, i] for i in range(6)},
        "BAT.Volt": s["volt"] * nan, "BAT.Curr": s["curr"] * nan,
    }  # fmt: skip
    units = {**{f"ATT.{f}": "rad" for f in ("Roll", "Pitch", "Yaw")}, **{f"IMU.Gyr{a}": "rad/s" for a in "XYZ"},
             **{f"IMU.Acc{a}": "m/s/s" for a in "XYZ"}, **{f"XKF1.P{a}": "m" for a in "NED"},
             **{f"XKF1.V{a}": "m/s" for a in "NED"}, **{f"RCOU.C{i}": "us" for i in range(1, 7)},
             "BAT.Volt": "V", "BAT.Curr": "A"}  # fmt: skip
    write_flight(stem.with_suffix(".bin"), columns, flight.time, units)
    return {"tlog": stem.with_suffix(".tlog"), "bin": stem.with_suffix(".bin")}


ARDUPILOT_FIRMWARE = "ArduRover V4.6.0 (dbee truth)"


def write_ardupilot_log(
    flight: Flight,
    path: Path,
    config: TruthConfig = TruthConfig(),
    parameters: dict[str, float] | None = None,
    firmware: str = ARDUPILOT_FIRMWARE,
) -> Path:
    """Write ``flight`` as ArduPilot 4.x writes a DataFlash log: the firmware string (MSG) and every parameter
    (PARM) first, then instanced messages as on a board with two IMUs and two EKF3 cores: IMU (instance column
    I), XKF1 (core C) and BAT (Inst) marked as instances by their FMTU, so readers see ``IMU[0]``, ``IMU[1]``,
    ``XKF1[0]``, ``XKF1[1]`` and ``BAT[0]``. Instance 0 holds the samples :func:`write_logs` writes (the same
    noise draw), instance 1 a second sensor's (its own noise). Units as ArduPilot logs them: attitude in deg,
    gyro rad/s, acceleration m/s/s, position m, velocity m/s, outputs µs, volts, amps. ``parameters``
    default: the numeric ones docs/deploy.md asks for (:func:`dbee.deploy.ardupilot.parameter_values`)."""
    s, battery_row = _logged(flight, config)
    second = _noisy(flight, config.noise, np.random.default_rng(config.seed + 2))
    parameters = parameter_values() if parameters is None else parameters
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    time_us = np.round(flight.time * 1e6).astype(np.uint64)
    pwm = np.asarray(flight.pwm).astype(np.int64)
    inst = ("s", "instance")
    deg = np.degrees
    with DataFlashWriter(path) as log:
        log.define("MSG", "QZ", ("TimeUS", "Message"), ("s", ""), (1e-6, None))
        log.define("PARM", "QNf", ("TimeUS", "Name", "Value"), ("s", "", ""), (1e-6, None, None))
        log.define("ATT", "Qfff", ("TimeUS", "Roll", "Pitch", "Yaw"), ("s", "deg", "deg", "degheading"),
                   (1e-6, None, None, None))  # fmt: skip
        imu = ("TimeUS", "I", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ")
        log.define("IMU", "QBffffff", imu, (*inst, *["rad/s"] * 3, *["m/s/s"] * 3), (1e-6, *[None] * 7))
        ekf = ("TimeUS", "C", "VN", "VE", "VD", "PN", "PE", "PD")
        log.define("XKF1", "QBffffff", ekf, (*inst, *["m/s"] * 3, *["m"] * 3), (1e-6, *[None] * 7))
        rcou = ("TimeUS", *[f"C{i}" for i in range(1, 7)])
        log.define("RCOU", "QHHHHHH", rcou, ("s", *["us"] * 6), (1e-6, *[None] * 6))
        log.define("BAT", "QBff", ("TimeUS", "Inst", "Volt", "Curr"), (*inst, "V", "A"), (1e-6, None, None, None))
        log.write("MSG", (0, firmware))
        for name, value in parameters.items():
            log.write("PARM", (0, name, float(value)))
        for k, t in enumerate(time_us.tolist()):
            log.write("ATT", (t, *deg(s["euler"][k])))
            for i, x in enumerate((s, second)):
                frd, acc = frames.flip(x["omega"][k]), frames.flip(x["sf"][k])
                log.write("IMU", (t, i, *frd, *acc))
                log.write("XKF1", (t, i, *frames.flip(x["vel"][k]), *frames.flip(x["pos"][k])))
            log.write("RCOU", (t, *pwm[k]))
            if battery_row[k]:
                log.write("BAT", (t, 0, s["volt"][k], s["curr"][k]))
    return path


def make_logs(
    out: Path,
    cases: dict[str, TruthCase] | None = None,
    config: TruthConfig = TruthConfig(),
    ardupilot: bool = False,
) -> dict:
    """Simulate ``cases`` (default :data:`CASES`; :data:`EFFECT_CASES` holds the others) and write each as
    ``out``/<case>.tlog and .bin (and, with ``ardupilot``, <case>_ardupilot.bin: :func:`write_ardupilot_log`).
    Returns {case: {"tlog": path, "bin": path, ["ardupilot": path,] "truth": TruthCase, "diagnostics": dict}}
    (diagnostics: of the drive flights, "min_box_clearance" [m] and "max_slip" [m/s], see :class:`Flight`)."""
    cases = dict(CASES if cases is None else cases)
    flights = simulate_truth(cases, config)
    logs = {}
    for name, f in flights.items():
        logs[name] = {**write_logs(f, Path(out) / name, config), "truth": cases[name], "diagnostics": f.diagnostics}
        if ardupilot:
            logs[name]["ardupilot"] = write_ardupilot_log(f, Path(out) / f"{name}_ardupilot.bin", config)
    return logs
