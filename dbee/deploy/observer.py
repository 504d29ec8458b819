"""The observation on the robot, built by the task's own Warp kernels (CPU Warp, one world).

The robot has no height sensor and no contact sensor: as the paper did on hardware, the height scan,
the goal command and the wheel contact flags are computed from the measured base pose and a known
terrain map. :class:`ObservationBuilder` rebuilds the three simulator bodies those kernels read (base
and both wheels, placed from the base pose and :class:`~dbee.deploy.contract.RobotGeometry`) and
launches the same kernels in the same order as ``StairTask._observe``: ``goal_command``,
``wheel_contact``, ``height_scan`` (or ``height_ahead``), ``store_action``, ``assemble_observation``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from dbee.deploy.contract import RobotGeometry, SensingConfig
from dbee.deploy.frames import quat_to_matrix
from dbee.kernels.contact import wheel_contact
from dbee.kernels.goal import goal_command
from dbee.kernels.observation import assemble_observation
from dbee.kernels.statistics import store_action
from dbee.observation import ObservationLayout
from dbee.sensors import HeightScanner
from dbee.terrain import Terrain


@dataclass(frozen=True)
class RobotState:
    """The measured state the observation needs, in the simulator's frames (z up, body FLU).

    ``position`` [m] (3,): base body origin in the terrain map; ``quaternion`` (4,) (x, y, z, w): base
    attitude; ``velocity`` [m/s] (3,): base origin velocity in the map frame; ``angular_velocity`` [rad/s]
    (3,): in the body frame; ``wheel_speed`` [rad/s] (2,): encoder speeds (left, right) relative to the base.
    """

    position: np.ndarray
    quaternion: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    wheel_speed: np.ndarray

    def check(self) -> None:
        """Raise a clear error naming the first missing or non-finite field."""
        for name, size in (("position", 3), ("quaternion", 4), ("velocity", 3), ("angular_velocity", 3),
                           ("wheel_speed", 2)):  # fmt: skip
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (size,):
                raise ValueError(f"RobotState.{name} has shape {value.shape}; expected ({size},)")
            if not np.isfinite(value).all():
                raise ValueError(f"RobotState.{name} is not finite: {value.tolist()}")
        if abs(np.linalg.norm(self.quaternion) - 1.0) > 1e-3:
            raise ValueError(f"RobotState.quaternion {np.asarray(self.quaternion).tolist()} is not a unit quaternion")


class ObservationBuilder:
    """One world's observation from a :class:`RobotState`, shape (layout.size,) float32.

    Holds the wheel contact history between calls: call :meth:`build` once per control step, with
    ``restart=True`` on the first (a fresh history and a zero previous action, as at an episode start).
    """

    def __init__(
        self,
        layout: ObservationLayout,
        terrain: Terrain,
        goal: np.ndarray,
        geometry: RobotGeometry | None = None,
        sensing: SensingConfig | None = None,
        device: str = "cpu",
    ):
        """``geometry``, ``sensing``: the contract's (defaults: the shipped asset's and the task's defaults)."""
        geometry = geometry if geometry is not None else RobotGeometry()
        sensing = sensing if sensing is not None else SensingConfig()
        self.layout = layout
        self.geometry = geometry
        self.sensing = sensing
        self.device = wp.get_device(device)
        self.scanner = HeightScanner(terrain, 1, self.device, sensing.scan)
        dev = self.device
        self.body_q = wp.zeros(3, dtype=wp.transform, device=dev)  # base, left wheel, right wheel
        self.body_qd = wp.zeros(3, dtype=wp.spatial_vector, device=dev)
        self.base_body = wp.array([0], dtype=int, device=dev)
        self.wheel_body = wp.array(np.array([[1, 2]], np.int32), dtype=int, device=dev)
        self.wheel_radius = wp.array(np.asarray(geometry.wheel_radius, np.float32), dtype=float, device=dev)
        self.goal = wp.zeros(1, dtype=wp.vec3, device=dev)
        self.set_goal(goal)
        self.goal_cmd = wp.zeros((1, 3), dtype=float, device=dev)
        self.contact_bits = wp.zeros((1, 2), dtype=int, device=dev)
        self.wheel_flag = wp.zeros((1, 2), dtype=float, device=dev)
        self.wheel_speed = wp.zeros((1, 2), dtype=float, device=dev)
        self.action = wp.zeros((1, 6), dtype=float, device=dev)
        self.previous_action = wp.zeros((1, 6), dtype=float, device=dev)
        self.restart = wp.zeros(1, dtype=bool, device=dev)
        self.observation = wp.zeros((1, layout.size), dtype=float, device=dev)

    def set_goal(self, goal: np.ndarray) -> None:
        """The goal position [m] in the terrain map, (2,) or (3,) (z is not used)."""
        goal = np.asarray(goal, dtype=np.float32).ravel()
        if goal.shape not in ((2,), (3,)) or not np.isfinite(goal).all():
            raise ValueError(f"goal = {goal.tolist()}: give a finite (x, y) or (x, y, z) position in metres")
        self.goal.assign(np.array([[goal[0], goal[1], goal[2] if goal.size == 3 else 0.0]], np.float32))

    def bodies(self, state: RobotState) -> tuple[np.ndarray, np.ndarray]:
        """The simulator's ``body_q`` (3, 7) and ``body_qd`` (3, 6) rows that ``state`` implies: the base
        pose and its COM velocity (world frame), the wheel centres at the base's attitude."""
        R = quat_to_matrix(state.quaternion)
        p = np.asarray(state.position, dtype=np.float64)
        q = np.asarray(state.quaternion, dtype=np.float64)
        q = q / np.linalg.norm(q)
        omega_world = R @ np.asarray(state.angular_velocity, dtype=np.float64)
        v_com = np.asarray(state.velocity, dtype=np.float64) + np.cross(
            omega_world, R @ np.asarray(self.geometry.base_com)
        )
        body_q = np.zeros((3, 7))
        body_q[:, 3:] = q
        body_q[0, :3] = p
        for k in range(2):
            body_q[1 + k, :3] = p + R @ np.asarray(self.geometry.wheel_offsets[k])
        body_qd = np.zeros((3, 6))
        body_qd[0, :3] = v_com
        body_qd[0, 3:] = omega_world
        return body_q, body_qd

    def build(self, state: RobotState, previous_action: np.ndarray, restart: bool = False) -> np.ndarray:
        """The observation (layout.size,) float32 for ``state`` and the last action (6,) sent."""
        state.check()
        previous_action = np.asarray(previous_action, dtype=np.float32)
        if previous_action.shape != (6,):
            raise ValueError(f"previous_action has shape {previous_action.shape}; expected (6,)")
        if not np.isfinite(previous_action).all():
            raise ValueError("previous_action is not finite; pass the action that was last applied")
        body_q, body_qd = self.bodies(state)
        self.body_q.assign(body_q.astype(np.float32))
        self.body_qd.assign(body_qd.astype(np.float32))
        self.wheel_speed.assign(np.asarray(state.wheel_speed, np.float32).reshape(1, 2))
        self.action.assign(previous_action.reshape(1, 6))
        self.restart.assign(np.array([restart]))
        dev, s = self.device, self.sensing
        wp.launch(goal_command, dim=1, inputs=[self.body_q, self.base_body, self.goal, s.goal_eps],
                  outputs=[self.goal_cmd], device=dev)  # fmt: skip
        wp.launch(
            wheel_contact,
            dim=(1, 2),
            inputs=[self.scanner.mesh.id, self.body_q, self.wheel_body, self.wheel_radius, self.restart,
                    s.contact_margin, s.contact_history],
            outputs=[self.contact_bits, self.wheel_flag],
            device=dev,
        )  # fmt: skip
        if self.layout.variant == "scan6x6":
            heights = self.scanner.scan(self.body_q, self.base_body)
        else:
            heights = self.scanner.ahead(self.body_q, self.body_qd, self.base_body)
        wp.launch(store_action, dim=(1, 6), inputs=[self.action, self.restart], outputs=[self.previous_action],
                  device=dev)  # fmt: skip
        wp.launch(
            assemble_observation,
            dim=1,
            inputs=[self.body_q, self.body_qd, self.base_body, self.wheel_speed, self.wheel_flag, self.goal_cmd,
                    heights, self.previous_action, *self.layout.limits_args()],
            outputs=[self.observation],
            device=dev,
        )  # fmt: skip
        return self.observation.numpy()[0].copy()
