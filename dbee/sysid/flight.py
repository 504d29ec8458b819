"""Flight logs as the replay reads them: the :class:`Flight` table, its regimes and what a log alone implies.

A flight log (.tlog / .bin) is read into a :class:`Flight` (:func:`read_flight`): the logged command (RC outputs
-> simulator command through :class:`dbee.deploy.channels.PassthroughMap`), the measured state (position,
attitude, velocity, body rates, accelerometer specific force) and the battery (voltage, current) on one clock.

Rows are labelled by regime: "ground" (wheels within ``ground_clearance`` of their resting height), "climbing"
(airborne, vertical speed above ``climb_speed``) or "airborne". Force identification uses airborne rows only:
on the ground the contact force, which nothing in a log measures, carries the weight.

Also here, as they need a flight and no simulator: the supply-voltage regressor per row (:func:`row_voltage`),
the drive logs' state estimate (:func:`fused_state`) and the wheel kinematics a log implies
(:func:`rolling_speed`, :func:`encoder_speed`, :func:`saturated`, :func:`drives`), and each row's rotor command
history (:func:`rotor_history`).

The simulator side (one-step and multi-step replay) is :mod:`dbee.sysid.replay`; the identification built on
both is :mod:`dbee.sysid.analysis`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dbee.deploy import frames
from dbee.deploy.channels import PassthroughMap
from dbee.sim import WHEEL
from dbee.sysid.logs import LogSeries, align, read_log
from dbee.sysid.vehicle import log_vehicle

if TYPE_CHECKING:
    from dbee.sysid.replay import ReplayConfig

GRAVITY = 9.81  # [m/s^2] the simulator's (SimConfig.gravity)
REGIMES = ("ground", "climbing", "airborne")
# [rad/s] rolling rate (logged ground speed / wheel radius) above which a ground row shows the wheels rolling:
# 3 cm/s on the 3 cm wheels, three times the EKF velocity noise (0.01 m/s); the hops stand still on the ground.
MIN_ROLLING_SPEED = 1.0
# [-] share of a log's ground rows that must roll for the log to count as driving (the "wheel_force" output and
# the drive replay, see dbee.sysid.analysis.analyse_flight); the hop logs have none.
MIN_ROLLING_SHARE = 0.2
# [rad/s] a rolling ground row whose encoder speed falls short of its wheel speed reference by more than this (same
# sign) shows the wheel loop saturated: 10x the EKF velocity noise at the wheel (0.01 m/s / 0.03 m), and above
# the ~1-2 rad/s the PI lags a 25-37 rad/s^2 reference ramp by. A torque limit shows only there.
SATURATION_SHORTFALL = 3.0


# Defined here, not in dbee.sysid.replay (which imports this module), because read_flight raises it too.
class ReplayError(ValueError):
    """A log lacks what replay needs, or a replay setting is unusable."""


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
    # what a simulated truth knows beyond the log (dbee.sysid.truth drive flights: "min_box_clearance" [m], the
    # base box's lowest corner above the floor, and "max_slip" [m/s], the wheels' largest slip speed); {} for a log
    diagnostics: dict = field(default_factory=dict)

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
FLIGHT_SUFFIXES = (".tlog", ".bin")
# DataFlash messages the flight may come from, in order of preference: EKF3's XKF1, else EKF2's NKF1 (ArduPilot
# 3.x-4.0 logs, and later ones that run EKF2).
_BIN_ALTERNATIVES = {"XKF1": ("XKF1", "NKF1")}


def resolve_message(log: LogSeries, name: str) -> str | None:
    """The message of ``log`` that stands for DataFlash message ``name``: itself, or (a log of several IMUs, EKF
    cores, batteries) its lowest instance ``name[k]``; for XKF1 also EKF2's NKF1. Only messages with samples
    count (a log defines XKF1 even when EKF3 is off). None when the log has none of them."""
    for candidate in _BIN_ALTERNATIVES.get(name, (name,)):
        if len(log.messages.get(candidate, ())):
            return candidate
        instances = [k for k in log.messages if k.startswith(f"{candidate}[") and len(log.messages[k])]
        if instances:
            return min(instances, key=lambda k: (len(k), k))  # IMU[0] before IMU[1] before IMU[10]
    return None


def read_flight(path: str | Path, channels: PassthroughMap | None = None, segment_gap_s: float = 0.1) -> Flight:
    """Read a .tlog or .bin flight (as :mod:`dbee.sysid.truth` or an ArduPilot with DoubleBee's outputs writes
    it) into a :class:`Flight` on the RC-output clock. Rows where any state or command column is missing
    (NaN: a gap, a corrupt stretch) are dropped and split the flight into segments, as are clock gaps longer
    than ``segment_gap_s`` [s]; what was dropped is listed in ``skipped``. A DataFlash log of several IMUs, EKF
    cores or batteries (ArduPilot 4.x: ``IMU[0]``, ``XKF1[0]``, ``BAT[0]``) is read from the lowest instance,
    an EKF2 log from NKF1 (:func:`resolve_message`). Raises :class:`ReplayError` naming the missing messages
    when the log cannot drive a replay at all, and naming the vehicle when the log's parameters show another
    vehicle than this robot (:meth:`dbee.sysid.vehicle.LogVehicle.replay_problem`)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FLIGHT_SUFFIXES:
        raise ReplayError(f"{path}: replay reads .tlog or .bin flight logs, not {path.suffix!r}")
    log: LogSeries = read_log(path)
    channels = channels if channels is not None else PassthroughMap()
    vehicle = log_vehicle(log)
    problem = vehicle.replay_problem(channels)
    if problem:
        raise ReplayError(f"{path}: {problem}")
    spec = _TLOG if suffix == ".tlog" else _BIN
    notes: list[str] = []
    if suffix == ".bin":
        spec, notes = _resolve_bin(log, spec)
    needed = sorted({s.rpartition(".")[0] for k, s in spec.items() if k not in ("volt", "curr")})
    missing = [m for m in needed if m not in log.messages]
    if missing:
        raise ReplayError(
            f"{path}: no {missing} in the log (it has {sorted(log)[:20]}); replay needs attitude, position/velocity, "
            "accelerometer and the RC outputs driving the rotors, servos and wheels"
        )
    reference = spec["out1"].rpartition(".")[0]
    wanted = {k: s for k, s in spec.items() if s.rpartition(".")[0] in log.messages}
    table = align(log, wanted, reference=reference)
    skipped = notes + list(table.skipped)
    t = table.time - table.time[0]
    c = table.columns
    state_keys = [k for k in spec if k not in ("volt", "curr")]
    ok = np.all(np.isfinite(np.stack([c[k] for k in state_keys])), axis=0)
    if not ok.any():
        raise ReplayError(f"{path}: no row has every state and command column; skipped: {skipped[:5]}")
    if (~ok).sum():
        skipped.append(f"replay: {(~ok).sum()} of {len(ok)} row(s) dropped, a state or command column missing")
    rows = np.flatnonzero(ok)
    pwm = np.stack([c[f"out{i}"][rows] for i in range(1, 7)], axis=1)
    command = np.array([channels.to_command(p) for p in pwm])
    quat = np.array([frames.sim_quat_from_ned_euler(a, b, y) for a, b, y in zip(
        c["roll"][rows], c["pitch"][rows], c["yaw"][rows], strict=True)])  # fmt: skip
    ned = np.stack([c[k][rows] for k in ("pn", "pe", "pd")], axis=1)
    ned_v = np.stack([c[k][rows] for k in ("vn", "ve", "vd")], axis=1)
    frd = np.stack([c[k][rows] for k in ("p", "q", "r")], axis=1)
    acc = np.stack([c[k][rows] for k in ("ax", "ay", "az")], axis=1)
    voltage, power = np.full(len(rows), np.nan), np.full(len(rows), np.nan)
    battery = spec["volt"].rpartition(".")[0]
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


