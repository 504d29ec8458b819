"""The paper's decoupled baseline controller (SPEC §4, eq. decouple_throttle / decouple_tilt), from the
observation vector alone, so the same object runs inside the task and behind MAVLink on the robot.

    pwm_1 = pwm_2 = pwm_hold + PID(theta_ref - theta)          (eq. decouple_throttle)
    sigma_1 = sigma_2 = -(theta + T_lead * q) + delta_sigma     (eq. decouple_tilt, "approximately -theta")
    wheel_ref_{L,R} = forward * clip(d_x, 0, 1) -/+ turn_gain * sin(alpha)

Pitch convention (measured, ``tests/dbee/test_baseline.py``): ``theta`` is the base's rotation about its
own +y axis (y points left), ``theta = atan2(g_x, -g_z)`` from the projected gravity ``g``; a base
rotated nose-down has ``g_x > 0``, so positive ``theta`` leans forward and negative leans back. The
pitch rate ``q`` is the body angular velocity's y component. The paper's sign is the same: its
Decouple-1 drifts more negative "due to the torque generated from the wheels" while climbing, and a
forward wheel torque reacts on the base about -y, i.e. leans it back; its RL policy "leans backward"
at a mean pitch of -38 degrees.

Why the structure works in this geometry, and where it does not (all lengths from dbee.description, the paper's
robot): the servo axes sit d = 0.40 m above the wheel axle and the axle r = 0.058 m above the ground, the thrust
line passes through the servo axis, and the arms tilt by sigma relative to the base. About the wheel contact line,
with both thrusts F [N] in total and the tilt law above (T_lead = 0), the pitch torque is

    tau(theta, F) = m g h sin(theta) + F [d sin(delta_sigma - theta) + r sin(delta_sigma)]

(m g h = 4.4 N m: the CoM 0.14 m above the axle makes the robot an inverted pendulum). Hence:

* The tilt term ``-theta`` is what holds pitch upright: it turns the thrust vector against the lean and gives
  a stiffness d F - m g h, positive once F exceeds m g h / d = 11 N (~1195 µs on both rotors).
* The throttle's pitch authority is ``d sin(delta_sigma - theta) + r sin(delta_sigma)`` [m], which is zero near
  theta = delta_sigma (1 + r/d) and changes sign across it. The paper's PID sign (more throttle raises theta)
  is right only where theta < delta_sigma (1 + r/d).
* Deep in the lean (Decouple-1, -80 degrees) the robot is a wheelbarrow: the thrust holds the tail up on a 0.38 m
  lever, the throttle is the pitch actuator, and the tilt term keeps the discs level. Taking the lean at once is
  a fall; the reference ramps there (``reference_rate``).
* theta_ref = 0 can only be held with delta_sigma = 0 (vertical thrust through the contact line); the
  throttle then has no first-order authority at all and the tilt term alone holds the pitch.

Hardware runtime: this module imports only dbee.observation, dbee.actuation and dbee.asset (no
simulator, no task).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dbee.actuation import ActionMapping, rotor_speed_for_pwm
from dbee.asset import RobotParams, load_robot_params, open_stage
from dbee.observation import ObservationLayout

DEFAULT_ASSET = Path(__file__).resolve().parents[1] / "assets" / "doublebee" / "doublebee.usda"


@dataclass(frozen=True)
class DecoupledConfig:
    """Gains and references of the decoupled controller; angles in rad, PWM in µs, times in s. The defaults are
    DECOUPLE_1 on the paper's robot (dbee.description), tuned on flat ground and the 8 cm gap in the task
    (2026-12-25): the reference ramp, the hold and the gains below each say what was measured."""

    theta_ref: float = math.radians(-80.0)  # [rad] pitch reference: the paper's Decouple-1 (SPEC §4)
    # [rad] world-frame thrust tilt bias: in (theta_ref d/(d+r), 0) = (-70, 0) deg, so the throttle keeps the PID's
    # sign at theta_ref and thrust at theta = 0 leans the robot back, not forward.
    delta_sigma: float = math.radians(-5.0)
    # [µs] throttle feedforward: the static balance at -80 degrees, m g h sin(80) = F (d sin(75) + r sin(-5)),
    # needs F = 11 N for both rotors, 1195 µs by PWM2TE.csv read per rotor; measured settled at 1196 µs. The
    # hardware held 1307-1395 µs (mean 1355, SPEC §4): that gap is the residual of docs/results.md.
    pwm_hold: float = 1200.0
    # [µs/rad] at -80 deg the throttle's lever d sin(80 + delta_sigma) + r sin(delta_sigma) is 0.38 m, so 200 µs/rad
    # (0.044 N/µs of thrust slope) is 3.4 N m/rad of pitch stiffness, ~4.7 rad/s on the ~0.15 kg m^2 about the contact
    kp: float = 200.0
    ki: float = 400.0  # [µs/(rad s)] integral corner kp/ki = 0.5 s: trims the +-20 % mass and thrust of training
    kd: float = (
        60.0  # [µs s/rad] on the measured pitch rate; 100 overshot to -92 deg as well, with more throttle ripple
    )
    integral_limit: float = 150.0  # [µs] bound on ki * integral: +-20 % mass and thrust move the trim <= ~100 µs
    derivative_filter: float = 0.02  # [s] first-order filter on the gyro rate: one control period (noise on hardware)
    # [s] servo command leads the pitch by T q: damps the thrust-vectoring mode (thrust F d T of damping, ~0.7 N m s
    # at 18 N), within the servo's 2 rad/s slew at the few-degree oscillations it damps.
    tilt_lead: float = 0.1
    # [µs] throttle range. 1500 µs is 26.5 N for both rotors, 84 % of the 31.6 N weight: the wheels keep a load.
    pwm_min: float = 1000.0
    pwm_max: float = 1500.0
    # [rad/s] wheel speed towards the goal: 0.35 m/s on 5.8 cm wheels (the paper's Decouple-1: mean 0.31, peak
    # 0.65 m/s). A 1 cm riser needs (W/2 - F/2) sqrt(2 r h - h^2) <= 0.34 N m per wheel at -80 deg: within 0.51.
    forward_speed: float = 6.0
    # [rad/s^2] slew of the forward wheel reference: 0.35 m/s^2, speed in 1 s; the wheels' reaction torque
    # m a r = 0.065 N m then leans the base back by under 2 degrees.
    forward_acceleration: float = 6.0
    # [rad/s] differential wheel speed per unit heading command sin(alpha): yaw rate 2 r k / track =
    # 2 * 0.058 * 2 / 0.26 = 0.9 rad/s at sin(alpha) = 1.
    turn_gain: float = 2.0
    control_dt: float = 0.02  # [s] the policy period (50 Hz, SPEC §1)
    # [rad/s] the pitch reference moves from 0 (upright, where every episode starts) to theta_ref at this rate; 0:
    # theta_ref at once. 0.7 rad/s reaches -80 deg in 2 s; measured: it overshoots to -90 deg at 2.4 s and settles
    # within 2 deg by 3.4 s. A lean taken at once is a fall the 80 ms rotor response cannot catch.
    reference_rate: float = 0.7

    def __post_init__(self) -> None:
        if not self.pwm_min <= self.pwm_hold <= self.pwm_max:
            raise ValueError(f"DecoupledConfig: pwm_hold {self.pwm_hold} µs outside [{self.pwm_min}, {self.pwm_max}]")
        for name in (
            "integral_limit",
            "derivative_filter",
            "tilt_lead",
            "forward_acceleration",
            "control_dt",
            "reference_rate",
        ):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"DecoupledConfig.{name} = {getattr(self, name)}: must be non-negative")
        if not self.control_dt > 0.0:
            raise ValueError("DecoupledConfig.control_dt must be positive")


# Decouple-1 (paper: theta_ref = -80 deg, the successful climb): the defaults above.
DECOUPLE_1 = DecoupledConfig()
# Decouple-2 (paper: theta_ref = 0 deg, standing). delta_sigma must be 0 (see the module docstring); the tilt term
# alone holds the pitch, with stiffness F d - m g h: 18 N at the paper's Decouple-2 mean PWM (1348 µs, by the table
# per rotor) gives 2.8 N m/rad. The throttle has no first-order pitch authority, so its gains are small; no integral
# (it could only wind up). The lead 0.2 s: about critical damping (F d T / (2 sqrt(k I)) = 1.1). Measured on flat
# ground: the lean back under the wheel ramp peaks at 3.8 deg and is gone by 2.4 s.
DECOUPLE_2 = DecoupledConfig(
    theta_ref=0.0, delta_sigma=0.0, pwm_hold=1350.0, kp=300.0, ki=0.0, kd=50.0, integral_limit=0.0, tilt_lead=0.2,
    reference_rate=0.0,
)  # fmt: skip
PRESETS = {1: DECOUPLE_1, 2: DECOUPLE_2}


def load_default_robot() -> RobotParams:
    """The shipped asset's actuator parameters (PWM map and limits)."""
    return load_robot_params(open_stage(DEFAULT_ASSET))


