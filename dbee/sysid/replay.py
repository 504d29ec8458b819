"""Replay flight logs through the simulator: one-step residuals, multi-step (free simulation) error, regimes.

A flight log (.tlog / .bin) is read into a :class:`Flight`: the logged command (RC outputs -> simulator
command through :class:`dbee.deploy.channels.PassthroughMap`), the measured state (position, attitude,
velocity, body rates, accelerometer specific force) and the battery (voltage, current) on one clock.

Two predictions, both by the simulator (:class:`dbee.sim.Simulator`, worlds in parallel):

- **one-step**: every row k is a world, reset to the row's *measured* state with the actuator state the
  declared model reaches under the logged command history (rotor speeds by the rotor kernel's own lag and
  delay law, run on the host in float64), then stepped one control period with command k. Outputs per row:
  the predicted body-z specific force of the robot's centre of mass times its mass ("thrust" [N]: the force
  the rotors put along the body z axis while airborne) and the electrical power [W]; measured counterparts
  are the accelerometer sample and V*I at t_{k+1} (the sample that covers the period k -> k+1). The
  accelerometer is taken as measuring the centre of mass's specific force: a log holds no tilt-joint or
  wheel states to initialise the arms' motion relative to the base with, so a base-body prediction would
  carry that unlogged internal motion as error.
- **multi-step**: windows of ``horizon_s`` [s] are worlds, each started from the measured state at its first
  row and run free on the logged commands; error = RMS over the window of the height [m] and vertical
  velocity [m/s] against the log.

Rows are labelled by regime: "ground" (wheels within ``ground_clearance`` of their resting height), "climbing"
(airborne, vertical speed above ``climb_speed``) or "airborne". Force identification uses airborne rows only:
on the ground the contact force, which nothing in a log measures, carries the weight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import newton
import numpy as np

from dbee.deploy import frames
from dbee.deploy.channels import PassthroughMap
from dbee.sim import DEFAULT_ASSET, ROTOR, SimConfig, Simulator
from dbee.sysid.effects import CommandDelay, Effect, GroundEffect, RotorLag, SupplyVoltage
from dbee.sysid.identify import Dataset, Identification, identify, rmse
from dbee.sysid.logs import LogError, LogSeries, align, read_log

GRAVITY = 9.81  # [m/s^2] the simulator's (SimConfig.gravity)
REGIMES = ("ground", "climbing", "airborne")


class ReplayError(ValueError):
    """A log lacks what replay needs, or a replay setting is unusable."""


@dataclass(frozen=True)
class ReplayConfig:
    """How flights are replayed; the simulator settings must be those the model is meant to be run at."""

    asset: Path = DEFAULT_ASSET
    device: str = "cpu"
    physics_dt: float = 1.0e-3  # [s] SimConfig's default; 5e-3 is the CPU-fast setting the tests use
    world_count: int = 64  # worlds per batch (rows or windows beyond it run in further batches)
    horizon_s: float = 0.4  # [s] multi-step window
    segment_s: float = 2.0  # [s] longest segment: longer contiguous runs are split (held-out groups)
    ground_clearance: float = 0.01  # [m] above resting height still counts as on the ground
    climb_speed: float = 0.1  # [m/s] vertical speed above which an airborne row is "climbing"
    bootstrap: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        if self.world_count < 1:
            raise ReplayError(f"ReplayConfig.world_count = {self.world_count}: need at least 1")
        if not self.horizon_s > 0 or not self.segment_s > 0:
            raise ReplayError("ReplayConfig.horizon_s and segment_s must be > 0 s")


@dataclass(frozen=True)
class Flight:
    """A flight on one clock; n rows, simulator frames (z up, body FLU), SI units.

    ``command`` (n, 6) is held over [t_k, t_{k+1}); ``specific_force`` (n, 3) [m/s^2] body frame, the sample
    covering the period that ends at t_k; ``voltage`` [V] and ``power`` [W] (n,) are NaN where the log has no
    sample at the row; ``segment`` (n,) int labels contiguous runs.
    """

    time: np.ndarray
    command: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    specific_force: np.ndarray
    voltage: np.ndarray
    power: np.ndarray
    segment: np.ndarray
    source: str = ""
    skipped: list[str] = field(default_factory=list)
    pwm: np.ndarray | None = None  # (n, 6) [µs] the RC outputs as logged, where known
    run: np.ndarray | None = None  # (n,) contiguous runs (actuator states carry over); None: = segment

    @property
    def runs(self) -> np.ndarray:
        return self.segment if self.run is None else self.run

    def __len__(self) -> int:
        return len(self.time)


# -------------------------------------------------------------------------------------------------------
# reading

# (table name, tlog "MSG.field", DataFlash "MSG.Field"): what a flight needs from each log type.
_TLOG = {
    "roll": "ATTITUDE.roll", "pitch": "ATTITUDE.pitch", "yaw": "ATTITUDE.yaw",
    "p": "ATTITUDE.rollspeed", "q": "ATTITUDE.pitchspeed", "r": "ATTITUDE.yawspeed",
    "pn": "LOCAL_POSITION_NED.x", "pe": "LOCAL_POSITION_NED.y", "pd": "LOCAL_POSITION_NED.z",
    "vn": "LOCAL_POSITION_NED.vx", "ve": "LOCAL_POSITION_NED.vy", "vd": "LOCAL_POSITION_NED.vz",
    "ax": "SCALED_IMU.xacc", "ay": "SCALED_IMU.yacc", "az": "SCALED_IMU.zacc",
    **{f"out{i}": f"SERVO_OUTPUT_RAW.servo{i}_raw" for i in range(1, 7)},
    "volt": "BATTERY_STATUS.voltages_0", "curr": "BATTERY_STATUS.current_battery",
}  # fmt: skip
_BIN = {
    "roll": "ATT.Roll", "pitch": "ATT.Pitch", "yaw": "ATT.Yaw",
    "p": "IMU.GyrX", "q": "IMU.GyrY", "r": "IMU.GyrZ",
    "pn": "XKF1.PN", "pe": "XKF1.PE", "pd": "XKF1.PD", "vn": "XKF1.VN", "ve": "XKF1.VE", "vd": "XKF1.VD",
    "ax": "IMU.AccX", "ay": "IMU.AccY", "az": "IMU.AccZ",
    **{f"out{i}": f"RCOU.C{i}" for i in range(1, 7)},
    "volt": "BAT.Volt", "curr": "BAT.Curr",
}  # fmt: skip
_REFERENCE = {".tlog": "SERVO_OUTPUT_RAW", ".bin": "RCOU"}
_BATTERY = {".tlog": "BATTERY_STATUS", ".bin": "BAT"}


def read_flight(path: str | Path, channels: PassthroughMap | None = None, segment_gap_s: float = 0.1) -> Flight:
    """Read a .tlog or .bin flight (as :mod:`dbee.sysid.truth` or an ArduPilot with DoubleBee's outputs writes
    it) into a :class:`Flight` on the RC-output clock. Rows where any state or command column is missing
    (NaN: a gap, a corrupt stretch) are dropped and split the flight into segments, as are clock gaps longer
    than ``segment_gap_s`` [s]; what was dropped is listed in ``skipped``. Raises :class:`ReplayError` naming
    the missing messages when the log cannot drive a replay at all."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _REFERENCE:
        raise ReplayError(f"{path}: replay reads .tlog or .bin flight logs, not {path.suffix!r}")
    log: LogSeries = read_log(path)
    spec = _TLOG if suffix == ".tlog" else _BIN
    needed = sorted({s.rpartition(".")[0] for k, s in spec.items() if k not in ("volt", "curr")})
    missing = [m for m in needed if m not in log.messages]
    if missing:
        raise ReplayError(
            f"{path}: no {missing} in the log (it has {sorted(log)[:20]}); replay needs attitude, position/velocity, "
            "accelerometer and the RC outputs driving the rotors, servos and wheels"
        )
    reference = _REFERENCE[suffix]
    wanted = {k: s for k, s in spec.items() if s.rpartition(".")[0] in log.messages}
    table = align(log, wanted, reference=reference)
    skipped = list(table.skipped)
    t = table.time - table.time[0]
    c = table.columns
    state_keys = [k for k in spec if k not in ("volt", "curr")]
    ok = np.all(np.isfinite(np.stack([c[k] for k in state_keys])), axis=0)
    if not ok.any():
        raise ReplayError(f"{path}: no row has every state and command column; skipped: {skipped[:5]}")
    if (~ok).sum():
        skipped.append(f"replay: {(~ok).sum()} of {len(ok)} row(s) dropped, a state or command column missing")
    rows = np.flatnonzero(ok)
    channels = channels if channels is not None else PassthroughMap()
    pwm = np.stack([c[f"out{i}"][rows] for i in range(1, 7)], axis=1)
    command = np.array([channels.to_command(p) for p in pwm])
    quat = np.array([frames.sim_quat_from_ned_euler(a, b, y) for a, b, y in zip(
        c["roll"][rows], c["pitch"][rows], c["yaw"][rows], strict=True)])  # fmt: skip
    ned = np.stack([c[k][rows] for k in ("pn", "pe", "pd")], axis=1)
    ned_v = np.stack([c[k][rows] for k in ("vn", "ve", "vd")], axis=1)
    frd = np.stack([c[k][rows] for k in ("p", "q", "r")], axis=1)
    acc = np.stack([c[k][rows] for k in ("ax", "ay", "az")], axis=1)
    voltage, power = np.full(len(rows), np.nan), np.full(len(rows), np.nan)
    battery = _BATTERY[suffix]
    if "volt" in wanted and "curr" in wanted:
        sampled = log.messages[battery].time
        near = np.abs(table.time[rows, None] - sampled[None, :]).min(axis=1) < 1e-3 if len(sampled) else None
        voltage = c["volt"][rows]
        if near is not None:
            power = np.where(near, c["volt"][rows] * c["curr"][rows], np.nan)  # only at real samples: none invented
    else:
        skipped.append(f"replay: no {battery} voltage/current; the power output is not available")
    time = t[rows]
    breaks = np.ones(len(rows), dtype=bool)
    breaks[1:] = (np.diff(rows) != 1) | (np.diff(time) > segment_gap_s)
    return Flight(
        time=time, command=command, position=frames.flip(ned), quaternion=quat, velocity=frames.flip(ned_v),
        angular_velocity=frames.flip(frd), specific_force=frames.flip(acc),
        voltage=voltage, power=power, segment=np.cumsum(breaks) - 1, source=str(path), skipped=skipped, pwm=pwm,
    )  # fmt: skip