def _resolve_bin(log: LogSeries, spec: dict[str, str]) -> tuple[dict[str, str], list[str]]:
    """``spec`` with each DataFlash message replaced by the one :func:`resolve_message` finds (names it lacks
    stay, so that the missing-message error names them); a note for every message read under another name."""
    resolved, notes = {}, []
    for base in dict.fromkeys(s.rpartition(".")[0] for s in spec.values()):
        found = resolve_message(log, base)
        resolved[base] = found or base
        if found and found != base:  # a note where the log has more than the one read, or names it otherwise
            others = sorted(k for k in log.messages if k.partition("[")[0] == found.partition("[")[0] and k != found)
            if others or found.partition("[")[0] != base:
                extra = f" (also in the log, unused: {others})" if others else ""
                notes.append(f"{base}: read from {found}{extra}")
    return {k: f"{resolved[m]}.{f}" for k, (m, _, f) in ((k, s.rpartition(".")) for k, s in spec.items())}, notes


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
# regimes, voltage and state estimate


def label_regimes(flight: Flight, rest_height: float, clearance: float = 0.01, climb_speed: float = 0.1) -> np.ndarray:
    """ "ground" where the base is within ``clearance`` [m] of ``rest_height`` [m] (its height resting on the
    wheels on flat ground at z = 0), else "climbing" above ``climb_speed`` [m/s] upwards, else "airborne"."""
    z, vz = flight.position[:, 2], flight.velocity[:, 2]
    return np.where(z < rest_height + clearance, "ground", np.where(vz > climb_speed, "climbing", "airborne"))


