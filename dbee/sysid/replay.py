"""Replay flight logs through the simulator: one-step residuals, multi-step (free simulation) error.

A :class:`dbee.sysid.flight.Flight` (a flight log on one clock, :func:`dbee.sysid.flight.read_flight`) is
replayed by a :class:`Replayer`, two predictions, both by the simulator (:class:`dbee.sim.Simulator`, worlds in
parallel):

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
(:func:`dbee.sysid.flight.row_voltage`), since the load changes every control period.

The flight table, regimes and log-side helpers are :mod:`dbee.sysid.flight`; identifying effects from the
replays (replay -> identify -> replay again) is :mod:`dbee.sysid.analysis`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import newton
import numpy as np

from dbee.deploy import frames
from dbee.sim import DEFAULT_ASSET, ROTOR, SimConfig, Simulator
from dbee.sysid.flight import GRAVITY, Flight, ReplayError, fill_gaps, label_regimes, settled_on_wheels

# [s] coarsest physics step at which the shipped asset's tilt-servo loop is numerically sound: at 5e-3 s the
# servo (kp 0.5 N*m/rad, kd 0.005 N*m*s/rad on a ~1e-5 kg*m^2 arm) falls into a torque-saturated limit cycle
# once disturbed (tilt ~0.08 rad, rate ~30 rad/s at every control sample), measured at 2.5e-3 and 1e-3 s: none.
# That chatter is chaotic and no log holds it, so a replay or truth run at a coarser step disagrees with
# itself by ~0.08 m / 0.8 m/s over 0.4 s windows and biases thrust identification (the arms tilt the thrust).
MAX_PHYSICS_DT = 2.5e-3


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
    # Sensor noise the drive replay's state estimate (flight.fused_state) weighs the logged signals by: standard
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
        # Drive mode (analyse_flight switches it on for logs that drive on the ground, flight.drives): every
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
            settled = settled_on_wheels(flight, self.rest_height, self.config.ground_clearance)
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
        voltage = fill_gaps(flight.voltage, float(self.robot.reference_voltage[0]))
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
        voltage = fill_gaps(flight.voltage, float(self.robot.reference_voltage[0]))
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
        """(n,) regime label per row (:func:`dbee.sysid.flight.label_regimes`)."""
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


def _transform(body_q: np.ndarray, point: np.ndarray) -> np.ndarray:
    return np.asarray(body_q[:3], np.float64) + frames.quat_to_matrix(np.asarray(body_q[3:], np.float64)) @ point