def split_segments(flight: Flight, segment_s: float) -> Flight:
    """Relabel segments so that none is longer than ``segment_s`` [s] (the held-out and bootstrap unit)."""
    labels = np.empty(len(flight), dtype=np.int64)
    label = -1
    start = -math.inf
    for i in range(len(flight)):
        if i == 0 or flight.segment[i] != flight.segment[i - 1] or flight.time[i] - start >= segment_s - 1e-9:
            label += 1
            start = flight.time[i]
        labels[i] = label
    return replace(flight, segment=labels, run=flight.runs)


# -------------------------------------------------------------------------------------------------------
# the replay engine


class Replayer:
    """Holds one simulator of ``config.world_count`` worlds and replays flights through it."""

    def __init__(self, config: ReplayConfig = ReplayConfig()):
        self.config = config
        self.sim = Simulator(SimConfig(asset=Path(config.asset), world_count=config.world_count,
                                       device=config.device, physics_dt=config.physics_dt))  # fmt: skip
        self.robot = self.sim.robot
        model = self.sim.model
        self.base = self.sim.index.base_body.numpy()
        mass = model.body_mass.numpy()
        self.mass = float(mass.sum() / self.sim.world_count)  # [kg] the whole robot
        self.rest_height = float(model.joint_q.numpy()[self.sim.index.free_q_start[0] + 2])
        self.nominal = {
            "rotor_delay": self.sim.params.rotor_delay.numpy().copy(),
            "thrust_voltage_exponent": self.sim.params.thrust_voltage_exponent.numpy().copy(),
            "power_voltage_exponent": self.sim.params.power_voltage_exponent.numpy().copy(),
            "rotor_time_constant": self.sim.params.rotor_time_constant.numpy().copy(),
        }

    # --- model variants -------------------------------------------------------------------------------
    def set_model(
        self,
        extra_delay: float = 0.0,
        thrust_exponent: float | None = None,
        power_exponent: float | None = None,
        time_constant: float | None = None,
    ) -> tuple[int, float]:
        """Declared model plus effects as kernel terms; returns (whole control periods of delay done on the
        host, kernel delay [s]): a delay longer than one control period is the kernel's sub-period delay
        plus whole periods by which the command is shifted."""
        p, nom = self.sim.params, self.nominal
        total = float(nom["rotor_delay"][0]) + extra_delay
        shift = int(math.floor(total / self.sim.control_dt + 1e-9))
        kernel = total - shift * self.sim.control_dt
        p.rotor_delay.assign(np.full(2, kernel, np.float32))
        p.thrust_voltage_exponent.assign(np.full(2, nom["thrust_voltage_exponent"][0] if thrust_exponent is None
                                                 else thrust_exponent, np.float32))  # fmt: skip
        p.power_voltage_exponent.assign(np.full(2, nom["power_voltage_exponent"][0] if power_exponent is None
                                                else power_exponent, np.float32))  # fmt: skip
        p.rotor_time_constant.assign(np.full(2, nom["rotor_time_constant"][0] if time_constant is None
                                             else time_constant, np.float32))  # fmt: skip
        self._shift = shift
        return shift, kernel

    def applied_commands(self, flight: Flight) -> np.ndarray:
        """(n, 6) command in force per row after the host-side whole-period shift (held at a segment start)."""
        shift = getattr(self, "_shift", 0)
        out = flight.command.copy()
        if shift:
            index = np.arange(len(flight))
            runs = flight.runs
            first = np.array([np.flatnonzero(runs == s)[0] for s in runs])
            out = flight.command[np.maximum(index - shift, first)]
        return out

    def rotor_speeds(self, flight: Flight, command: np.ndarray) -> np.ndarray:
        """(n, 2) [rad/s] rotor speed at each row's start under the declared lag and delay (the rotor kernel's
        law per physics step, float64), each segment starting at steady state on its first command."""
        p = self.sim.params
        tau = p.rotor_time_constant.numpy().astype(np.float64)
        delay = p.rotor_delay.numpy().astype(np.float64)
        dt, steps = self.config.physics_dt, self.sim.decimation
        alpha = 1.0 - np.exp(-dt / tau)
        speed = np.zeros((len(flight), 2))
        target = np.abs(command[:, ROTOR : ROTOR + 2])
        current = target[0].copy()
        runs = flight.runs
        for k in range(len(flight)):
            if k == 0 or runs[k] != runs[k - 1]:
                current = target[k].copy()
                previous = target[k]
            speed[k] = current
            for i in range(steps):
                u = np.where(i * dt < delay, previous, target[k])
                current = current + alpha * (u - current)
            previous = target[k]
        return speed

    def _load(self, flight: Flight, rows: np.ndarray, command: np.ndarray, speed: np.ndarray, voltage: np.ndarray):
        """Reset the worlds to the measured state of ``rows`` (padded with the last row)."""
        sim, n = self.sim, self.sim.world_count
        pick = np.concatenate([rows, np.full(n - len(rows), rows[-1])])
        runs = flight.runs
        previous = np.array([command[max(r - 1, 0)] if r > 0 and runs[r - 1] == runs[r]
                             else command[r] for r in pick])  # fmt: skip
        sim.reset(base_position=flight.position[pick], base_velocity=flight.velocity[pick],
                  base_orientation=flight.quaternion[pick], command=command[pick])  # fmt: skip
        phys = sim.states[0].physics
        qd = phys.joint_qd.numpy()
        omega_world = np.einsum("nij,nj->ni", np.array([frames.quat_to_matrix(q) for q in flight.quaternion[pick]]),
                                flight.angular_velocity[pick])  # fmt: skip
        for i in range(3):
            qd[sim.index.free_qd_start + 3 + i] = omega_world[:, i]
        phys.joint_qd.assign(qd)
        newton.eval_fk(sim.model, phys.joint_q, phys.joint_qd, phys)
        sim.states[0].actuators.rotor_speed.assign(speed[pick].astype(np.float32))
        sim.previous_command.assign(previous.astype(np.float32))
        v = np.where(np.isfinite(voltage[pick]), voltage[pick], float(self.robot.reference_voltage[0]))
        sim.params.supply_voltage.assign(v.astype(np.float32))
        return pick

    def one_step(self, flight: Flight) -> dict[str, np.ndarray]:
        """Per row (n,): predicted "thrust" [N] (mass times body-z specific force over the next period), rotor
        "power" and "wheel_power" [W] at its end, and "rotor_height" [m] (mean hub height above z = 0)."""
        command = self.applied_commands(flight)
        speed = self.rotor_speeds(flight, command)
        voltage = _filled(flight.voltage, float(self.robot.reference_voltage[0]))
        n, sim = len(flight), self.sim
        thrust, power, height, wheel = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        arms = sim.index.arm_body.numpy()
        hub = np.asarray(self.robot.rotor_position, np.float64)
        for lo in range(0, n, sim.world_count):
            rows = np.arange(lo, min(lo + sim.world_count, n))
            self._load(flight, rows, command, speed, voltage)
            body_q = sim.states[0].physics.body_q.numpy()
            v0 = system_velocity(sim)
            hubs = [np.array([_transform(body_q[arms[w, k]], hub[k])[2] for k in range(2)]) for w in range(len(rows))]
            height[rows] = np.mean(hubs, axis=1)
            sim.set_command(command[np.concatenate([rows, np.full(sim.world_count - len(rows), rows[-1])])])
            sim.step()
            state = sim.states[0]
            v1 = system_velocity(sim, state)
            accel = (v1 - v0) / sim.control_dt + np.array([0.0, 0.0, GRAVITY])
            for j, r in enumerate(rows):
                R = frames.quat_to_matrix(flight.quaternion[r])
                thrust[r] = self.mass * (R.T @ accel[j])[2]
            act = state.actuators
            power[rows] = act.rotor_power.numpy().sum(axis=1)[: len(rows)]
            wheel[rows] = act.wheel_power.numpy().sum(axis=1)[: len(rows)]
        return {"thrust": thrust, "power": power, "wheel_power": wheel, "rotor_height": height}

    def windows(self, flight: Flight) -> list[np.ndarray]:
        """Row indices of each multi-step window: consecutive ``horizon_s`` blocks within each segment."""
        length = max(int(round(self.config.horizon_s / self.sim.control_dt)), 1)
        out = []
        for s in np.unique(flight.segment):
            rows = np.flatnonzero(flight.segment == s)
            for lo in range(0, len(rows) - length, length):
                out.append(rows[lo : lo + length + 1])
        return out

    def multi_step(self, flight: Flight) -> dict[str, np.ndarray]:
        """Free simulation over each window from its measured start: per window, RMS error of height [m]
        and vertical velocity [m/s] over its rows (after the start), and its first row."""
        command = self.applied_commands(flight)
        speed = self.rotor_speeds(flight, command)
        voltage = _filled(flight.voltage, float(self.robot.reference_voltage[0]))
        wins = self.windows(flight)
        sim = self.sim
        z_err, vz_err, first = np.full(len(wins), np.nan), np.full(len(wins), np.nan), np.zeros(len(wins), int)
        for lo in range(0, len(wins), sim.world_count):
            batch = wins[lo : lo + sim.world_count]
            starts = np.array([w[0] for w in batch])
            self._load(flight, starts, command, speed, voltage)
            length = len(batch[0]) - 1
            dz = np.zeros((length, len(batch)))
            dv = np.zeros((length, len(batch)))
            for step in range(length):
                rows = np.array([w[step] for w in batch])
                pad = np.full(sim.world_count - len(rows), rows[-1])
                sim.set_command(command[np.concatenate([rows, pad])])
                v = voltage[np.concatenate([rows, pad])]
                sim.params.supply_voltage.assign(v.astype(np.float32))
                sim.step()
                nxt = np.array([w[step + 1] for w in batch])
                q = sim.states[0].physics.body_q.numpy()[self.base][: len(batch)]
                qd = sim.states[0].physics.body_qd.numpy()[self.base][: len(batch)]
                dz[step] = flight.position[nxt, 2] - q[:, 2]
                dv[step] = flight.velocity[nxt, 2] - qd[:, 2]
            z_err[lo : lo + len(batch)] = np.sqrt(np.mean(dz**2, axis=0))
            vz_err[lo : lo + len(batch)] = np.sqrt(np.mean(dv**2, axis=0))
            first[lo : lo + len(batch)] = starts
        return {"height_rmse": z_err, "vertical_speed_rmse": vz_err, "first_row": first}

    def regimes(self, flight: Flight) -> np.ndarray:
        """(n,) regime label per row (see the module docstring)."""
        return label_regimes(flight, self.rest_height, self.config.ground_clearance, self.config.climb_speed)