def pitch_from_gravity(projected_gravity: torch.Tensor) -> torch.Tensor:
    """Pitch [rad] about the body +y axis (positive leans forward), shape (N,), from gravity (N, 3) in the
    body frame: atan2(g_x, -g_z). The ZYX Euler pitch at zero roll, and it keeps its sign past 90 deg."""
    return torch.atan2(projected_gravity[:, 0], -projected_gravity[:, 2])


def reset_mask(mask: torch.Tensor | None, world_count: int, device: torch.device) -> torch.Tensor:
    """A controller reset's world mask as bool (world_count,) on ``device``; every world when None."""
    if mask is None:
        return torch.ones(world_count, dtype=torch.bool, device=device)
    mask = torch.as_tensor(mask, device=device).to(torch.bool)
    if mask.shape != (world_count,):
        raise ValueError(f"reset mask has shape {tuple(mask.shape)}; expected ({world_count},)")
    return mask


def checked_observation(
    observation: torch.Tensor, world_count: int, layout: ObservationLayout, device: torch.device
) -> torch.Tensor:
    """``observation`` as float32 on ``device``; a clear error unless its shape is (world_count, layout.size)."""
    obs = torch.as_tensor(observation, device=device, dtype=torch.float32)
    if obs.shape != (world_count, layout.size):
        raise ValueError(
            f"observation has shape {tuple(obs.shape)}; expected ({world_count}, {layout.size}) "
            f"for the {layout.variant} layout"
        )
    return obs


