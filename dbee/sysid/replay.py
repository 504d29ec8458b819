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
  velocity [m/s] against the log. Optionally (``lead_in_s``) a row or window is preceded by a lead-in with
  the base forced onto the log, so that unlogged joint states (tilt arms, wheels) follow the logged history.

Run at ``physics_dt <= MAX_PHYSICS_DT`` only: coarser, the tilt servos chatter (see MAX_PHYSICS_DT). The
supply-voltage regressor per row comes from the ~10 Hz battery samples through a per-run sag fit
(:func:`row_voltage`), since the load changes every control period.

Rows are labelled by regime: "ground" (wheels within ``ground_clearance`` of their resting height), "climbing"
(airborne, vertical speed above ``climb_speed``) or "airborne". Force identification uses airborne rows only:
on the ground the contact force, which nothing in a log measures, carries the weight.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import newton
import numpy as np

from dbee.deploy import frames
from dbee.deploy.channels import PassthroughMap
from dbee.sim import DEFAULT_ASSET, ROTOR, WHEEL, SimConfig, Simulator
from dbee.sysid.effects import (
    BackEmfTorqueLimit,
    CommandDelay,
    Effect,
    GroundEffect,
    RollingResistance,
    RotorCommandDelay,
    RotorDragTorque,
    RotorLag,
    RotorTimeConstant,
    SupplyVoltage,
)
from dbee.sysid.identify import Dataset, Identification, identify, rmse
from dbee.sysid.logs import LogError, LogSeries, align, read_log

GRAVITY = 9.81  # [m/s^2] the simulator's (SimConfig.gravity)
REGIMES = ("ground", "climbing", "airborne")
# [s] coarsest physics step at which the shipped asset's tilt-servo loop is numerically sound: at 5e-3 s the
# servo (kp 0.5 N*m/rad, kd 0.005 N*m*s/rad on a ~1e-5 kg*m^2 arm) falls into a torque-saturated limit cycle
# once disturbed (tilt ~0.08 rad, rate ~30 rad/s at every control sample), measured at 2.5e-3 and 1e-3 s: none.
# That chatter is chaotic and no log holds it, so a replay or truth run at a coarser step disagrees with
# itself by ~0.08 m / 0.8 m/s over 0.4 s windows and biases thrust identification (the arms tilt the thrust).
MAX_PHYSICS_DT = 2.5e-3
# [s] command history each identification row carries for the rotor-lag fit (RotorTimeConstant): its start
# speed is the lag run over this history from steady state, off by exp(-HISTORY_S / tau) of the speed change
# over it: 4e-6 at the truth's 0.08 s, 4 % at the fit's upper bound 0.3 s (where no fit ends up).
ROTOR_HISTORY_S = 1.0
# [N] spread of T_left - T_right below which a log holds no yaw-torque information on the rotors: 1 % of a
# rotor's hover thrust; the symmetric truth hops have 0 (one PWM for both), the drag-torque flights ~0.1 N.
MIN_THRUST_DIFFERENCE = 0.02
DRAG_PROBE = 0.01  # [m] drag coefficient step of the yaw sensitivity replay: the size of a real one (0.01-0.02 m)
# [rad/s] rolling rate (logged ground speed / wheel radius) above which a ground row shows the wheels rolling:
# 3 cm/s on the 3 cm wheels, three times the EKF velocity noise (0.01 m/s); the hops stand still on the ground.
MIN_ROLLING_SPEED = 1.0
# [-] share of a log's ground rows that must roll for the log to count as driving (the "wheel_force" output and
# the drive replay, see analyse_flight); the hop logs have none.
MIN_ROLLING_SHARE = 0.2
ROLLING_PROBE = 0.03  # [-] C_rr step of the wheel-force sensitivity replay: a hard floor's value (0.01-0.05)
# [rad/s] a rolling ground row whose encoder speed falls short of its wheel speed reference by more than this (same
# sign) shows the wheel loop saturated: 10x the EKF velocity noise at the wheel (0.01 m/s / 0.03 m), and above
# the ~1-2 rad/s the PI lags a 25-37 rad/s^2 reference ramp by. A torque limit shows only there.
SATURATION_SHORTFALL = 3.0
MIN_SATURATED_ROWS = 10  # [rows] fewer saturated rows (0.2 s) hold no torque-limit information: no candidate
# [-] relative spacing of the back-EMF response replays around b_0 = tau_s / (the encoder speed the saturated rows
# reach): on a plateau at the free speed the band's torque is ~0, so b_0 is the slope the log's top speed implies,
# and the probes 0.9 b_0 and 1.1 b_0 bracket it (the speed's noise and its approach from below shift it by ~5 %).
BACK_EMF_SPREAD = 0.1


class ReplayError(ValueError):
    """A log lacks what replay needs, or a replay setting is unusable."""