def system_velocity(sim: Simulator, state=None) -> np.ndarray:
    """(world_count, 3) [m/s] velocity of each world's whole-robot centre of mass (mass-weighted body COM
    velocities; the worlds' bodies are contiguous equal blocks, as Simulator replicates them)."""
    state = state if state is not None else sim.states[0]
    mass = sim.model.body_mass.numpy().astype(np.float64)
    qd = state.physics.body_qd.numpy()[:, :3].astype(np.float64)
    n = sim.world_count
    per = len(mass) // n
    if per * n != len(mass):
        raise ReplayError(f"the model has {len(mass)} bodies, not {n} equal blocks; cannot sum per world")
    m = mass.reshape(n, per)
    return np.einsum("nb,nbi->ni", m, qd.reshape(n, per, 3)) / m.sum(axis=1)[:, None]


def label_regimes(flight: Flight, rest_height: float, clearance: float = 0.01, climb_speed: float = 0.1) -> np.ndarray:
    """ "ground" where the base is within ``clearance`` [m] of ``rest_height`` [m] (its height resting on the
    wheels on flat ground at z = 0), else "climbing" above ``climb_speed`` [m/s] upwards, else "airborne"."""
    z, vz = flight.position[:, 2], flight.velocity[:, 2]
    return np.where(z < rest_height + clearance, "ground", np.where(vz > climb_speed, "climbing", "airborne"))