def settled_on_wheels(flight: Flight, rest_height: float, clearance: float) -> Flight:
    """``flight`` with its ground rows (base within ``clearance`` [m] of ``rest_height`` [m]) put at rest on both
    wheels on the flat floor: height ``rest_height``, no vertical velocity, no roll nor roll rate (the log's
    noise there is no state a robot on its wheels can be in, see Replayer._force_base)."""
    ground = flight.position[:, 2] < rest_height + clearance
    position, velocity, rate = flight.position.copy(), flight.velocity.copy(), flight.angular_velocity.copy()
    quat = flight.quaternion.copy()
    position[ground, 2], velocity[ground, 2], rate[ground, 0] = rest_height, 0.0, 0.0
    for k in np.flatnonzero(ground):
        euler = frames.ned_euler_from_sim_quat(quat[k])
        quat[k] = frames.sim_quat_from_ned_euler(0.0, euler[1], euler[2])
    return replace(flight, position=position, velocity=velocity, angular_velocity=rate, quaternion=quat)


def row_voltage(flight: Flight, load: np.ndarray, default: float) -> np.ndarray:
    """(n,) [V] supply voltage in force over each row's control period, from battery samples at a lower rate.

    The pack sags with its load (V = V_oc - R*I), and the load changes every control period while the battery
    is sampled at ~10 Hz: interpolating the samples misses that sag, and a regressor with such errors biases
    the fitted voltage exponents towards 0 (errors in variables; -1.2 % on the thrust exponent of the truth
    logs). Per run, the samples are fitted as V = a + s * P with P [W] the declared electrical power at the
    sample's instant (``load`` (n,): the one-step prediction's power at each row's end, so row k's is
    ``load[k - 1]``); the rows take that fit plus the linearly interpolated residual of the samples, which
    keeps every sample exact and follows slow drift. Runs with fewer than 4 samples, or no load variation,
    fall back to interpolation; ``default`` [V] where a run has no sample at all."""
    n = len(flight)
    runs = flight.runs
    at_start = np.roll(np.asarray(load, np.float64), 1)
    first = np.ones(n, dtype=bool)
    first[1:] = runs[1:] != runs[:-1]
    at_start[first] = load[first]
    out = fill_gaps(flight.voltage, default)
    for r in np.unique(runs):
        rows = np.flatnonzero(runs == r)
        v, p = flight.voltage[rows], at_start[rows]
        ok = np.isfinite(v) & np.isfinite(p)
        if ok.sum() < 4 or np.ptp(p[ok]) <= 0.0 or not np.all(np.isfinite(p)):
            continue
        A = np.c_[np.ones(ok.sum()), p[ok]]
        coef, *_ = np.linalg.lstsq(A, v[ok], rcond=None)
        fit = coef[0] + coef[1] * p
        residual = np.full(len(rows), np.nan)
        residual[ok] = v[ok] - fit[ok]
        out[rows] = fit + fill_gaps(residual, 0.0)
    return out


def fill_gaps(values: np.ndarray, default: float) -> np.ndarray:
    """Linear interpolation over NaNs (held at the ends); ``default`` if nothing is finite."""
    ok = np.isfinite(values)
    if not ok.any():
        return np.full(len(values), default)
    index = np.arange(len(values))
    return np.interp(index, index[ok], values[ok])


