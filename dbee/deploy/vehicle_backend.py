"""What sits behind the simulated vehicle's MAVLink endpoint: the physics and the battery.

* :class:`NewtonBackend`: the dbee Newton simulation (one world, CPU or CUDA) on a terrain map;
* :class:`StaticBackend`: the robot on a test stand (base fixed, wheels spinning free at their
  reference, the same power model), for protocol tests and real-time loop timing, where Newton on a
  shared 2-core CPU cannot keep up with real time;
* :class:`Battery`: the supply the power model draws from, for BATTERY_STATUS and SYS_STATUS.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbee.asset import RobotParams, load_robot_params, open_stage
from dbee.calibration import PWM_CENTER, PWM_HALF_RANGE
from dbee.deploy.contract import DEFAULT_ASSET, RobotGeometry
from dbee.deploy.frames import quat_to_matrix
from dbee.terrain import Terrain, write_usd

GRAVITY = np.array([0.0, 0.0, -9.81])  # [m/s^2] the simulator's


@dataclass(frozen=True)
class VehicleState:
    """One instant of the vehicle, simulator frames (z up, body FLU), base origin quantities."""

    time_s: float
    position: np.ndarray  # [m] (3,)
    quaternion: np.ndarray  # (4,) x, y, z, w
    velocity: np.ndarray  # [m/s] (3,) base origin, world frame
    angular_velocity: np.ndarray  # [rad/s] (3,) body frame
    specific_force: np.ndarray  # [m/s^2] (3,) body frame, what an accelerometer reads
    wheel_angle: np.ndarray  # [rad] (2,) encoder angles relative to the base
    wheel_speed: np.ndarray  # [rad/s] (2,) instantaneous
    power_w: float  # [W] electrical, rotors + wheels
    energy_j: float  # [J] since reset


@dataclass(frozen=True)
class Battery:
    """A voltage source behind an internal resistance; current follows the power drawn, I = P / V."""

    open_circuit_voltage: float = 11.1  # [V] the bench supply the power polynomials were fitted at (3S, 11.1 V)
    internal_resistance: float = 0.02  # [ohm] assumed: a 3S LiPo of ~7 mOhm per cell
    capacity_mah: float = 1300.0  # [mAh] assumed pack size, for battery_remaining only

    def operating_point(self, power_w: float) -> tuple[float, float]:
        """Terminal voltage [V] and current [A] at ``power_w`` [W]: V = (V0 + sqrt(V0^2 - 4 R P)) / 2."""
        v0, r = self.open_circuit_voltage, self.internal_resistance
        disc = max(v0 * v0 - 4.0 * r * max(power_w, 0.0), 0.0)
        voltage = 0.5 * (v0 + math.sqrt(disc)) if r > 0.0 else v0
        return voltage, max(power_w, 0.0) / voltage


def _power(robot: RobotParams, pwm: np.ndarray, wheel_ref: np.ndarray) -> float:
    """The power kernel's model on the host: P_poly(pwm) per rotor + P_rpm(|w_ref|) per wheel [W] (capped at
    the asset's dbee:wheel:powerSpeedLimit where authored)."""
    total = 0.0
    for k in range(2):
        x = (pwm[k] - PWM_CENTER) / PWM_HALF_RANGE
        total += max(float(np.polyval(robot.power_polynomial[k], x)), 0.0)
        rpm = 60.0 / (2.0 * math.pi) * abs(wheel_ref[k])
        if robot.wheel_power_speed_limit[k] > 0.0:
            rpm = min(rpm, robot.wheel_power_speed_limit[k])
        total += max(float(np.polyval(robot.wheel_power_polynomial[k], rpm)), 0.0)
    return total


class StaticBackend:
    """The robot on a stand at ``position`` [m] with attitude ``quaternion``: wheels turn at their reference."""

    def __init__(self, position=(0.0, 0.0, 0.03), quaternion=(0.0, 0.0, 0.0, 1.0), control_dt: float = 0.02,
                 asset: Path = DEFAULT_ASSET):  # fmt: skip
        self.robot = load_robot_params(open_stage(asset))
        self.control_dt = control_dt
        self._pose = (np.asarray(position, np.float64), np.asarray(quaternion, np.float64))
        self.reset()

    def reset(self) -> None:
        self.t = 0.0
        self.command = np.zeros(6)
        self.wheel_angle = np.zeros(2)
        self.energy = 0.0

    def apply(self, command: np.ndarray) -> None:
        self.command = np.asarray(command, dtype=np.float64).copy()

    def step(self) -> None:
        self.wheel_angle += self.command[2:4] * self.control_dt
        self.energy += self._power() * self.control_dt
        self.t += self.control_dt

    def _power(self) -> float:
        r = self.robot
        pwm = np.clip(r.pwm_offset + r.pwm_gain * np.abs(self.command[0:2]), *r.pwm_limits)
        return _power(r, pwm, self.command[2:4])

    def state(self) -> VehicleState:
        p, q = self._pose
        R = quat_to_matrix(q)
        return VehicleState(self.t, p.copy(), q.copy(), np.zeros(3), np.zeros(3), R.T @ -GRAVITY,
                            self.wheel_angle.copy(), self.command[2:4].copy(), self._power(), self.energy)  # fmt: skip


