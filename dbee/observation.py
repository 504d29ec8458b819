"""The observation layout (SPEC §2), declared once for the task, export and the deployment runtime.

Default (58 values): wheel speeds, body-frame linear and angular velocity, projected gravity, wheel
contact flags, goal command, the 6x6 height scan, previous action. The paper states 23 values, which is
its variant with one speed-aligned terrain height instead of the scan; both are supported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObservationTerm:
    """One named block of the observation vector."""

    name: str
    size: int
    unit: str
    source: str  # where the value comes from on the robot (deployment reads this)


_COMMON_HEAD = (
    ObservationTerm("wheel_speed", 2, "rad/s", "wheel encoders (left, right), relative to the base"),
    ObservationTerm("base_linear_velocity", 3, "m/s", "base velocity in the body frame (motion capture / EKF)"),
    ObservationTerm("base_angular_velocity", 3, "rad/s", "base angular velocity in the body frame (gyro)"),
    ObservationTerm("projected_gravity", 3, "-", "unit gravity direction in the body frame (attitude)"),
    ObservationTerm("wheel_contact", 2, "-", "1 if the wheel came within 5 mm of the terrain in the last 3 steps"),
    ObservationTerm("goal_command", 3, "-, -, -", "(d_x^B, d_y^B, sin(alpha)) from pose and goal"),
)


@dataclass(frozen=True)
class ObservationLimits:
    """Full-scale ranges of the measured observation terms: each component is clamped to +-limit in the task,
    the differentiable task and the deployment runtime alike (kernels/observation.py).

    Why: a simulated contact blow-up can report a finite but unphysical state (base angular speeds of thousands
    of rad/s). One such sample in PPO's running observation normaliser inflates that term's standard deviation
    for the rest of the run and drowns the real signal: on 2026-12-21 (H100) the hybrid run's angular-velocity
    std grew from 43-98 rad/s to 584-1072 rad/s within 21 iterations while its success fell from 0.67 to 0.01
    (docs/notebook/2026-12-24.md, "Observation outliers"). A real sensor saturates; so does the observation.
    """

    wheel_speed: float = 600.0  # [rad/s] 1.2x the 500 rad/s the largest wheel action asks for (ActionMapping)
    # [m/s] 3.3x the reward's 3 m/s speed limit: faster than the robot flies or drives; above it, a blow-up
    linear_speed: float = 10.0
    # [rad/s] 2000 deg/s, the full-scale range of the gyros on ArduPilot flight controllers (ICM-42688,
    # ICM-20602, MPU6000 at their widest setting): the real robot never reads more
    angular_speed: float = 34.9

    def __post_init__(self) -> None:
        for name in ("wheel_speed", "linear_speed", "angular_speed"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ObservationLimits.{name} = {getattr(self, name)}: must be a positive range")

    def of(self, term: str) -> float | None:
        """The limit of observation term ``term`` [its unit], or None where the term is not clamped."""
        limit = {"wheel_speed": self.wheel_speed, "base_linear_velocity": self.linear_speed,
                 "base_angular_velocity": self.angular_speed}.get(term)  # fmt: skip
        return limit if limit is not None and math.isfinite(limit) else None


SENSOR_LIMITS = ObservationLimits()
"""The limits observations are assembled with (not yet a per-robot setting)."""

NO_LIMITS = ObservationLimits(math.inf, math.inf, math.inf)
"""No clamping: ``ObservationLayout(saturate=False)``, the ablation of docs/notebook/2026-12-24.md ("Observation
outliers")."""

_NOISY_TERMS = ("wheel_speed", "base_linear_velocity", "base_angular_velocity", "projected_gravity")


@dataclass(frozen=True)
class TermNoise:
    """The sensing error of one observation term, in that term's own unit: ``white`` is the half-width of a uniform
    draw added at every control step, ``bias`` the half-width of a uniform offset drawn once per episode."""

    white: float = 0.0
    bias: float = 0.0


@dataclass(frozen=True)
class SensingNoise:
    """The paper randomises "dynamics and sensing parameters" (SPEC §2) and gives no ranges, so these are Isaac Lab's
    (its locomotion velocity task's additive uniform observation noise, ``velocity_env_cfg.py``), the nearest
    published recipe for a sim-to-real locomotion policy; the biases and the delay are assumptions, each with its
    reason. Terms not listed (contact flags, goal command, previous action) are exact: flags are a threshold on the
    height map, the goal command comes from the motion-capture pose, the previous action is the policy's own.

    Applied in the MuJoCo task (``kernels/observation.py``'s ``perturb_observation``) after the sensor-range clamp;
    the deployment runtime reads real sensors and adds none.
    """

    enabled: bool = True
    # [rad/s] Isaac Lab's joint_vel noise (+-1.5); no bias: an encoder counts, it does not drift
    wheel_speed: TermNoise = TermNoise(1.5, 0.0)
    # [m/s] Isaac Lab's base_lin_vel (+-0.1); bias 0.05 m/s: an EKF velocity's slow error (assumption)
    base_linear_velocity: TermNoise = TermNoise(0.1, 0.05)
    # [rad/s] Isaac Lab's base_ang_vel (+-0.2); bias 0.02 rad/s (1.1 deg/s): a MEMS gyro's uncalibrated offset
    base_angular_velocity: TermNoise = TermNoise(0.2, 0.02)
    # [-] Isaac Lab's projected_gravity (+-0.05); bias 0.02 (1.1 deg of attitude): an accelerometer's level error
    projected_gravity: TermNoise = TermNoise(0.05, 0.02)
    # [m] height scan / terrain height ahead: half Isaac Lab's +-0.1 m, since this task's risers (0.03-0.13 m) are about
    # half the height of Isaac Lab's rough-terrain stairs (0.05-0.23 m); bias 0.02 m: a map's registration error
    terrain: TermNoise = TermNoise(0.05, 0.02)
    # [control periods] the observation reaches the policy 0..delay_max periods late, drawn per episode: one 20 ms
    # period of sensing and link latency (assumption: the paper's MAVLink loop runs at the 50 Hz control rate)
    delay_max: int = 1

    def __post_init__(self) -> None:
        for name in (*_NOISY_TERMS, "terrain"):
            term = getattr(self, name)
            if not (math.isfinite(term.white) and math.isfinite(term.bias) and term.white >= 0.0 and term.bias >= 0.0):
                raise ValueError(f"SensingNoise.{name} = {term}: white and bias must be finite half-widths >= 0")
        if not (isinstance(self.delay_max, int) and 0 <= self.delay_max <= 10):
            raise ValueError(f"SensingNoise.delay_max = {self.delay_max!r}: a whole number of control periods in 0..10")

    @staticmethod
    def from_dict(values: dict | None) -> SensingNoise:
        """From a run record's ``sensing`` (``dataclasses.asdict``); a record without one predates the noise, so
        its observations were exact (:data:`NO_SENSING_NOISE`)."""
        if values is None:
            return NO_SENSING_NOISE
        terms = {k: TermNoise(**v) if isinstance(v, dict) else v for k, v in values.items() if k != "enabled"}
        return SensingNoise(enabled=bool(values.get("enabled", True)), **terms)

    def of(self, term: str) -> TermNoise:
        """The noise of observation term ``term`` (exact terms: zero)."""
        if term in ("height_scan", "terrain_height_ahead"):
            return self.terrain
        return getattr(self, term) if term in _NOISY_TERMS else TermNoise()

    def per_value(self, layout: ObservationLayout) -> tuple[np.ndarray, np.ndarray, int]:
        """Per observation value: the white-noise and bias half-widths (layout.size,) in each value's unit, and
        the delay bound [control periods]; all zero when not ``enabled``."""
        white, bias = np.zeros(layout.size, np.float32), np.zeros(layout.size, np.float32)
        if not self.enabled:
            return white, bias, 0
        for name, part in layout.slices().items():
            noise = self.of(name)
            white[part], bias[part] = noise.white, noise.bias
        return white, bias, self.delay_max


NO_SENSING_NOISE = SensingNoise(enabled=False)
"""Exact observations: every run before 2026-12-25's second session, and the noise ablation's other arm."""

_PREVIOUS_ACTION = ObservationTerm("previous_action", 6, "-", "the policy's last action in [-1, 1]")

LAYOUTS: dict[str, tuple[ObservationTerm, ...]] = {
    "scan6x6": (
        *_COMMON_HEAD,
        ObservationTerm("height_scan", 36, "m", "base height minus terrain height on a 6x6 yaw-aligned grid"),
        _PREVIOUS_ACTION,
    ),
    "paper23": (
        *_COMMON_HEAD,
        ObservationTerm(
            "terrain_height_ahead", 1, "m", "base height minus terrain height at the scan point best aligned with v"
        ),
        _PREVIOUS_ACTION,
    ),
}


@dataclass(frozen=True)
class ObservationLayout:
    """Names, slices and units of one observation variant."""

    variant: str = "scan6x6"
    saturate: bool = True  # clamp to SENSOR_LIMITS; False: NO_LIMITS (training ablations only)

    def __post_init__(self) -> None:
        if self.variant not in LAYOUTS:
            raise ValueError(f"ObservationLayout.variant = {self.variant!r}: choose one of {tuple(LAYOUTS)}")

    @property
    def terms(self) -> tuple[ObservationTerm, ...]:
        return LAYOUTS[self.variant]

    @property
    def limits(self) -> ObservationLimits:
        """The sensor ranges the observation is clamped to."""
        return SENSOR_LIMITS if self.saturate else NO_LIMITS

    def limits_args(self) -> tuple[float, float, float]:
        """kernels/observation.py assemble_observation's limit arguments, in its order."""
        lim = self.limits
        return (lim.wheel_speed, lim.linear_speed, lim.angular_speed)

    @property
    def size(self) -> int:
        """Length of the observation vector."""
        return sum(t.size for t in self.terms)

    def slices(self) -> dict[str, slice]:
        """Where each term sits in the vector."""
        out, start = {}, 0
        for term in self.terms:
            out[term.name] = slice(start, start + term.size)
            start += term.size
        return out

    def check(self, observation: np.ndarray) -> np.ndarray:
        """Raise a clear error for a wrong size or non-finite values; returns the array."""
        observation = np.asarray(observation)
        if observation.shape[-1] != self.size:
            raise ValueError(
                f"observation has {observation.shape[-1]} values; the {self.variant} layout has {self.size}: "
                + ", ".join(f"{t.name}[{t.size}]" for t in self.terms)
            )
        if not np.isfinite(observation).all():
            bad = np.argwhere(~np.isfinite(observation.reshape(-1, self.size)))[0][1]
            name = next(n for n, s in self.slices().items() if s.start <= bad < s.stop)
            raise ValueError(f"observation value {bad} ({name}) is not finite")
        return observation

    def describe(self) -> list[dict]:
        """The layout as plain data (for policy.json and logs)."""
        return [
            {
                "name": t.name,
                "start": s.start,
                "stop": s.stop,
                "unit": t.unit,
                "source": t.source,
                "limit": self.limits.of(t.name),
            }
            for t, s in zip(self.terms, self.slices().values(), strict=True)
        ]