def fused_state(flight: Flight, config: ReplayConfig) -> Flight:
    """``flight`` with its horizontal position and velocity replaced by a fixed-interval (Rauch-Tung-Striebel)
    smoother's estimate per run and axis: state (p [m], v [m/s]) driven by the accelerometer (the row's world-
    frame specific force less gravity, the mean over the period ending at the row, as the log holds it) with
    white noise ``config.accel_noise`` [m/s^2], measured by the logged position (``position_noise`` [m]) and
    velocity (``velocity_noise`` [m/s]).

    Why: a drive replay forces the base onto this state (Replayer.drive), and the wheel PI integrals it hands
    the windows are the integral of the forced velocity, i.e. the travelled distance over the wheel radius.
    Integrated logged velocity random-walks (0.01 m/s at 50 Hz over 1.6 s: 1.8 mm, 0.06 rad at the wheel,
    0.16 N of PI force), and a centred mean does not remove that low-frequency part; the position does not
    drift, and the accelerometer ties the two together between samples."""
    dt_all = np.diff(flight.time)
    position, velocity = flight.position.copy(), flight.velocity.copy()
    rot = np.array([frames.quat_to_matrix(q) for q in flight.quaternion])
    accel = np.einsum("nij,nj->ni", rot, flight.specific_force) - np.array([0.0, 0.0, GRAVITY])
    meas = np.diag([config.position_noise**2, config.velocity_noise**2])
    H = np.eye(2)
    for r in np.unique(flight.runs):
        idx = np.flatnonzero(flight.runs == r)
        m = len(idx)
        for axis in range(2):
            z = np.stack([flight.position[idx, axis], flight.velocity[idx, axis]], axis=1)
            x_f, P_f = np.zeros((m, 2)), np.zeros((m, 2, 2))
            x_p, P_p = np.zeros((m, 2)), np.zeros((m, 2, 2))
            F_all = np.zeros((m, 2, 2))
            x, P = z[0].copy(), meas.copy()
            for j in range(m):
                if j:
                    dt = float(dt_all[idx[j] - 1])
                    F = np.array([[1.0, dt], [0.0, 1.0]])
                    G = np.array([0.5 * dt * dt, dt])
                    x = F @ x + G * accel[idx[j], axis]
                    P = F @ P @ F.T + np.outer(G, G) * config.accel_noise**2
                    F_all[j] = F
                x_p[j], P_p[j] = x, P
                K = P @ H.T @ np.linalg.inv(H @ P @ H.T + meas)
                x = x + K @ (z[j] - H @ x)
                P = (np.eye(2) - K @ H) @ P
                x_f[j], P_f[j] = x, P
            x_s = x_f.copy()
            for j in range(m - 2, -1, -1):
                C = P_f[j] @ F_all[j + 1].T @ np.linalg.inv(P_p[j + 1])
                x_s[j] = x_f[j] + C @ (x_s[j + 1] - x_p[j + 1])
            position[idx, axis], velocity[idx, axis] = x_s[:, 0], x_s[:, 1]
    return replace(flight, position=position, velocity=velocity)


# -------------------------------------------------------------------------------------------------------
# wheel and rotor kinematics the log implies


def rolling_speed(flight: Flight, wheel_radius: float) -> np.ndarray:
    """(n,) [rad/s] the wheels' rolling rate if they roll without slip: the logged base velocity along its
    horizontal heading [m/s] over ``wheel_radius`` [m]."""
    R = np.array([frames.quat_to_matrix(q) for q in flight.quaternion])
    heading = R[:, :, 0] * np.array([1.0, 1.0, 0.0])
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-9)
    return np.einsum("ni,ni->n", heading, flight.velocity) / wheel_radius


def encoder_speed(flight: Flight, wheel_radius: float) -> np.ndarray:
    """(n,) [rad/s] what the wheel encoders read if the wheels roll without slip: the rolling rate
    (:func:`rolling_speed`) less the base's body-y (pitch) rate, as Replayer._roll_wheels sets them."""
    return rolling_speed(flight, wheel_radius) - flight.angular_velocity[:, 1]


def saturated(flight: Flight, regimes: np.ndarray, wheel_radius: float, command: np.ndarray) -> np.ndarray:
    """(n,) bool: ground rows whose encoder speed (:func:`encoder_speed`) falls short of the mean wheel speed
    reference of ``command`` (n, 6) by more than SATURATION_SHORTFALL in the reference's direction."""
    reference = np.mean(command[:, WHEEL : WHEEL + 2], axis=1)
    shortfall = np.sign(reference) * (reference - encoder_speed(flight, wheel_radius))
    return (regimes == "ground") & (shortfall > SATURATION_SHORTFALL)


def drives(flight: Flight, regimes: np.ndarray, wheel_radius: float) -> bool:
    """Whether the log drives on the ground: at least 10 ground rows, of which MIN_ROLLING_SHARE roll faster than
    MIN_ROLLING_SPEED (:func:`rolling_speed`). The hop logs stand still on the ground (EKF noise: 0.3 rad/s)."""
    ground = regimes == "ground"
    rolling = ground & (np.abs(rolling_speed(flight, wheel_radius)) > MIN_ROLLING_SPEED)
    return int(ground.sum()) >= 10 and rolling.sum() >= MIN_ROLLING_SHARE * ground.sum()


def rotor_history(flight: Flight, target: np.ndarray, rows: int) -> np.ndarray:
    """(n, rows, 2) [rad/s] the rotor commands ``target`` (n, 2) of the ``rows`` rows before each row, oldest
    first, the run's first command repeated before its start (a run starts at steady state)."""
    runs = flight.runs
    index = np.arange(len(flight))
    first = np.array([np.flatnonzero(runs == r)[0] for r in np.unique(runs)])[np.searchsorted(np.unique(runs), runs)]
    back = index[:, None] - np.arange(rows, 0, -1)[None, :]
    return target[np.maximum(back, first[:, None])]
