"""Mapping between the simulator's command and the hardware channels (shared by tasks and deployment)."""

from __future__ import annotations

import numpy as np

from dbee.asset import RobotParams


def rotor_speed_for_pwm(pwm: np.ndarray | float, robot: RobotParams) -> np.ndarray:
    """Rotor speed command [rad/s] that yields ``pwm`` [µs] through eq. omegatopwm (inverse of the map)."""
    pwm = np.clip(np.asarray(pwm, dtype=np.float64), *robot.pwm_limits)
    return (pwm - robot.pwm_offset) / robot.pwm_gain


def pwm_for_rotor_speed(rotor_speed: np.ndarray | float, robot: RobotParams) -> np.ndarray:
    """PWM [µs] = clip(offset + gain*|w|, min, max) (eq. omegatopwm)."""
    pwm = robot.pwm_offset + robot.pwm_gain * np.abs(np.asarray(rotor_speed, dtype=np.float64))
    return np.clip(pwm, *robot.pwm_limits)


def command_channels(command: np.ndarray, robot: RobotParams) -> np.ndarray:
    """The paper's command vector (eq. u_channels) from simulator commands, shape (..., 6).

    In: ``[rotor_speed_1, rotor_speed_2, wheel_ref_1, wheel_ref_2, tilt_ref_1, tilt_ref_2]`` [rad/s, rad].
    Out: ``[pwm_1, pwm_2, wheel_ref_1, wheel_ref_2, tilt_ref_1, tilt_ref_2]`` [µs, rad/s, rad].
    """
    command = np.asarray(command, dtype=np.float64)
    if command.shape[-1] != 6:
        raise ValueError(f"command has {command.shape[-1]} channels in its last axis; expected 6")
    out = command.copy()
    out[..., :2] = pwm_for_rotor_speed(command[..., :2], robot)
    return out
