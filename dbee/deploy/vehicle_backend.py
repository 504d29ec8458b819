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


CELL_NOMINAL_V = 3.7  # [V] a LiPo cell's nominal voltage: packs are named by it (3S = 11.1 V, 6S = 22.2 V)
CELL_FULL_V = 4.2  # [V] a freshly charged LiPo cell (6S = 25.2 V full, SPEC §6)


@dataclass(frozen=True)
class PackSizing:
    """Capacity and internal resistance assumed for a LiPo pack of a given cell count, with the reason."""

    capacity_mah: float  # [mAh]
    resistance_per_cell: float  # [ohm]
    reason: str


# Assumed packs (neither robot's pack is measured: SPEC §6 gives the paper's robot's as 6S and nothing more).
PACK_SIZING = {
    # The 5-inch robot (0.38 kg, 11.1 V rotor fit, 20-100 W): a 5-inch quadcopter's usual 3S 1300 mAh, ~7 mOhm a
    # cell (the 20 mOhm this battery always had).
    3: PackSizing(1300.0, 0.02 / 3, "3S 1300 mAh, 5-inch-quadcopter class (assumed)"),
    # The paper's robot (3.22 kg, 22.2 V rotor fit, 200-700 W, ~717 W hovering on both rotors): 6S 5000 mAh is
    # 111 Wh, ~9 min of hover or ~30 min at 200 W, 32 A at hover = 6.5 C (a 25-50 C pack holds that), and weighs
    # ~0.75 kg, 23 % of the robot, the usual battery fraction of a multirotor; ~3.5 mOhm a cell (a new 5000 mAh
    # 35-50 C LiPo), 21 mOhm for the pack: 0.7 V (3 %) of sag at hover. An assumption: the pack is not measured.
    6: PackSizing(5000.0, 0.0035, "6S 5000 mAh for a 3.2 kg robot drawing 200-700 W (assumed)"),
}


def cells_for_voltage(nominal_voltage: float) -> int:
    """LiPo cell count whose nominal voltage (3.7 V a cell) is nearest ``nominal_voltage`` [V]."""
    return max(int(round(nominal_voltage / CELL_NOMINAL_V)), 1)


@dataclass(frozen=True)
class Battery:
    """A voltage source behind an internal resistance; current follows the power drawn, I = P / V.

    The defaults are the paper's robot's pack (6S, :data:`PACK_SIZING`); :meth:`for_robot` sizes the pack of the
    robot an asset describes. The open-circuit voltage holds over the flight (no discharge curve): the rotor
    polynomials hold at V_ref and the simulator's supply is V_ref, so the pack stands at its nominal voltage,
    not at the 4.2 V a cell of a fresh charge (CELL_FULL_V)."""

    open_circuit_voltage: float = 6 * CELL_NOMINAL_V  # [V] 22.2 V: the paper's robot's 6S pack, nominal
    internal_resistance: float = 6 * PACK_SIZING[6].resistance_per_cell  # [ohm] 21 mOhm, assumed (PACK_SIZING)
    capacity_mah: float = PACK_SIZING[6].capacity_mah  # [mAh] assumed pack size, for battery_remaining only
    cells: int = 6  # LiPo cells in series

    @classmethod
    def for_robot(cls, robot: RobotParams) -> Battery:
        """The pack of ``robot``: its rotors' dbee:rotor:referenceVoltage is the pack's nominal voltage (the rotor
        fit's supply: 22.2 V = 6S for the paper's robot, 11.1 V = 3S for the 5-inch one), the cell count that
        voltage names, capacity and resistance from :data:`PACK_SIZING` (a cell count not listed there takes the
        nearest listed one's capacity and per-cell resistance)."""
        return cls.for_voltage(float(np.mean(robot.reference_voltage)))

    @classmethod
    def for_voltage(cls, nominal_voltage: float, open_circuit_voltage: float | None = None) -> Battery:
        """The pack of nominal voltage ``nominal_voltage`` [V] (:meth:`for_robot`), standing at
        ``open_circuit_voltage`` [V] (default: the nominal voltage)."""
        cells = cells_for_voltage(nominal_voltage)
        sizing = PACK_SIZING[min(PACK_SIZING, key=lambda c: (abs(c - cells), c))]
        v0 = nominal_voltage if open_circuit_voltage is None else open_circuit_voltage
        return cls(float(v0), cells * sizing.resistance_per_cell, sizing.capacity_mah, cells)

    def operating_point(self, power_w: float) -> tuple[float, float]:
        """Terminal voltage [V] and current [A] at ``power_w`` [W]: V = (V0 + sqrt(V0^2 - 4 R P)) / 2.

        Beyond V0^2 / (4 R) (the most the pack can deliver: 5.9 kW for the 6S pack, 1.5 kW for the 3S one) the
        voltage stays at V0 / 2 and I = P / V still carries the model's power."""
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