class NewtonBackend:
    """One world of :class:`dbee.sim.Simulator` on ``terrain``, spawned at rest on the terrain's spawn
    point facing +x (as the task's stair episodes start). ``sim``: drive an existing simulator's world 0
    instead (tests compare against a task that owns one)."""

    def __init__(self, terrain: Terrain | None = None, physics_dt: float = 1.0e-3, device: str = "cpu",
                 asset: Path = DEFAULT_ASSET, spawn_clearance: float = 0.015, sim=None,  # [m] the task's
                 terrain_dir: Path | None = None):  # fmt: skip
        from dbee.sim import SimConfig, Simulator

        if sim is None:
            if terrain is None:
                raise ValueError("NewtonBackend needs a terrain (dbee.deploy.terrain_map.TerrainSpec.build()) or a sim")
            folder = Path(terrain_dir) if terrain_dir is not None else Path(tempfile.mkdtemp(prefix="dbee-vehicle-"))
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{terrain.name}.usda"
            write_usd(terrain, path)
            sim = Simulator(SimConfig(world_count=1, device=device, physics_dt=physics_dt, terrain=path, asset=asset))
        self.sim = sim
        self.terrain = terrain
        self.robot = sim.robot
        self.control_dt = sim.control_dt
        self.geometry = RobotGeometry.from_asset(sim.config.asset)
        model = sim.model
        self.base = int(sim.index.base_body.numpy()[0])
        self.com = model.body_com.numpy()[self.base].astype(np.float64)
        labels = list(model.joint_label)
        q_start = model.joint_q_start.numpy()
        self.wheel_q = []
        for side in ("left", "right"):
            j = next(i for i, label in enumerate(labels) if label.endswith(f"/{side}_wheel_joint"))
            self.wheel_q.append(int(q_start[j]))
        q0 = sim.index.free_q_start[0]
        self.rest_height = float(model.joint_q.numpy()[q0 + 2]) + spawn_clearance
        self.spawn = np.zeros(3) if terrain is None else np.asarray(terrain.spawn, np.float64)
        self._owned = terrain is not None
        self.t = 0.0
        self._v_prev = None
        if self._owned:
            self.reset()

    def reset(self) -> None:
        self.sim.reset(base_position=self.spawn + np.array([0.0, 0.0, self.rest_height]))
        self.t = 0.0
        self._v_prev = None

    def apply(self, command: np.ndarray) -> None:
        cmd = np.tile(np.asarray(command, np.float32), (self.sim.world_count, 1))
        self.sim.set_command(cmd)

    def step(self) -> None:
        """One control period; raises :class:`dbee.sim.SimulationError` if the physics diverged."""
        self._v_prev = self._com_velocity()
        self.sim.step()
        self.sim.check_finite()
        self.t += self.control_dt

    def _com_velocity(self) -> np.ndarray:
        return self.sim.state.physics.body_qd.numpy()[self.base, :3].astype(np.float64)

    def state(self) -> VehicleState:
        phys, act = self.sim.state.physics, self.sim.state.actuators
        body_q = phys.body_q.numpy()[self.base].astype(np.float64)
        body_qd = phys.body_qd.numpy()[self.base].astype(np.float64)
        p, q = body_q[:3], body_q[3:]
        R = quat_to_matrix(q)
        omega_world = body_qd[3:]
        v_origin = body_qd[:3] - np.cross(omega_world, R @ self.com)  # body_qd holds the COM velocity
        accel = np.zeros(3) if self._v_prev is None else (body_qd[:3] - self._v_prev) / self.control_dt
        joint_q = phys.joint_q.numpy()
        power = float(act.rotor_power.numpy()[0].sum() + act.wheel_power.numpy()[0].sum())
        return VehicleState(
            time_s=self.t, position=p, quaternion=q / np.linalg.norm(q), velocity=v_origin,
            angular_velocity=R.T @ omega_world, specific_force=R.T @ (accel - GRAVITY),
            wheel_angle=np.array([joint_q[i] for i in self.wheel_q], np.float64),
            wheel_speed=act.wheel_speed.numpy()[0].astype(np.float64), power_w=power,
            energy_j=float(act.energy.numpy()[0]),
        )  # fmt: skip
