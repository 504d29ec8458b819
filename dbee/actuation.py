"""Mappings shared by the task and the deployment runtime: policy action -> simulator command -> hardware
channels (SPEC §2 action mapping, eq. omegatopwm, eq. u_channels)."""

from __future__ import annotations

import math
from dataclasses import dataclass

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


ACTUATION_MODES = ("hybrid", "wheels_only", "propellers_only")
ACTION_GROUPS = {"wheels": (0, 1), "servos": (2, 3), "rotors": (4, 5)}  # policy action indices per group


def newly_enabled_actions(source_mode: str, mode: str) -> tuple[int, ...]:
    """Action indices that ``mode`` enables and ``source_mode`` held at their neutral: the outputs of a policy
    trained under ``source_mode`` that its training never shaped (e.g. the rotors and tilts of wheels-only)."""
    before, after = ActionMapping(mode=source_mode).enabled, ActionMapping(mode=mode).enabled
    groups = zip(ACTION_GROUPS.values(), before, after, strict=True)
    return tuple(i for group, was, now in groups if now and not was for i in group)


@dataclass(frozen=True)
class ActionMapping:
    """Scales of the action mapping (SPEC §2) and which actuator groups an actuation mode enables.

    Disabled groups hold a neutral: rotors at zero speed (1000 µs, no thrust), tilts at 0 rad, wheels at
    a zero speed reference under their PI loop (braked, as a motor driver holding zero speed would).
    """

    wheel_scale: float = 500.0  # [rad/s] per unit action
    tilt_scale: float = math.pi / 2  # [rad] per unit action
    rotor_scale: float = 500.0  # [rad/s] per unit action
    mode: str = "hybrid"

    def __post_init__(self) -> None:
        if self.mode not in ACTUATION_MODES:
            raise ValueError(f"ActionMapping.mode = {self.mode!r}: choose one of {ACTUATION_MODES}")

    @property
    def enabled(self) -> tuple[float, float, float]:
        """(wheels, servos, rotors) enable factors of the mode."""
        return {
            "hybrid": (1.0, 1.0, 1.0),
            "wheels_only": (1.0, 0.0, 0.0),
            "propellers_only": (0.0, 1.0, 1.0),
        }[self.mode]

    def command(self, action: np.ndarray) -> np.ndarray:
        """Host-side mapping, identical to ``dbee.kernels.actuation.action_to_command``, shape (..., 6)."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape[-1] != 6:
            raise ValueError(f"action has {action.shape[-1]} values in its last axis; expected 6")
        if not np.isfinite(action).all():
            raise ValueError("action holds NaN or inf; refusing to map it to actuator commands")
        a = np.clip(action, -1.0, 1.0)
        wheels, servos, rotors = self.enabled
        out = np.empty_like(a)
        out[..., 0] = rotors * self.rotor_scale * a[..., 4]
        out[..., 1] = -rotors * self.rotor_scale * a[..., 5]
        out[..., 2:4] = wheels * self.wheel_scale * a[..., 0:2]
        out[..., 4:6] = servos * self.tilt_scale * a[..., 2:4]
        return out
