"""Simulator commands <-> RC channel values [µs] on ArduPilot outputs set to RC passthrough.

ArduPilot ignores SET_ACTUATOR_CONTROL_TARGET, so the runtime writes each of the six commands as an RC
channel value with RC_CHANNELS_OVERRIDE, and each output copies one RC channel (SERVOn_FUNCTION =
RCINn). The maps, all linear and explicit (:class:`PassthroughMap`):

* rotors: eq. omegatopwm, ``pwm = clip(offset + gain |w_p|, 1000, 2000)`` µs, the asset's PWM map
  (:func:`dbee.actuation.pwm_for_rotor_speed`); the ESC takes the value directly.
* tilt servos: ``pwm = centre + k * sigma`` with ``k = 500 µs / (pi/2 rad) = 318.3 µs/rad`` and centre
  1500 µs: the action's whole tilt range, +-pi/2 rad (SPEC §2), fills the standard 1000-2000 µs range,
  which every RC input and SERVOn_MIN/MAX accept. It assumes a 180-degree digital servo programmed to
  +-90 degrees over 1000-2000 µs; measure your servo and linkage and set both per servo (a negative
  ``k`` for a mirrored mount).
* wheels: a motor driver in speed mode, ``pwm = 1500 + 500 * w_ref / 500 rad/s``: the action's wheel
  range (+-500 rad/s, SPEC §2) over 1000-2000 µs, so every action is representable. The price is a
  resolution of 1 rad/s per µs (3 cm/s at the 3 cm wheel radius); a driver with a smaller full scale
  gets finer steps and saturates the larger references.

RC values are integers, so a command round-trips to within half a µs of its map (exactly on the µs grid).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from dbee.asset import RobotParams

COMMAND_NAMES = ("rotor_speed_1", "rotor_speed_2", "wheel_ref_1", "wheel_ref_2", "tilt_ref_1", "tilt_ref_2")
COMMAND_UNITS = ("rad/s", "rad/s", "rad/s", "rad/s", "rad", "rad")
NO_PULSE = 0  # [µs] an output that sends no pulse (ArduPilot writes 0 for an RC input it has never seen)


@dataclass(frozen=True)
class PassthroughMap:
    """Parameters of the command -> RC value maps; per-pair tuples are (left/1, right/2)."""

    # RC channel (1-based) of [rotor_1, rotor_2, wheel_1, wheel_2, tilt_1, tilt_2]; output n copies RC n.
    rc_channels: tuple[int, int, int, int, int, int] = (1, 2, 3, 4, 5, 6)
    pwm_offset: float = 1000.0  # [µs] rotor PWM at zero speed (asset: dbee:rotor:pwmOffset)
    pwm_gain: float = 2.0  # [µs s/rad] (asset: dbee:rotor:pwmGain)
    pwm_limits: tuple[float, float] = (1000.0, 2000.0)  # [µs] ESC range (asset: dbee:rotor:pwmLimits)
    # Sign of each rotor's simulator speed command: rotor 2 counter-rotates (SPEC §2, w_p2 = -500 a_R^p).
    rotor_sign: tuple[float, float] = (1.0, -1.0)
    servo_center: tuple[float, float] = (1500.0, 1500.0)  # [µs] at tilt 0 rad (arm along the body z axis)
    servo_gain: tuple[float, float] = (500.0 / (math.pi / 2), 500.0 / (math.pi / 2))  # [µs/rad], see above
    servo_limits: tuple[float, float] = (1000.0, 2000.0)  # [µs]
    wheel_center: float = 1500.0  # [µs] zero speed reference
    wheel_full_scale: float = 500.0  # [rad/s] reference at wheel_center +- wheel_half_range
    wheel_half_range: float = 500.0  # [µs]

    def __post_init__(self) -> None:
        if len(self.rc_channels) != 6 or len(set(self.rc_channels)) != 6:
            raise ValueError(f"PassthroughMap.rc_channels = {self.rc_channels}: need six distinct RC channels")
        if not all(1 <= c <= 18 for c in self.rc_channels):
            raise ValueError(f"PassthroughMap.rc_channels = {self.rc_channels}: RC_CHANNELS_OVERRIDE has channels 1-18")
        if self.pwm_gain <= 0.0 or self.wheel_full_scale <= 0.0 or any(g == 0.0 for g in self.servo_gain):
            raise ValueError("PassthroughMap: pwm_gain, wheel_full_scale and servo_gain must be non-zero (positive)")

    @staticmethod
    def from_robot(robot: RobotParams, **overrides) -> PassthroughMap:
        """The map with the rotor PWM law of ``robot`` (the asset the policy was trained on)."""
        values = dict(pwm_offset=robot.pwm_offset, pwm_gain=robot.pwm_gain, pwm_limits=tuple(robot.pwm_limits))
        values.update(overrides)
        return PassthroughMap(**values)

    @property
    def wheel_gain(self) -> float:
        """[µs s/rad] RC value per rad/s of wheel speed reference."""
        return self.wheel_half_range / self.wheel_full_scale

    def to_pwm(self, command: np.ndarray) -> np.ndarray:
        """RC values [µs] (6,) int, in command order, from a simulator command (6,) [rad/s, rad/s, rad]."""
        c = np.asarray(command, dtype=np.float64)
        if c.shape != (6,):
            raise ValueError(f"command has shape {c.shape}; expected (6,) = {COMMAND_NAMES}")
        if not np.isfinite(c).all():
            raise ValueError(f"command {COMMAND_NAMES[int(np.argmax(~np.isfinite(c)))]} is not finite")
        out = np.empty(6)
        out[0:2] = np.clip(self.pwm_offset + self.pwm_gain * np.abs(c[0:2]), *self.pwm_limits)
        out[2:4] = np.clip(self.wheel_center + self.wheel_gain * c[2:4], *self._wheel_limits())
        out[4:6] = np.clip(np.asarray(self.servo_center) + np.asarray(self.servo_gain) * c[4:6], *self.servo_limits)
        return np.rint(out).astype(np.int64)

    def to_command(self, pwm: np.ndarray) -> np.ndarray:
        """Simulator command (6,) from RC values [µs] (6,) in command order: the inverse of :meth:`to_pwm`
        (what the vehicle applies). A value of 0 (no pulse) gives that actuator's neutral."""
        p = np.asarray(pwm, dtype=np.float64)
        if p.shape != (6,):
            raise ValueError(f"pwm has shape {p.shape}; expected (6,) in command order {COMMAND_NAMES}")
        neutral = self.neutral_pwm().astype(np.float64)
        p = np.where(p == NO_PULSE, neutral, p)
        out = np.empty(6)
        rotor = (np.clip(p[0:2], *self.pwm_limits) - self.pwm_offset) / self.pwm_gain
        out[0:2] = np.maximum(rotor, 0.0) * np.asarray(self.rotor_sign)
        out[2:4] = (np.clip(p[2:4], *self._wheel_limits()) - self.wheel_center) / self.wheel_gain
        out[4:6] = (np.clip(p[4:6], *self.servo_limits) - np.asarray(self.servo_center)) / np.asarray(self.servo_gain)
        return out

    def neutral_pwm(self) -> np.ndarray:
        """The failsafe values [µs] (6,) int: propellers idle, wheels at zero speed, tilts at 0 rad."""
        return self.to_pwm(np.zeros(6))

    def _wheel_limits(self) -> tuple[float, float]:
        return (self.wheel_center - self.wheel_half_range, self.wheel_center + self.wheel_half_range)

    def describe(self) -> dict:
        """The maps as plain data with their formulas (for policy.json)."""
        return {
            **asdict(self),
            "order": list(COMMAND_NAMES),
            "units": list(COMMAND_UNITS),
            "neutral_pwm": self.neutral_pwm().tolist(),
            "formulas": {
                "rotor": "pwm = clip(pwm_offset + pwm_gain*|rotor_speed|, pwm_limits) [us]",
                "wheel": "pwm = clip(wheel_center + wheel_half_range*wheel_ref/wheel_full_scale, center -+ half_range)",
                "tilt": "pwm = clip(servo_center + servo_gain*tilt_ref, servo_limits) [us], tilt in rad",
                "rounding": "nearest integer us",
            },
        }