@dataclass(frozen=True)
class ReplayConfig:
    """How flights are replayed; the simulator settings must be those the model is meant to be run at."""

    asset: Path = DEFAULT_ASSET
    device: str = "cpu"
    physics_dt: float = 1.0e-3  # [s] SimConfig's default; 2.5e-3 is the CPU-fast setting the tests use
    world_count: int = 64  # worlds per batch (rows or windows beyond it run in further batches)
    horizon_s: float = 0.4  # [s] multi-step window
    segment_s: float = 2.0  # [s] longest segment: longer contiguous runs are split (held-out groups)
    ground_clearance: float = 0.01  # [m] above resting height still counts as on the ground
    climb_speed: float = 0.1  # [m/s] vertical speed above which an airborne row is "climbing"
    # [s] history each replayed row or window is run through first, with the base forced onto the log, so
    # the states a log does not hold (tilt-arm angle and rate, wheel speed and PI state) are the declared
    # model's under the logged commands. 0 by default: at physics_dt <= MAX_PHYSICS_DT those states stay at
    # their reset values on the truth flights (replay of the noise-free null truth is exact either way);
    # for a vehicle whose arms flex or wheels spin in the air, 0.2 s (10 control periods) covers the
    # servo and wheel loops' settling. Costs replay time in proportion.
    lead_in_s: float = 0.0
    bootstrap: int = 200
    seed: int = 0
    # Sensor noise the drive replay's state estimate (:func:`fused_state`) weighs the logged signals by: standard
    # deviations of a motion-capture-fed EKF and an IMU on a vibrating airframe (dbee.sysid.truth.SensorNoise
    # flies with these; a real log would take its sensors' datasheet values).
    position_noise: float = 1e-3  # [m] motion capture
    velocity_noise: float = 0.01  # [m/s] EKF velocity
    accel_noise: float = 0.1  # [m/s^2] accelerometer with propeller vibration

    def __post_init__(self) -> None:
        if self.world_count < 1:
            raise ReplayError(f"ReplayConfig.world_count = {self.world_count}: need at least 1")
        if self.physics_dt > MAX_PHYSICS_DT * (1 + 1e-9):
            raise ReplayError(
                f"ReplayConfig.physics_dt = {self.physics_dt} s: above {MAX_PHYSICS_DT} s the tilt servos chatter "
                "(see MAX_PHYSICS_DT); use 2.5e-3 s (CPU-fast) or the simulator's default 1e-3 s"
            )
        if not self.lead_in_s >= 0:
            raise ReplayError(f"ReplayConfig.lead_in_s = {self.lead_in_s}: must be >= 0 s (0: no lead-in)")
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
        # The drag-torque term is always switched on here and the declared model carries its coefficient, or 0
        # where the asset leaves the term off: one simulator serves the declared and the identified model.
        self.sim = Simulator(SimConfig(asset=Path(config.asset), world_count=config.world_count,
                                       device=config.device, physics_dt=config.physics_dt,
                                       rotor_drag_torque=True))  # fmt: skip
        self.robot = self.sim.robot
        if not self.robot.drag_torque_enabled:
            self.sim.params.drag_torque_coefficient.assign(np.zeros(2, np.float32))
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
            "ground_effect_radius": self.sim.params.ground_effect_radius.numpy()[0].copy(),
            "drag_torque_coefficient": self.sim.params.drag_torque_coefficient.numpy().copy(),
            "wheel_rolling_resistance": self.sim.params.wheel_rolling_resistance.numpy().copy(),
            "wheel_torque_speed_slope": self.sim.params.wheel_torque_speed_slope.numpy().copy(),
        }
        self.yaw_inertia = yaw_inertia(self.sim)  # [kg*m^2]
        self.wheel_radius = np.asarray(self.robot.wheel_radius, np.float64)  # [m] (2,)
        labels, qd_start = list(model.joint_label), model.joint_qd_start.numpy()
        # (world_count, 2) joint_qd index of each world's left and right wheel joint (their encoder rate)
        joints = [
            [j for j, label in enumerate(labels) if label.endswith(f"/{side}_wheel_joint")]
            for side in ("left", "right")
        ]
        self.wheel_qd = np.stack([qd_start[j] for j in joints], axis=1)
        # Drive mode (analyse_flight switches it on for logs that drive on the ground, :func:`drives`): every
        # replayed row and window starts at its run's start, the wheels rolling without slip at every load.
        self.drive = False

    # --- model variants -------------------------------------------------------------------------------
    def set_model(
        self,
        extra_delay: float = 0.0,
        thrust_exponent: float | None = None,
        power_exponent: float | None = None,
        time_constant: float | None = None,
        ground_effect_radius: float | None = None,
        drag_torque_coefficient: float | None = None,
        rolling_resistance: float | None = None,
        torque_speed_slope: float | None = None,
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
        radius = nom["ground_effect_radius"][0] if ground_effect_radius is None else ground_effect_radius
        p.ground_effect_radius.assign(np.full((self.sim.world_count, 2), radius, np.float32))
        drag = (
            nom["drag_torque_coefficient"] if drag_torque_coefficient is None else np.full(2, drag_torque_coefficient)
        )
        p.drag_torque_coefficient.assign(np.asarray(drag, np.float32))
        c_rr = nom["wheel_rolling_resistance"] if rolling_resistance is None else np.full(2, rolling_resistance)
        p.wheel_rolling_resistance.assign(np.asarray(c_rr, np.float32))
        slope = nom["wheel_torque_speed_slope"] if torque_speed_slope is None else np.full(2, torque_speed_slope)
        p.wheel_torque_speed_slope.assign(np.asarray(slope, np.float32))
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
        """Reset the worlds to the measured state of ``rows`` (padded with the last row): base pose and twist
        from the log, rotor speeds ``speed`` [rad/s] and the previous command from the logged history, the
        tilt arms at their references at rest, wheel PI states cleared (what ``Simulator.reset`` does)."""
        sim, n = self.sim, self.sim.world_count
        pick = np.concatenate([rows, np.full(n - len(rows), rows[-1])])
        runs = flight.runs
        previous = np.array([command[max(r - 1, 0)] if r > 0 and runs[r - 1] == runs[r]
                             else command[r] for r in pick])  # fmt: skip
        sim.reset(base_position=flight.position[pick], base_velocity=flight.velocity[pick],
                  base_orientation=flight.quaternion[pick], command=command[pick])  # fmt: skip
        if self.drive:  # the first row of a drive replay: at rest on both wheels, rolling without slip
            settled = _on_wheels(flight, self.rest_height, self.config.ground_clearance)
            self._force_base(settled, pick, np.ones(n, dtype=bool), partial=False)
            self._roll_wheels(settled, pick)
        else:
            self._force_base(flight, pick, np.ones(n, dtype=bool))
        sim.states[0].actuators.rotor_speed.assign(speed[pick].astype(np.float32))
        sim.previous_command.assign(previous.astype(np.float32))
        v = np.where(np.isfinite(voltage[pick]), voltage[pick], float(self.robot.reference_voltage[0]))
        sim.params.supply_voltage.assign(v.astype(np.float32))
        return pick

    def _force_base(self, flight: Flight, rows: np.ndarray, worlds: np.ndarray, partial: bool | None = None) -> None:
        """Set the free joint (base pose [m, quat], linear velocity [m/s], angular velocity [rad/s], world frame)
        of the ``worlds`` (bool, (world_count,)) to the measured state of ``rows`` ((world_count,) row per
        world), keeping every other joint (tilt arms, wheels) and actuator state as simulated.

        ``partial`` (default: drive mode): on ground rows only the states the wheels roll along are forced
        (horizontal position and velocity, pitch, yaw and their body rates); height, vertical velocity, roll
        and roll rate stay as simulated. The wheels' contact fixes those to within the contact's ~0.05 mm, and
        forcing them onto the log's noise (1 mm, 3 mrad) would press the wheels into the floor or lift them
        every row: contact impulses of ~0.1 N that no truth had."""
        sim = self.sim
        w = np.flatnonzero(worlds)
        if not len(w):
            return
        r = rows[w]
        phys = sim.states[0].physics
        q, qd = phys.joint_q.numpy(), phys.joint_qd.numpy()
        q0, qd0 = sim.index.free_q_start[w], sim.index.free_qd_start[w]
        quat = flight.quaternion[r].astype(np.float64)
        body_rate = flight.angular_velocity[r].astype(np.float64)
        keep = np.zeros(len(w), dtype=bool)
        if self.drive if partial is None else partial:
            keep = flight.position[r, 2] < self.rest_height + self.config.ground_clearance
            for j in np.flatnonzero(keep):
                q_sim = q[q0[j] + 3 : q0[j] + 7].astype(np.float64)
                R_sim = frames.quat_to_matrix(q_sim)
                roll = frames.ned_euler_from_sim_quat(q_sim)[0]
                logged = frames.ned_euler_from_sim_quat(quat[j])
                quat[j] = frames.sim_quat_from_ned_euler(roll, logged[1], logged[2])
                body_rate[j, 0] = (R_sim.T @ qd[qd0[j] + 3 : qd0[j] + 6].astype(np.float64))[0]
        R = np.array([frames.quat_to_matrix(x) for x in quat])
        omega_world = np.einsum("nij,nj->ni", R, body_rate)
        for i in range(3):
            if i < 2:
                q[q0 + i] = flight.position[r, i]
                qd[qd0 + i] = flight.velocity[r, i]
            else:
                q[q0 + i] = np.where(keep, q[q0 + i], flight.position[r, i])
                qd[qd0 + i] = np.where(keep, qd[qd0 + i], flight.velocity[r, i])
            qd[qd0 + 3 + i] = omega_world[:, i]
        for i in range(4):
            q[q0 + 3 + i] = quat[:, i]
        phys.joint_q.assign(q)
        phys.joint_qd.assign(qd)
        newton.eval_fk(sim.model, phys.joint_q, phys.joint_qd, phys)

    def _roll_wheels(self, flight: Flight, rows: np.ndarray) -> None:
        """Set each world's wheel joint rates [rad/s] (encoder: the wheel's rate about the axle less the base's)
        to rolling without slip on the logged state of ``rows`` ((world_count,)): v_h / r - q, v_h the base's
        velocity along its horizontal heading [m/s], q its body-y (pitch) rate; 0 for rows off the ground (a
        wheel in the air keeps no logged speed). What a reset at zero rate would otherwise create is a slip no
        truth had: the contact then kicks the wheels up to speed within the first physics steps."""
        sim = self.sim
        R = np.array([frames.quat_to_matrix(x) for x in flight.quaternion[rows]])
        heading = R[:, :, 0] * np.array([1.0, 1.0, 0.0])
        heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-9)
        v = np.einsum("ni,ni->n", heading, flight.velocity[rows])
        on_ground = flight.position[rows, 2] < self.rest_height + self.config.ground_clearance
        phys = sim.states[0].physics
        qd = phys.joint_qd.numpy()
        for k in range(2):
            rate = np.where(on_ground, v / self.wheel_radius[k] - flight.angular_velocity[rows, 1], 0.0)
            qd[self.wheel_qd[:, k]] = rate
        phys.joint_qd.assign(qd)
        newton.eval_fk(sim.model, phys.joint_q, phys.joint_qd, phys)

    def _snapshot(self) -> dict[str, np.ndarray]:
        """Host copies of the joint coordinates, actuator states and previous command of every world."""
        sim = self.sim
        phys, act = sim.states[0].physics, sim.states[0].actuators
        out = {f"act:{k}": getattr(act, k).numpy().copy() for k in act.__dataclass_fields__}
        return {"joint_q": phys.joint_q.numpy().copy(), "joint_qd": phys.joint_qd.numpy().copy(),
                "previous": sim.previous_command.numpy().copy(), **out}  # fmt: skip

    def _restore(self, snap: dict[str, np.ndarray], worlds: np.ndarray) -> None:
        """Put the ``worlds`` (bool, (world_count,)) back to ``snap`` (:meth:`_snapshot`), the others untouched."""
        w = np.flatnonzero(worlds)
        if not len(w):
            return
        sim = self.sim
        phys, act = sim.states[0].physics, sim.states[0].actuators
        nq, nqd = sim.model.joint_coord_count // sim.world_count, sim.model.joint_dof_count // sim.world_count
        for name, per, start in (("joint_q", nq, sim.index.free_q_start), ("joint_qd", nqd, sim.index.free_qd_start)):
            now = getattr(phys, name).numpy()
            idx = (start[w][:, None] + np.arange(per)[None, :]).ravel()
            now[idx] = snap[name][idx]
            getattr(phys, name).assign(now)
        for k in act.__dataclass_fields__:
            now = getattr(act, k).numpy()
            now[w] = snap[f"act:{k}"][w]
            getattr(act, k).assign(now)
        prev = sim.previous_command.numpy()
        prev[w] = snap["previous"][w]
        sim.previous_command.assign(prev)
        newton.eval_fk(sim.model, phys.joint_q, phys.joint_qd, phys)

    def _replay(self, flight: Flight, command: np.ndarray, speed: np.ndarray, voltage: np.ndarray,
                starts: np.ndarray, record: np.ndarray, free: np.ndarray, stops: np.ndarray,
                on_row: Callable[[np.ndarray, np.ndarray, str], None]) -> None:  # fmt: skip
        """Run ``len(starts)`` (<= world_count) worlds in lock step; world j is loaded at row ``starts[j]``
        (:meth:`_load`), steps rows ``starts[j]`` .. ``stops[j] - 1`` on the logged commands, and after each row
        r < ``free[j]`` its base is put back on the measured state of row r + 1 (:meth:`_force_base`): a
        *lead-in* that brings the states no log holds (tilt-arm angles and rates, wheel speeds and PI states,
        rotor speeds, previous command) to what the declared model reaches under the logged history. Worlds
        are aligned so that each reaches its ``record[j]`` row at the same step; a world waiting for its start
        is held at its loaded state. ``on_row(worlds, rows, phase)`` is called with phase "before" (state at
        the rows' start) and "after" (state at their end, before forcing) for active worlds with row >=
        ``record``."""
        sim = self.sim
        n = sim.world_count
        k = len(starts)
        pad = lambda a: np.concatenate([a, np.full(n - k, a[-1])])  # noqa: E731
        starts, record, free, stops = pad(starts), pad(record), pad(free), pad(stops)
        self._load(flight, starts, command, speed, voltage)
        loaded = self._snapshot()
        lead = record - starts
        offset = lead.max() - lead
        total = int((offset + stops - starts).max())
        real = np.arange(n) < k
        for i in range(total):
            row = starts + i - offset
            active = (i >= offset) & (row < stops)
            row = np.clip(row, starts, stops - 1)
            use = active & real & (row >= record)
            if use.any():
                on_row(np.flatnonzero(use), row[use], "before")
            sim.set_command(command[row])
            sim.params.supply_voltage.assign(voltage[row].astype(np.float32))
            sim.step()
            if use.any():
                on_row(np.flatnonzero(use), row[use], "after")
            self._restore(loaded, ~active)
            force = active & (row < free) & (row + 1 < stops)
            self._force_base(flight, np.minimum(row + 1, len(flight) - 1), force)

    def one_step(self, flight: Flight) -> dict[str, np.ndarray]:
        """Per row (n,): predicted "thrust" [N] (mass times body-z specific force over the next period), rotor
        "power" and "wheel_power" [W] at its end, "rotor_height" [m] (mean hub height above z = 0), "yaw_torque"
        [N*m] (the system's yaw inertia times the base's body-z angular acceleration over the period, from the
        row's measured rate) and "thrust_left"/"thrust_right" [N] (each rotor's thrust at the period's end);
        "wheel_force" [N] (mass times the body-x specific force over the period, in the logged attitude at its
        end, as the accelerometer sample covering it) and "wheel_normal_load" [N] (both wheels' quasi-static
        load m g - F_z at the period's end, F_z the rotors' vertical thrust: the wheel kernel's law, clipped at 0).

        Every row starts from its measured base state with the unlogged states (arm tilt angles and rates,
        wheels, rotor speeds) the declared model carries over from the logged history: each run is cut into
        chunks (one world each), run with the base forced back onto the log after every row, starting
        ``lead_in_s`` before the chunk (or at the run's start) so the chunk's first rows have a history too."""
        command = self.applied_commands(flight)
        speed = self.rotor_speeds(flight, command)
        voltage = _filled(flight.voltage, float(self.robot.reference_voltage[0]))
        n, sim = len(flight), self.sim
        keys = (
            "thrust",
            "power",
            "wheel_power",
            "rotor_height",
            "yaw_torque",
            "thrust_left",
            "thrust_right",
            "wheel_force",
            "wheel_normal_load",
        )
        out = {k: np.full(n, np.nan) for k in keys}
        arms = sim.index.arm_body.numpy()
        hub = np.asarray(self.robot.rotor_position, np.float64)
        lead = self._lead_rows()
        runs = flight.runs
        first_of_run = {int(r): int(np.flatnonzero(runs == r)[0]) for r in np.unique(runs)}
        size = max(int(math.ceil(n / sim.world_count)), 1)
        chunks = []  # (start, record, stop)
        for r in np.unique(runs):
            rows = np.flatnonzero(runs == r)
            for lo in range(0, len(rows), size):
                first, stop = rows[lo], rows[min(lo + size, len(rows)) - 1] + 1
                chunks.append((max(first_of_run[int(r)], first - lead), first, stop))
        v0 = np.zeros((sim.world_count, 3))

        def on_row(worlds: np.ndarray, rows: np.ndarray, phase: str) -> None:
            state = sim.states[0]
            if phase == "before":
                v0[worlds] = system_velocity(sim, state)[worlds]
                body_q = state.physics.body_q.numpy()
                for w, r in zip(worlds, rows, strict=True):
                    out["rotor_height"][r] = np.mean([_transform(body_q[arms[w, k]], hub[k])[2] for k in range(2)])
                return
            accel = (system_velocity(sim, state)[worlds] - v0[worlds]) / sim.control_dt + np.array([0.0, 0.0, GRAVITY])
            R = np.array([frames.quat_to_matrix(q) for q in flight.quaternion[rows]])
            out["thrust"][rows] = self.mass * np.einsum("ni,ni->n", R[:, :, 2], accel)
            act = state.actuators
            out["power"][rows] = act.rotor_power.numpy().sum(axis=1)[worlds]
            out["wheel_power"][rows] = act.wheel_power.numpy().sum(axis=1)[worlds]
            thrust = act.thrust.numpy()[worlds]
            out["thrust_left"][rows], out["thrust_right"][rows] = thrust[:, 0], thrust[:, 1]
            R_end = np.array([frames.quat_to_matrix(q) for q in flight.quaternion[np.minimum(rows + 1, n - 1)]])
            out["wheel_force"][rows] = self.mass * np.einsum("ni,ni->n", R_end[:, :, 0], accel)
            body_q = state.physics.body_q.numpy()
            lift = sum(thrust[:, k] * np.array([frames.quat_to_matrix(body_q[arms[w, k], 3:])[2, 2] for w in worlds])
                       for k in range(2))  # fmt: skip
            out["wheel_normal_load"][rows] = np.maximum(self.mass * GRAVITY - lift, 0.0)
            r_end = base_yaw_rate(state.physics, self.base[worlds])
            out["yaw_torque"][rows] = self.yaw_inertia * (r_end - flight.angular_velocity[rows, 2]) / sim.control_dt

        for lo in range(0, len(chunks), sim.world_count):
            s, rec, stop = (np.array(c) for c in zip(*chunks[lo : lo + sim.world_count], strict=True))
            self._replay(flight, command, speed, voltage, s, rec, stop, stop, on_row)
        return out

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
        and vertical velocity [m/s] over its rows (after the start), and its first row. Before the window
        the world runs a lead-in of ``lead_in_s`` (clipped at the run's start) with its base forced onto the
        log, so the window starts with the unlogged states of the logged history (see :meth:`_replay`)."""
        command = self.applied_commands(flight)
        speed = self.rotor_speeds(flight, command)
        voltage = _filled(flight.voltage, float(self.robot.reference_voltage[0]))
        wins = self.windows(flight)
        sim = self.sim
        lead = self._lead_rows()
        runs = flight.runs
        z_err, vz_err, first = np.full(len(wins), np.nan), np.full(len(wins), np.nan), np.zeros(len(wins), int)
        r_err, u_err = np.full(len(wins), np.nan), np.full(len(wins), np.nan)
        if not wins:
            return {"height_rmse": z_err, "vertical_speed_rmse": vz_err, "yaw_rate_rmse": r_err,
                    "forward_speed_rmse": u_err, "first_row": first}  # fmt: skip
        length = len(wins[0]) - 1
        for lo in range(0, len(wins), sim.world_count):
            batch = wins[lo : lo + sim.world_count]
            rec = np.array([w[0] for w in batch])
            stop = np.array([w[-1] for w in batch])
            run_first = np.array([np.flatnonzero(runs == runs[r])[0] for r in rec])
            start = np.maximum(run_first, rec - lead)
            dz = np.zeros((length, sim.world_count))
            dv = np.zeros((length, sim.world_count))
            dr = np.zeros((length, sim.world_count))
            du = np.zeros((length, sim.world_count))

            def on_row(worlds: np.ndarray, rows: np.ndarray, phase: str, rec: np.ndarray = rec, dz=dz, dv=dv,
                       dr=dr, du=du) -> None:  # fmt: skip
                if phase != "after":
                    return
                phys = sim.states[0].physics
                base = self.base[worlds]
                q, qd = phys.body_q.numpy()[base], phys.body_qd.numpy()[base]
                step = rows - rec[worlds]
                dz[step, worlds] = flight.position[rows + 1, 2] - q[:, 2]
                dv[step, worlds] = flight.velocity[rows + 1, 2] - qd[:, 2]
                dr[step, worlds] = flight.angular_velocity[rows + 1, 2] - base_yaw_rate(phys, base)
                heading = np.array([frames.quat_to_matrix(x)[:, 0] for x in flight.quaternion[rows + 1]])
                du[step, worlds] = np.einsum("ni,ni->n", heading, flight.velocity[rows + 1] - qd[:, :3])

            self._replay(flight, command, speed, voltage, start, rec, rec, stop, on_row)
            k = len(batch)
            z_err[lo : lo + k] = np.sqrt(np.mean(dz[:, :k] ** 2, axis=0))
            vz_err[lo : lo + k] = np.sqrt(np.mean(dv[:, :k] ** 2, axis=0))
            r_err[lo : lo + k] = np.sqrt(np.mean(dr[:, :k] ** 2, axis=0))
            u_err[lo : lo + k] = np.sqrt(np.mean(du[:, :k] ** 2, axis=0))
            first[lo : lo + k] = rec
        return {"height_rmse": z_err, "vertical_speed_rmse": vz_err, "yaw_rate_rmse": r_err,
                "forward_speed_rmse": u_err, "first_row": first}  # fmt: skip

    def _lead_rows(self) -> int:
        """Lead-in length in control periods (``ReplayConfig.lead_in_s``); in drive mode the whole run: the wheel
        PI integrals hold the history of the speed error since the run began (its start is the truth's: at rest
        with the integrals cleared), which a shorter lead-in would cut off."""
        if self.drive:
            return 1 << 30
        return int(round(self.config.lead_in_s / self.sim.control_dt))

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


def base_yaw_rate(physics, base: np.ndarray) -> np.ndarray:
    """(len(base),) [rad/s] body-z angular rate of the ``base`` bodies (what the autopilot's gyro reads)."""
    q = physics.body_q.numpy()[base].astype(np.float64)
    omega = physics.body_qd.numpy()[base, 3:].astype(np.float64)  # world frame
    return np.array([frames.quat_to_matrix(x[3:])[:, 2] @ w for x, w in zip(q, omega, strict=True)])


def yaw_inertia(sim: Simulator) -> float:
    """[kg*m^2] world 0's whole-robot moment of inertia about the base's body z axis through the robot's centre
    of mass, in the configuration of ``sim.states[0]`` (the arms and wheels turn about body y, so it changes
    with the arm tilt by the arms' own inertia only: < 1 % over the tilt range of the shipped asset)."""
    mass = sim.model.body_mass.numpy().astype(np.float64)
    per = len(mass) // sim.world_count
    body_q = sim.states[0].physics.body_q.numpy()[:per].astype(np.float64)
    inertia = sim.model.body_inertia.numpy()[:per].astype(np.float64)
    com_local = sim.model.body_com.numpy()[:per].astype(np.float64)
    base = int(sim.index.base_body.numpy()[0])
    z = frames.quat_to_matrix(body_q[base, 3:])[:, 2]
    coms = np.array([_transform(body_q[b], com_local[b]) for b in range(per)])
    centre = (mass[:per, None] * coms).sum(axis=0) / mass[:per].sum()
    total = 0.0
    for b in range(per):
        R = frames.quat_to_matrix(body_q[b, 3:])
        d = coms[b] - centre
        total += z @ (R @ inertia[b] @ R.T) @ z + mass[b] * (d @ d - (d @ z) ** 2)
    return float(total)


def label_regimes(flight: Flight, rest_height: float, clearance: float = 0.01, climb_speed: float = 0.1) -> np.ndarray:
    """ "ground" where the base is within ``clearance`` [m] of ``rest_height`` [m] (its height resting on the
    wheels on flat ground at z = 0), else "climbing" above ``climb_speed`` [m/s] upwards, else "airborne"."""
    z, vz = flight.position[:, 2], flight.velocity[:, 2]
    return np.where(z < rest_height + clearance, "ground", np.where(vz > climb_speed, "climbing", "airborne"))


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
    out = _filled(flight.voltage, default)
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
        out[rows] = fit + _filled(residual, 0.0)
    return out


def _filled(values: np.ndarray, default: float) -> np.ndarray:
    """Linear interpolation over NaNs (held at the ends); ``default`` if nothing is finite."""
    ok = np.isfinite(values)
    if not ok.any():
        return np.full(len(values), default)
    index = np.arange(len(values))
    return np.interp(index, index[ok], values[ok])


def _on_wheels(flight: Flight, rest_height: float, clearance: float) -> Flight:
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


def _transform(body_q: np.ndarray, point: np.ndarray) -> np.ndarray:
    return np.asarray(body_q[:3], np.float64) + frames.quat_to_matrix(np.asarray(body_q[3:], np.float64)) @ point


# -------------------------------------------------------------------------------------------------------
# datasets and analysis


def rotor_time_constant(replayer: Replayer, output: str) -> RotorTimeConstant:
    """The total-rotor-lag candidate on ``output`` ("thrust": the period mean of the thrust polynomial;
    "power": the rotor power polynomial at the period's end), with the replayer's declared time constant,
    kernel delay, physics step and PWM map: the rotor kernel's law, re-run on the host."""
    robot, params = replayer.robot, replayer.sim.params
    polynomial = robot.thrust_polynomial if output == "thrust" else robot.power_polynomial
    return RotorTimeConstant(
        output, declared=float(params.rotor_time_constant.numpy()[0]), delay=float(params.rotor_delay.numpy()[0]),
        physics_dt=replayer.config.physics_dt, decimation=replayer.sim.decimation,
        polynomial=tuple(tuple(float(c) for c in row) for row in polynomial), pwm_offset=float(robot.pwm_offset),
        pwm_gain=float(robot.pwm_gain), pwm_limits=tuple(float(x) for x in robot.pwm_limits),
        sample="mean" if output == "thrust" else "end",
    )  # fmt: skip


def thrust_library(replayer: Replayer | None = None) -> list[Effect]:
    """Candidates on the thrust output: supply voltage, rotor lag, command delay, ground effect. With a
    ``replayer`` the rotor lag is its total time constant through the rotor law (:class:`RotorTimeConstant`,
    needs the "rotor_target"/"rotor_history" columns); without, an extra lag in series (:class:`RotorLag`)."""
    lag = rotor_time_constant(replayer, "thrust") if replayer is not None else RotorLag("thrust")
    return [SupplyVoltage("thrust"), lag, CommandDelay("thrust"), GroundEffect("thrust")]


def power_library(replayer: Replayer | None = None) -> list[Effect]:
    """Candidates on the power output (as :func:`thrust_library`, the delay too through the rotor law:
    :class:`RotorCommandDelay`; without a replayer, shaft power ∝ speed³: lag power law 3)."""
    if replayer is None:
        return [SupplyVoltage("power"), RotorLag("power", power_law=3.0), CommandDelay("power")]
    # The power rows are the 10 Hz battery samples, five rows apart: CommandDelay's interpolation between rows
    # cannot delay them by 20 ms; RotorCommandDelay delays each row's command history instead.
    lag = rotor_time_constant(replayer, "power")
    return [SupplyVoltage("power"), lag, RotorCommandDelay(**{f.name: getattr(lag, f.name) for f in fields(lag)})]


def yaw_library(replayer: Replayer) -> list[Effect]:
    """Candidates on the yaw-torque output: the rotors' drag reaction torque, with the asset's spin directions,
    its basis the simulated sensitivity column "yaw_torque_sensitivity" (:func:`sensitivity`)."""
    spins = tuple(int(s) for s in replayer.robot.spin_direction)
    return [RotorDragTorque("yaw_torque", spins=spins, sensitivity=SENSITIVITIES["yaw_torque"][3])]


# Outputs fitted on a simulated sensitivity column: output -> (Replayer.set_model keyword and nominal key of the
# kernel term, its probe step, the column the effect's basis reads).
SENSITIVITIES = {
    "yaw_torque": ("drag_torque_coefficient", "drag_torque_coefficient", DRAG_PROBE, "yaw_torque_sensitivity"),
    "wheel_force": ("rolling_resistance", "wheel_rolling_resistance", ROLLING_PROBE, "wheel_force_sensitivity"),
}


def sensitivity(flight: Flight, replayer: Replayer, declared: np.ndarray, output: str) -> np.ndarray:
    """(n,) one-step ``output``'s change per unit of its kernel term (:data:`SENSITIVITIES`): a second one-step
    replay with the term raised by its probe step on top of the declared model (whose prediction is
    ``declared``), differenced. It carries what an analytic basis misses: for the yaw torque [N*m/m], the tilt
    servos' give and the tilted thrusts; for the wheel force [N per unit C_rr], the wheel PI's proportional
    action making up part of the resistance within a 20 ms period (the robot's reflected inertia over kp)."""
    term, nominal, probe, _ = SENSITIVITIES[output]
    replayer.set_model(**{term: float(np.mean(replayer.nominal[nominal])) + probe})
    try:
        probed = replayer.one_step(flight)[output]
    finally:
        replayer.set_model()
    return (probed - declared) / probe


def wheel_library(back_emf: BackEmfTorqueLimit | None = None) -> list[Effect]:
    """Candidates on the wheel-force output: rolling resistance (the wheel kernel's law), its basis the simulated
    sensitivity column "wheel_force_sensitivity" (:func:`sensitivity`), and, where the log saturates its wheel
    loop, the back-EMF torque limit on its response replays (:func:`back_emf_candidate`)."""
    out: list[Effect] = [RollingResistance("wheel_force", sensitivity=SENSITIVITIES["wheel_force"][3])]
    return out + ([back_emf] if back_emf is not None else [])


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


def back_emf_candidate(
    flight: Flight, replayer: Replayer, declared: np.ndarray, regimes: np.ndarray
) -> tuple[BackEmfTorqueLimit, dict[str, np.ndarray]] | None:
    """The back-EMF torque-limit candidate on the wheel force and its response columns [N] (n,), or None where
    fewer than MIN_SATURATED_ROWS rows saturate the wheel loop (:func:`saturated`: a torque limit shows nowhere
    else). The probes are (1 -+ BACK_EMF_SPREAD) b_0, b_0 = tau_s / the median |encoder speed| of the saturated
    rows; each is a one-step replay with that slope, less ``declared`` (the declared model's wheel force)."""
    radius = float(np.mean(replayer.wheel_radius))
    rows = saturated(flight, regimes, radius, replayer.applied_commands(flight))
    if rows.sum() < MIN_SATURATED_ROWS:
        return None
    stall = float(np.mean(replayer.robot.wheel_torque_limit))
    b0 = stall / float(np.median(np.abs(encoder_speed(flight, radius)[rows])))
    probes = (b0 * (1.0 - BACK_EMF_SPREAD), b0 * (1.0 + BACK_EMF_SPREAD))
    columns = {}
    try:
        for i, b in enumerate(probes):
            replayer.set_model(torque_speed_slope=b)
            columns[f"wheel_force_back_emf_{i}"] = replayer.one_step(flight)["wheel_force"] - declared
    finally:
        replayer.set_model()
    effect = BackEmfTorqueLimit("wheel_force", speed="wheel_speed", stall_torque=stall,
                                responses=tuple(columns), probes=probes)  # fmt: skip
    return effect, columns


def rolling_speed(flight: Flight, wheel_radius: float) -> np.ndarray:
    """(n,) [rad/s] the wheels' rolling rate if they roll without slip: the logged base velocity along its
    horizontal heading [m/s] over ``wheel_radius`` [m]."""
    R = np.array([frames.quat_to_matrix(q) for q in flight.quaternion])
    heading = R[:, :, 0] * np.array([1.0, 1.0, 0.0])
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-9)
    return np.einsum("ni,ni->n", heading, flight.velocity) / wheel_radius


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


def datasets(flight: Flight, predicted: dict[str, np.ndarray], regimes: np.ndarray, reference_voltage: float,
             mass: float, rotor_target: np.ndarray | None = None, history_rows: int = 50,
             yaw_inertia: float | None = None, control_dt: float | None = None,
             thrust_law: RotorTimeConstant | None = None, wheel_radius: float | None = None,
             ) -> dict[str, Dataset]:  # fmt: skip
    """Identification data: measured vs one-step predicted "thrust" [N] (airborne rows) and rotor "power" [W]
    (rows with a battery sample at t_{k+1}: V*I minus the declared wheel power, so that an effect on the
    rotors is not diluted by the wheel drives); the measurement of row k is the sample at k+1. With
    ``rotor_target`` (n, 2) [rad/s] (the rotor commands in force per row), the columns "rotor_target" and
    "rotor_history" (its ``history_rows`` rows before each row, :func:`rotor_history`) are added.

    With ``yaw_inertia`` [kg*m^2] and ``control_dt`` [s], also "yaw_torque" [N*m] on airborne rows: measured
    I (r_{k+1} - r_k) / dt from the gyro against the prediction's, with the per-rotor thrusts "thrust_left" and
    "thrust_right" [N] (the period mean: ``thrust_law``, the declared rotor law, times the kernel's ratio to it
    at the period's end; without a law, the end value) and their "thrust_difference". Only where the
    rotors' thrusts differ (standard deviation of the difference above MIN_THRUST_DIFFERENCE): with equal
    thrusts the counter-rotating rotors' drag torques cancel and no yaw effect of them can be seen.

    With ``wheel_radius`` [m], also "wheel_force" [N] on ground rows of a log that drives (:func:`drives`):
    measured m a_x from the accelerometer's body-x sample against the prediction's, with the columns
    "wheel_normal_load" [N] (the prediction's m g - F_z) and "wheel_speed" [rad/s] (:func:`rolling_speed`).
    The hops stand on the ground: no wheel output there (it would hold nothing a wheel effect could explain)."""
    n = len(flight)
    nxt = np.arange(1, n)
    same = flight.segment[nxt] == flight.segment[nxt - 1]
    rows = nxt[same] - 1
    voltage = row_voltage(flight, predicted["power"] + predicted["wheel_power"], reference_voltage)
    columns = {"time": flight.time, "voltage": voltage, "reference_voltage": np.full(n, reference_voltage),
               "rotor_height": predicted["rotor_height"]}  # fmt: skip
    if rotor_target is not None:
        columns["rotor_target"] = np.asarray(rotor_target, np.float64)
        columns["rotor_history"] = rotor_history(flight, columns["rotor_target"], history_rows)
    out = {}
    wheel_next = np.append(predicted["wheel_power"][:-1], np.nan)  # declared wheel power at each row's end
    measured = {"thrust": mass * flight.specific_force[:, 2], "power": flight.power - np.roll(wheel_next, 1)}
    targets = [("thrust", "N", regimes != "ground"), ("power", "W", np.ones(n, bool))]
    if yaw_inertia is not None and control_dt is not None and "yaw_torque" in predicted:
        law = thrust_law if thrust_law is not None and rotor_target is not None else None
        for k, side in enumerate(("left", "right")):
            end = predicted[f"thrust_{side}"]
            if law is None:
                columns[f"thrust_{side}"] = end
                continue
            # The kernel's end-of-period thrust carries the factors the rotor law lacks (supply voltage, thrust
            # scale, ground effect, arm tilt is not in it): scale the law's period mean by their ratio.
            mean = law.rotor_outputs(law.declared, columns["rotor_target"], columns["rotor_history"])[:, k]
            at_end = replace(law, sample="end").rotor_outputs(law.declared, columns["rotor_target"],
                                                              columns["rotor_history"])[:, k]  # fmt: skip
            columns[f"thrust_{side}"] = np.where(at_end > 1e-9, end * mean / np.maximum(at_end, 1e-9), end)
        columns["thrust_difference"] = columns["thrust_left"] - columns["thrust_right"]
        r = flight.angular_velocity[:, 2]
        measured["yaw_torque"] = yaw_inertia * (r - np.roll(r, 1)) / control_dt  # row k+1: the period k -> k+1
        keep = (regimes != "ground") & np.isfinite(columns["thrust_difference"])
        if keep.any() and np.std(columns["thrust_difference"][keep]) > MIN_THRUST_DIFFERENCE:
            targets.append(("yaw_torque", "N*m", keep))
    if wheel_radius is not None and "wheel_force" in predicted and drives(flight, regimes, wheel_radius):
        columns["wheel_normal_load"] = predicted["wheel_normal_load"]
        columns["wheel_speed"] = rolling_speed(flight, wheel_radius)
        measured["wheel_force"] = mass * flight.specific_force[:, 0]
        targets.append(("wheel_force", "N", regimes == "ground"))
    for output, unit, keep in targets:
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
    data: dict[str, Dataset] = field(default_factory=dict)  # output -> identification rows (plots)
    row_regimes: dict[str, np.ndarray] = field(default_factory=dict)  # output -> (n_rows,) regime per data row
    windows: dict[str, np.ndarray] = field(default_factory=dict)  # per window: "<metric>_before/_after", "regime"
    nominal: dict[str, float] = field(default_factory=dict)  # declared kernel terms (the asset's), SI units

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
            elif e.name == "rotor_lag" and "time_constant" not in terms:
                terms["time_constant"] = e.parameters["time_constant"]  # the total (RotorTimeConstant)
            elif e.name == "ground_effect":
                terms["ground_effect_radius"] = e.parameters["radius"]
            elif e.name == "rotor_drag_torque":
                terms["drag_torque_coefficient"] = e.parameters["drag_coefficient"]
            elif e.name == "rolling_resistance":
                terms["rolling_resistance"] = e.parameters["rolling_coefficient"]
            elif e.name == "back_emf_torque_limit":
                terms["torque_speed_slope"] = e.parameters["torque_speed_slope"]
    return terms


def analyse_flight(flight: Flight, replayer: Replayer) -> FlightAnalysis:
    """Replay ``flight`` with the declared model, identify what is missing, replay again with it.

    A log that drives on the ground (:func:`drives`) is replayed in drive mode (Replayer.drive): every row and
    window runs from its run's start with the base forced onto the log, so the wheel PI integrals carry the
    run's whole speed-error history, and the wheels are loaded rolling without slip; the other logs as before."""
    flight = split_segments(flight, replayer.config.segment_s)
    regimes = replayer.regimes(flight)
    replayer.drive = drives(flight, regimes, float(np.mean(replayer.wheel_radius)))
    try:
        return _analyse(flight, replayer, regimes)
    finally:
        replayer.drive = False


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


def _analyse(flight: Flight, replayer: Replayer, regimes: np.ndarray) -> FlightAnalysis:
    import time as _time

    cfg = replayer.config
    timings = {}
    logged = flight  # what the measurements come from
    if replayer.drive:  # what the replays force the base onto
        flight = fused_state(flight, cfg)
    replayer.set_model()
    t0 = _time.perf_counter()
    predicted = replayer.one_step(flight)
    timings["one_step"] = _time.perf_counter() - t0
    v_ref = float(replayer.robot.reference_voltage[0])
    target = np.abs(replayer.applied_commands(flight)[:, ROTOR : ROTOR + 2])
    history = int(round(ROTOR_HISTORY_S / replayer.sim.control_dt))
    data = datasets(logged, predicted, regimes, v_ref, replayer.mass, target, history,
                    yaw_inertia=replayer.yaw_inertia, control_dt=replayer.sim.control_dt,
                    thrust_law=rotor_time_constant(replayer, "thrust"),
                    wheel_radius=float(np.mean(replayer.wheel_radius)))  # fmt: skip
    for output, (*_, column) in SENSITIVITIES.items():
        if output not in data:
            continue
        t0 = _time.perf_counter()
        ds = data[output]
        rows = np.searchsorted(flight.time, ds.columns["time"])
        values = sensitivity(flight, replayer, predicted[output], output)[rows]
        data[output] = replace(ds, columns={**ds.columns, column: values})
        timings[f"{output}_sensitivity"] = _time.perf_counter() - t0
    back_emf = None
    if "wheel_force" in data:
        t0 = _time.perf_counter()
        back_emf = back_emf_candidate(flight, replayer, predicted["wheel_force"], regimes)
        if back_emf is not None:
            ds = data["wheel_force"]
            rows = np.searchsorted(flight.time, ds.columns["time"])
            extra = {name: values[rows] for name, values in back_emf[1].items()}
            data["wheel_force"] = replace(ds, columns={**ds.columns, **extra})
            timings["wheel_force_back_emf"] = _time.perf_counter() - t0
    t0 = _time.perf_counter()
    idents = {}
    for output, ds in data.items():
        if output == "yaw_torque":
            library, screened = yaw_library(replayer), ["thrust_difference", "rotor_height", "time"]
        elif output == "wheel_force":
            library = wheel_library(back_emf[0] if back_emf is not None else None)
            screened = ["wheel_speed", "wheel_normal_load", "time"]
        else:
            library = thrust_library(replayer) if output == "thrust" else power_library(replayer)
            screened = ["voltage", "rotor_height", "time"]
        idents[output] = identify(ds, library, regressors=screened, bootstrap=cfg.bootstrap, seed=cfg.seed)
    timings["identify"] = _time.perf_counter() - t0
    one, row_regimes = {}, {}
    for output, ident in idents.items():
        ds = data[output]
        row_regime = regimes[np.searchsorted(flight.time, ds.columns["time"])]
        row_regimes[output] = row_regime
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
        replayer.set_model(extra_delay=terms.get("extra_delay", 0.0), thrust_exponent=terms.get("thrust_exponent"),
                           power_exponent=terms.get("power_exponent"), time_constant=terms.get("time_constant"),
                           ground_effect_radius=terms.get("ground_effect_radius"),
                           drag_torque_coefficient=terms.get("drag_torque_coefficient"),
                           rolling_resistance=terms.get("rolling_resistance"),
                           torque_speed_slope=terms.get("torque_speed_slope"))  # fmt: skip
        ms_after = replayer.multi_step(flight)
        replayer.set_model()
    else:
        ms_after = ms_before
    timings["multi_step"] = _time.perf_counter() - t0
    win_regime = regimes[ms_before["first_row"]]
    metrics = [("height_rmse", "m"), ("vertical_speed_rmse", "m/s"), ("yaw_rate_rmse", "rad/s")]
    if replayer.drive:  # the base's speed along its heading [m/s]: what the wheel effects act on
        metrics.append(("forward_speed_rmse", "m/s"))
    for metric, unit in metrics:
        b, a = ms_before[metric], ms_after[metric]
        multi[metric] = {"unit": unit, "windows": len(b), "horizon_s": cfg.horizon_s,
                         "before": float(np.sqrt(np.mean(b**2))), "after": float(np.sqrt(np.mean(a**2))),
                         "per_regime": {g: (float(np.sqrt(np.mean(b[win_regime == g] ** 2))),
                                            float(np.sqrt(np.mean(a[win_regime == g] ** 2))))
                                        for g in REGIMES if np.any(win_regime == g)}}  # fmt: skip
    counts = {g: int(np.sum(regimes == g)) for g in REGIMES}
    windows = {"regime": win_regime, "first_row": ms_before["first_row"]}
    for metric, _ in metrics:
        windows[f"{metric}_before"], windows[f"{metric}_after"] = ms_before[metric], ms_after[metric]
    nominal = {k: float(v[0]) for k, v in replayer.nominal.items()}
    nominal["control_period"] = float(replayer.sim.control_dt)
    return FlightAnalysis(flight.source, idents, one, multi, counts, terms, list(flight.skipped), timings,
                          data=data, row_regimes=row_regimes, windows=windows, nominal=nominal)  # fmt: skip


def analyse_log(
    path: str | Path, config: ReplayConfig = ReplayConfig(), replayer: Replayer | None = None
) -> FlightAnalysis:
    """:func:`read_flight` then :func:`analyse_flight` (a new :class:`Replayer` unless one is given)."""
    try:
        flight = read_flight(path)
    except LogError as exc:
        raise ReplayError(str(exc)) from exc
    return analyse_flight(flight, replayer if replayer is not None else Replayer(config))