def _filled(values: np.ndarray, default: float) -> np.ndarray:
    """Linear interpolation over NaNs (held at the ends); ``default`` if nothing is finite."""
    ok = np.isfinite(values)
    if not ok.any():
        return np.full(len(values), default)
    index = np.arange(len(values))
    return np.interp(index, index[ok], values[ok])


def _transform(body_q: np.ndarray, point: np.ndarray) -> np.ndarray:
    return np.asarray(body_q[:3], np.float64) + frames.quat_to_matrix(np.asarray(body_q[3:], np.float64)) @ point


# -------------------------------------------------------------------------------------------------------
# datasets and analysis


def thrust_library() -> list[Effect]:
    """Candidates on the thrust output: supply voltage, rotor lag, command delay, ground effect."""
    return [SupplyVoltage("thrust"), RotorLag("thrust"), CommandDelay("thrust"), GroundEffect("thrust")]


def power_library() -> list[Effect]:
    """Candidates on the power output (shaft power ∝ speed³: lag power law 3)."""
    return [SupplyVoltage("power"), RotorLag("power", power_law=3.0), CommandDelay("power")]


def datasets(flight: Flight, predicted: dict[str, np.ndarray], regimes: np.ndarray, reference_voltage: float,
             mass: float) -> dict[str, Dataset]:  # fmt: skip
    """Identification data: measured vs one-step predicted "thrust" [N] (airborne rows) and rotor "power" [W]
    (rows with a battery sample at t_{k+1}: V*I minus the declared wheel power, so that an effect on the
    rotors is not diluted by the wheel drives); the measurement of row k is the sample at k+1."""
    n = len(flight)
    nxt = np.arange(1, n)
    same = flight.segment[nxt] == flight.segment[nxt - 1]
    rows = nxt[same] - 1
    voltage = _filled(flight.voltage, reference_voltage)
    columns = {"time": flight.time, "voltage": voltage, "reference_voltage": np.full(n, reference_voltage),
               "rotor_height": predicted["rotor_height"]}  # fmt: skip
    out = {}
    wheel_next = np.append(predicted["wheel_power"][:-1], np.nan)  # declared wheel power at each row's end
    measured = {"thrust": mass * flight.specific_force[:, 2], "power": flight.power - np.roll(wheel_next, 1)}
    for output, unit, keep in (("thrust", "N", regimes != "ground"), ("power", "W", np.ones(n, bool))):
        m = measured[output][rows + 1]
        use = rows[keep[rows] & keep[rows + 1] & np.isfinite(m) & np.isfinite(predicted[output][rows])]
        if len(use) < 10:
            continue
        out[output] = Dataset(output, unit, measured[output][use + 1], predicted[output][use],
                              {k: v[use] for k, v in columns.items()}, flight.segment[use],
                              flight.segment[use])  # fmt: skip
    return out


