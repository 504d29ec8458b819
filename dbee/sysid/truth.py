"""Simulated flight logs with an undeclared effect: the "truth" the identification is tested against.

A truth case is the declared simulator plus at most one effect the declared model (the shipped asset) lacks:

- ``null``: none (the declared model exactly);
- ``supply_voltage``: thrust and power at a fixed PWM follow the battery voltage as (V/V_ref)^a, with the
  exponents identified on the real bench data (docs/results.md: a = 1.603 thrust, 2.275 power), and a pack
  whose open-circuit voltage differs per flight (10.6-12.4 V: a 3S LiPo from nearly empty to full) behind a
  20 mOhm internal resistance (:class:`dbee.deploy.vehicle_backend.Battery`), so the voltage also sags with load;
- ``command_delay``: the autopilot writes its outputs one control period late (20 ms on top of the declared
  5 ms ESC delay), done by applying the previous period's logged command;
- ``ground_effect``: the rotor kernel's Cheeseman-Bennett term (dbee.kernels.rotor) with R = the propeller
  radius (0.0635 m, 5 in), hub heights measured from the flat ground plane at z = 0 (the truth flights fly
  over flat ground; the kernel also measures them on a terrain mesh); these flights stay low (0.03-0.2 m
  above resting height, hubs ~0.1-0.3 m up) where the effect is +0.3 to +3 % of thrust;
- ``rotor_lag``: the rotors' first-order lag is 0.08 s instead of the declared 0.03 s (a heavier propeller
  or a slower ESC). The time constant is per rotor (ActuatorParams.rotor_time_constant, shape (2,)), not per
  world, so cases with their own time constant fly in their own Simulator (:func:`simulate_truth` groups
  cases by it); the other cases keep sharing one.

Every case flies the same kind of flight: vertical hops under a PD + integral height controller with random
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

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbee.deploy import frames
from dbee.deploy.channels import PassthroughMap
from dbee.deploy.link import TlogWriter, mavlink
from dbee.deploy.vehicle_backend import Battery
from dbee.sim import DEFAULT_ASSET, SimConfig, Simulator
from dbee.sysid.dataflash import write_flight
from dbee.sysid.replay import GRAVITY, MAX_PHYSICS_DT, Flight, system_velocity

BENCH_THRUST_EXPONENT = 1.603  # [-] docs/results.md, bench identification (2S vs 3S packs)
BENCH_POWER_EXPONENT = 2.275  # [-] same source
EPOCH_US = 1_765_000_000_000_000  # [µs] a fixed Unix time for the tlog's receive stamps (reproducible files)


@dataclass(frozen=True)
class TruthCase:
    """One undeclared effect (or none): ``name`` is what identification should report ("" for null)."""

    name: str
    thrust_exponent: float = 0.0  # [-] truth thrust ∝ (V/V_ref)^a; 0: no voltage dependence
    power_exponent: float = 0.0  # [-]
    delay_periods: int = 0  # whole control periods by which the outputs act late
    open_circuit_voltage: tuple[float, float] = (10.6, 12.4)  # [V] range of the pack per flight
    ground_effect_radius: float = 0.0  # [m] Cheeseman-Bennett rotor radius of the truth; 0: no ground effect
    time_constant: float | None = None  # [s] truth rotor lag; None: the asset's (declared) value
    heights: tuple[float, float] = (0.15, 0.5)  # [m] range of the height steps above resting height
    airborne_start: float = 0.3  # [m] odd flights' start height above resting height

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
# Cases for library effects beyond the first three, simulated apart (tests/dbee/sysid/test_truth_effects.py).
EFFECT_CASES = {
    "ground_effect": TruthCase(
        "ground_effect", ground_effect_radius=PROPELLER_RADIUS, heights=(0.03, 0.2), airborne_start=0.08
    ),  # fmt: skip
    "rotor_lag": TruthCase("rotor_lag", time_constant=TRUE_TIME_CONSTANT),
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
    groups: dict[float | None, dict[str, TruthCase]] = {}
    for name, case in cases.items():
        groups.setdefault(case.time_constant, {})[name] = case
    out: dict[str, Flight] = {}
    for group in groups.values():
        out.update(_simulate_group(group, config))
    return {name: out[name] for name in cases}


def _simulate_group(cases: dict[str, TruthCase], config: TruthConfig) -> dict[str, Flight]:
    """:func:`simulate_truth` for cases sharing one rotor time constant: one simulator, one world per flight."""
    names = list(cases)
    per = config.flights
    n = len(names) * per
    sim = Simulator(SimConfig(asset=Path(config.asset), world_count=n, device=config.device,
                              physics_dt=config.physics_dt))  # fmt: skip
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
    case_of = np.repeat(np.arange(len(names)), per)
    voltage_world = np.array([cases[names[c]].thrust_exponent != 0 or cases[names[c]].power_exponent != 0
                              for c in case_of])  # fmt: skip
    delay = np.array([cases[names[c]].delay_periods for c in case_of])
    v_oc = np.array([rng.uniform(*cases[names[c]].open_circuit_voltage) for c in case_of])
    radius = np.array([cases[names[c]].ground_effect_radius for c in case_of])
    sim.params.ground_effect_radius.assign(np.repeat(radius[:, None], 2, axis=1).astype(np.float32))
    low = np.array([cases[names[c]].heights[0] for c in case_of])
    high = np.array([cases[names[c]].heights[1] for c in case_of])
    lift = np.array([cases[names[c]].airborne_start for c in case_of])
    v_ref = float(robot.reference_voltage[0])
    base = sim.index.base_body.numpy()
    rest = float(sim.model.joint_q.numpy()[sim.index.free_q_start[0] + 2])
    airborne = (np.arange(n) % 2) == 1
    start = np.zeros((n, 3))
    start[:, 2] = rest + np.where(airborne, lift, 0.0)
    hover = robot.hover_pwm()
    neutral = channels.neutral_pwm().astype(np.float64)

    def command_of(pwm: np.ndarray) -> np.ndarray:
        return np.array([channels.to_command(p) for p in pwm])

    pwm0 = np.tile(neutral, (n, 1))
    pwm0[:, 0:2] = np.where(airborne, round(hover), round(hover - 40.0))[:, None]
    sim.reset(base_position=start, command=command_of(pwm0))
    steps = int(round(config.duration_s / dt))
    hold = int(round(config.hold_s / dt))
    log = {k: [] for k in ("pwm", "pos", "quat", "vel", "omega", "sf", "power", "volt")}
    z_ref = start[:, 2] + np.where(airborne, 0.0, np.minimum(0.25, high))
    integral = np.zeros(n)
    dither = np.zeros(n)
    q = sim.states[0].physics.body_q.numpy()[base].astype(np.float64)
    qd = sim.states[0].physics.body_qd.numpy()[base].astype(np.float64)
    v_sys = system_velocity(sim)
    v_prev = v_sys.copy()
    power = np.zeros(n)
    applied_prev = pwm0.copy()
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
        if k < hold:
            pwm, integral = pwm0.copy(), np.zeros(n)
        battery = [Battery(open_circuit_voltage=float(v)) for v in v_oc]
        volt = np.array([bat.operating_point(float(p))[0] for bat, p in zip(battery, power, strict=True)])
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
        )  # fmt: skip
    return out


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


def write_logs(flight: Flight, stem: Path, config: TruthConfig = TruthConfig()) -> dict[str, Path]:
    """Write ``flight`` with sensor noise as ``stem``.tlog and ``stem``.bin; returns both paths."""
    rng = np.random.default_rng(config.seed + 1)
    s = _noisy(flight, config.noise, rng)
    pwm = np.asarray(flight.pwm)
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    every = max(int(round(1.0 / (config.battery_rate_hz * np.median(np.diff(flight.time))))), 1)
    battery_row = (np.arange(len(flight)) % every) == 0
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


def make_logs(out: Path, cases: dict[str, TruthCase] | None = None, config: TruthConfig = TruthConfig()) -> dict:
    """Simulate ``cases`` (default :data:`CASES`; :data:`EFFECT_CASES` holds the others) and write each as
    ``out``/<case>.tlog and .bin.
    Returns {case: {"tlog": path, "bin": path, "truth": TruthCase}}."""
    cases = dict(CASES if cases is None else cases)
    flights = simulate_truth(cases, config)
    return {name: {**write_logs(f, Path(out) / name, config), "truth": cases[name]} for name, f in flights.items()}
