"""Frame conventions between the simulator and ArduPilot's MAVLink telemetry.

The simulator (and the terrain map) is z-up with the body frame x forward, y left, z up (FLU); its world
frame is taken as x north, y west, z up (NWU) over the estimator's local origin. ArduPilot reports NED
world and FRD body quantities. Both pairs differ by a half turn about x, ``S = diag(1, -1, -1)``:

    p_sim = S p_ned,   v_sim = S v_ned,   omega_flu = S omega_frd,   R_sim = S R_ned S

so roll is unchanged and pitch and yaw change sign (an FRD pitch-up is a negative rotation about FLU +y).
Quaternions are (x, y, z, w) as in Warp and Newton. All functions take and return float64 arrays.
"""

from __future__ import annotations

import numpy as np

S = np.diag([1.0, -1.0, -1.0])  # NED <-> NWU and FRD <-> FLU


def flip(vector: np.ndarray) -> np.ndarray:
    """``S v``: an NED/FRD vector in the simulator's NWU/FLU frame, or back (S is its own inverse), shape (..., 3)."""
    return np.asarray(vector, dtype=np.float64) * np.array([1.0, -1.0, -1.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the unit quaternion ``q`` = (x, y, z, w)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) with w >= 0 of the rotation matrix ``R`` (3, 3) (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0.0 else q


def euler_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX (yaw, pitch, roll) Euler angles [rad] -> rotation matrix (3, 3), ArduPilot's convention."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_euler(R: np.ndarray) -> tuple[float, float, float]:
    """Rotation matrix (3, 3) -> ZYX Euler angles (roll, pitch, yaw) [rad], pitch in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=np.float64)
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def sim_quat_from_ned_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Simulator base quaternion (x, y, z, w) from ArduPilot's ATTITUDE roll, pitch, yaw [rad] (FRD in NED)."""
    return matrix_to_quat(S @ euler_to_matrix(roll, pitch, yaw) @ S)


def ned_euler_from_sim_quat(q: np.ndarray) -> tuple[float, float, float]:
    """ArduPilot's (roll, pitch, yaw) [rad] of the simulator base quaternion ``q`` (x, y, z, w)."""
    return matrix_to_euler(S @ quat_to_matrix(q) @ S)


def sim_quat_from_ned_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """Simulator quaternion (x, y, z, w) from a MAVLink NED/FRD quaternion (w, x, y, z), as ODOMETRY sends."""
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64)
    return matrix_to_quat(S @ quat_to_matrix(np.array([x, y, z, w])) @ S)


def pitch_down_positive(q: np.ndarray) -> float:
    """The baseline's pitch [rad] of a simulator quaternion: rotation about body +y, positive nose-down,
    ``atan2(g_x, -g_z)`` of the projected gravity (dbee.baseline.pitch_from_gravity)."""
    g = quat_to_matrix(q).T @ np.array([0.0, 0.0, -1.0])
    return float(np.arctan2(g[0], -g[2]))