def steered_wheel_references(goal: torch.Tensor, forward: torch.Tensor, turn_gain: float) -> torch.Tensor:
    """Left and right wheel speed references [rad/s], shape (N, 2): ``forward`` (N,) [rad/s] less and more
    ``turn_gain`` [rad/s] times sin(alpha) of the goal command ``goal`` (N, 3) = (d_x^B, d_y^B, sin(alpha))."""
    # sin(alpha) vanishes with the goal straight behind: turn at the full rate towards its side there.
    behind = torch.where(goal[:, 1] >= 0.0, 1.0, -1.0)
    turn = turn_gain * torch.where(goal[:, 0] >= 0.0, goal[:, 2], behind)
    return torch.stack((forward - turn, forward + turn), dim=1)  # left slower turns left


class CommandToAction:
    """Inverse of :class:`dbee.actuation.ActionMapping` (hybrid mode): actuator references -> action.

    The PWM -> rotor speed map is affine between the ESC limits (eq. omegatopwm), so it is evaluated once
    through :func:`dbee.actuation.rotor_speed_for_pwm` at both limits and interpolated on the device.
    Both rotors get a positive action: ActionMapping gives rotor 2 the speed -rotor_scale * a_R^p, which
    is the counter-rotation SPEC §2 asks for.
    """

    def __init__(self, robot: RobotParams, mapping: ActionMapping | None = None):
        mapping = mapping if mapping is not None else ActionMapping()
        if mapping.mode != "hybrid":
            raise ValueError(f"CommandToAction inverts the hybrid mapping; got mode {mapping.mode!r}")
        self.mapping = mapping
        self.pwm_limits = tuple(float(p) for p in robot.pwm_limits)  # [µs]
        speed = rotor_speed_for_pwm(np.array(self.pwm_limits), robot)  # [rad/s] at (min, max)
        self.speed_at_min = float(speed[0])
        self.speed_per_pwm = float((speed[1] - speed[0]) / (self.pwm_limits[1] - self.pwm_limits[0]))  # [rad/(s µs)]

    def rotor_speed(self, pwm: torch.Tensor) -> torch.Tensor:
        """Rotor speed magnitude [rad/s] whose PWM is ``pwm`` [µs] (clipped to the ESC range), same shape."""
        lo, hi = self.pwm_limits
        return self.speed_at_min + (pwm.clamp(lo, hi) - lo) * self.speed_per_pwm

    def __call__(self, pwm: torch.Tensor, wheel_ref: torch.Tensor, tilt_ref: torch.Tensor) -> torch.Tensor:
        """Action in [-1, 1], shape (N, 6), from rotor PWM [µs] (N,), wheel speed references [rad/s] (N, 2)
        (left, right) and one tilt reference [rad] (N,) for both servos."""
        m = self.mapping
        rotor = self.rotor_speed(pwm) / m.rotor_scale
        tilt = tilt_ref / m.tilt_scale
        action = torch.stack(
            (wheel_ref[:, 0] / m.wheel_scale, wheel_ref[:, 1] / m.wheel_scale, tilt, tilt, rotor, rotor), dim=1
        )
        return action.clamp(-1.0, 1.0)