@dataclass(frozen=True)
class FlightAnalysis:
    """Everything :func:`analyse_flight` found: identifications per output and the errors before/after."""

    source: str
    identifications: dict[str, Identification]
    one_step: dict[str, dict]  # output -> {"before", "after", "per_regime": {regime: (before, after)}}
    multi_step: dict[str, dict]  # metric -> {"before", "after", "per_regime": ...} (RMS over windows)
    regime_counts: dict[str, int]
    model: dict[str, float]  # kernel terms switched on for the "after" replay
    skipped: list[str]
    timings: dict[str, float]

    def effects(self) -> list[dict]:
        out = []
        for ident in self.identifications.values():
            for e in ident.effects:
                out.append({**e.to_dict(ident.unit), "multi_step": self.multi_step})
        return out

    def unexplained(self) -> list[dict]:
        return [{"output": k, **u} for k, ident in self.identifications.items() for u in ident.unexplained]

    def summary(self) -> dict:
        return {"source": self.source, "effects": self.effects(), "unexplained": self.unexplained(),
                "one_step": self.one_step, "multi_step": self.multi_step, "regimes": self.regime_counts,
                "model_after": self.model, "skipped": self.skipped, "timings_s": self.timings}  # fmt: skip


def _model_terms(identifications: dict[str, Identification]) -> dict[str, float]:
    terms: dict[str, float] = {}
    for output, ident in identifications.items():
        for e in ident.effects:
            if e.name == "supply_voltage":
                terms[f"{output}_exponent"] = e.parameters["exponent"]
            elif e.name == "command_delay" and "extra_delay" not in terms:
                terms["extra_delay"] = e.parameters["delay"]
            elif e.name == "rotor_lag" and "time_constant_extra" not in terms:
                terms["time_constant_extra"] = e.parameters["time_constant"]
    return terms