class DecoupledController:
    """The decoupled controller for ``world_count`` worlds: observation (N, layout.size) -> action (N, 6).

    State per world: the PID integral [rad s], the filtered pitch rate [rad/s], the ramped forward wheel
    reference [rad/s] and the ramped pitch reference [rad]; :meth:`reset` clears them for the worlds that start a new
    episode. After a call,
    ``pitch`` [rad], ``pid_output`` [µs] and ``pwm`` [µs] (each (N,)) hold what was commanded.
    """

    def __init__(
        self,
        cfg: DecoupledConfig,
        layout: ObservationLayout,
        world_count: int,
        device: str | torch.device = "cpu",
        robot: RobotParams | None = None,
    ):
        if world_count < 1:
            raise ValueError(f"DecoupledController: world_count = {world_count}, need at least one")
        self.cfg = cfg
        self.layout = layout
        self.world_count = world_count
        self.device = torch.device(device)
        self.robot = robot if robot is not None else load_default_robot()
        self.to_action = CommandToAction(self.robot)
        slices = layout.slices()
        self._gravity = slices["projected_gravity"]
        self._omega = slices["base_angular_velocity"]
        self._goal = slices["goal_command"]
        # Filter weight of the new gyro sample per control step (1 with no filter).
        self._rate_weight = cfg.control_dt / (cfg.derivative_filter + cfg.control_dt)

        def zeros() -> torch.Tensor:
            return torch.zeros(world_count, dtype=torch.float32, device=self.device)

        self.integral = zeros()  # [rad s]
        self.rate = zeros()  # [rad/s] filtered pitch rate
        self.forward = zeros()  # [rad/s] ramped forward wheel reference
        self.reference = zeros()  # [rad] ramped pitch reference (DecoupledConfig.reference_rate)
        self._fresh = torch.ones(world_count, dtype=torch.bool, device=self.device)
        self.pitch = zeros()
        self.pid_output = zeros()
        self.pwm = zeros()

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Clear the state of the worlds in ``mask`` (bool (N,)); all worlds when None."""
        mask = reset_mask(mask, self.world_count, self.device)
        for state in (self.integral, self.rate, self.forward, self.reference):
            state.masked_fill_(mask, 0.0)
        self._fresh |= mask

    @torch.no_grad()
    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        """Action in [-1, 1], shape (world_count, 6), from the observation (world_count, layout.size)."""
        cfg = self.cfg
        obs = checked_observation(observation, self.world_count, self.layout, self.device)
        theta = pitch_from_gravity(obs[:, self._gravity])
        measured_rate = obs[:, self._omega][:, 1]
        # A world's first sample after a reset initialises the filter (no derivative kick from zero).
        weight = torch.where(self._fresh, 1.0, self._rate_weight)
        self.rate += weight * (measured_rate - self.rate)
        self._fresh.zero_()

        if cfg.reference_rate > 0.0:
            step = cfg.reference_rate * cfg.control_dt
            self.reference += (cfg.theta_ref - self.reference).clamp(-step, step)
        else:
            self.reference.fill_(cfg.theta_ref)
        error = self.reference - theta
        pid = cfg.kp * error - cfg.kd * self.rate  # derivative on the measurement: no kick from reference steps
        if cfg.ki > 0.0:
            candidate = self.integral + error * cfg.control_dt
            unclipped = cfg.pwm_hold + pid + cfg.ki * candidate
            # Conditional integration: hold the integral while the throttle saturates in the error's direction.
            saturated = ((unclipped > cfg.pwm_max) & (error > 0)) | ((unclipped < cfg.pwm_min) & (error < 0))
            bound = cfg.integral_limit / cfg.ki
            self.integral = torch.where(saturated, self.integral, candidate).clamp(-bound, bound)
            pid = pid + cfg.ki * self.integral
        self.pitch = theta
        self.pid_output = pid
        self.pwm = (cfg.pwm_hold + pid).clamp(cfg.pwm_min, cfg.pwm_max)
        tilt = cfg.delta_sigma - (theta + cfg.tilt_lead * self.rate)

        goal = obs[:, self._goal]  # (d_x^B, d_y^B, sin(alpha))
        target = cfg.forward_speed * goal[:, 0].clamp(0.0, 1.0)
        step = cfg.forward_acceleration * cfg.control_dt
        self.forward += (target - self.forward).clamp(-step, step)
        wheels = steered_wheel_references(goal, self.forward, cfg.turn_gain)
        return self.to_action(self.pwm, wheels, tilt)