def analyse_flight(flight: Flight, replayer: Replayer) -> FlightAnalysis:
    """Replay ``flight`` with the declared model, identify what is missing, replay again with it."""
    import time as _time

    cfg = replayer.config
    flight = split_segments(flight, cfg.segment_s)
    timings = {}
    regimes = replayer.regimes(flight)
    replayer.set_model()
    t0 = _time.perf_counter()
    predicted = replayer.one_step(flight)
    timings["one_step"] = _time.perf_counter() - t0
    v_ref = float(replayer.robot.reference_voltage[0])
    data = datasets(flight, predicted, regimes, v_ref, replayer.mass)
    t0 = _time.perf_counter()
    idents = {}
    for output, ds in data.items():
        library = thrust_library() if output == "thrust" else power_library()
        idents[output] = identify(ds, library, regressors=["voltage", "rotor_height", "time"],
                                  bootstrap=cfg.bootstrap, seed=cfg.seed)  # fmt: skip
    timings["identify"] = _time.perf_counter() - t0
    one = {}
    for output, ident in idents.items():
        ds = data[output]
        row_regime = regimes[np.searchsorted(flight.time, ds.columns["time"])]
        before, after = ds.measured - ident.heldout_before, ds.measured - ident.heldout_after
        one[output] = {"unit": ds.unit, "before": rmse(before), "after": rmse(after),
                       "per_regime": {g: (rmse(before[row_regime == g]), rmse(after[row_regime == g]))
                                      for g in REGIMES if np.any(row_regime == g)}}  # fmt: skip
    terms = _model_terms(idents)
    t0 = _time.perf_counter()
    replayer.set_model()
    ms_before = replayer.multi_step(flight)
    multi = {}
    if terms:
        tau0 = float(replayer.nominal["rotor_time_constant"][0])
        replayer.set_model(extra_delay=terms.get("extra_delay", 0.0), thrust_exponent=terms.get("thrust_exponent"),
                           power_exponent=terms.get("power_exponent"),
                           time_constant=tau0 + terms["time_constant_extra"] if "time_constant_extra" in terms
                           else None)  # fmt: skip
        ms_after = replayer.multi_step(flight)
        replayer.set_model()
    else:
        ms_after = ms_before
    timings["multi_step"] = _time.perf_counter() - t0
    win_regime = regimes[ms_before["first_row"]]
    for metric, unit in (("height_rmse", "m"), ("vertical_speed_rmse", "m/s")):
        b, a = ms_before[metric], ms_after[metric]
        multi[metric] = {"unit": unit, "windows": len(b), "horizon_s": cfg.horizon_s,
                         "before": float(np.sqrt(np.mean(b**2))), "after": float(np.sqrt(np.mean(a**2))),
                         "per_regime": {g: (float(np.sqrt(np.mean(b[win_regime == g] ** 2))),
                                            float(np.sqrt(np.mean(a[win_regime == g] ** 2))))
                                        for g in REGIMES if np.any(win_regime == g)}}  # fmt: skip
    counts = {g: int(np.sum(regimes == g)) for g in REGIMES}
    return FlightAnalysis(flight.source, idents, one, multi, counts, terms, list(flight.skipped), timings)


def analyse_log(
    path: str | Path, config: ReplayConfig = ReplayConfig(), replayer: Replayer | None = None
) -> FlightAnalysis:
    """:func:`read_flight` then :func:`analyse_flight` (a new :class:`Replayer` unless one is given)."""
    try:
        flight = read_flight(path)
    except LogError as exc:
        raise ReplayError(str(exc)) from exc
    return analyse_flight(flight, replayer if replayer is not None else Replayer(config))
