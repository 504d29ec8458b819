"""The readable parameter description the DoubleBee asset is authored from.

Frame: body x forward, y left, z up; the base frame's origin is on the wheel axle. Every value carries
its unit and its reason. The paper publishes only the wheel diameter, the control rate, the command
layout and the PWM mapping (SPEC §1); everything else here is an assumption, chosen so the parts add up
to a plausible small bicopter-on-wheels, and said so. ``scripts/build_asset.py`` writes it to USD.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Value:
    """A physical value with its unit and the reason it has this value."""

    value: float | tuple[float, ...]
    unit: str
    reason: str


@dataclass(frozen=True)
class BaseDescription:
    """Central body: frame, battery, flight controller, ESCs, wheel gear motors and the two arm booms."""

    box_mass: Value = Value(
        0.24,
        "kg",
        "3S 450 mAh LiPo 40 g + flight controller 10 g + 2 ESCs 10 g + 2 wheel gear "
        "motors 24 g + companion/radio 50 g + frame and wiring ~106 g (assumed parts budget)",
    )
    box_half_extents: Value = Value((0.06, 0.06, 0.03), "m", "12 x 12 x 6 cm electronics box (assumed)")
    box_center: Value = Value(
        (0.0, 0.0, 0.02),
        "m",
        "box sits mostly above the axle: its floor 2 cm above flat ground when upright on 6 cm wheels, so risers "
        "above 2 cm meet the box before the wheel (assumed; docs/results.md, ground-first section)",
    )
    boom_mass: Value = Value(0.01, "kg", "each carbon boom from the box to a tilt servo (assumed 10 g)")
    com: Value = Value(
        (0.0, 0.0, -0.005),
        "m",
        "battery slung below the axle so the unpowered robot rests upright on its wheels (design assumption)",
    )


@dataclass(frozen=True)
class WheelDescription:
    """One driven wheel on a revolute joint about body y."""

    radius: Value = Value(0.03, "m", "published: 6 cm wheel diameter (SPEC §1, the 8 cm gap is taller than it)")
    width: Value = Value(0.012, "m", "assumed tyre width, visual only: the collider is a sphere (see design.md)")
    mass: Value = Value(0.015, "kg", "assumed plastic hub with rubber tyre")
    lateral_offset: Value = Value(0.085, "m", "axle half-track: box half-width 0.06 + tyre + clearance (assumed)")
    kp: Value = Value(
        4.0e-3,
        "N*m*s/rad",
        "PI speed loop (eq. wheel_speed_pi): ~25 rad/s bandwidth on the "
        "reflected robot inertia; kp*dt/I_wheel < 1 at dt 1 ms with the wheel in the air",
    )
    ki: Value = Value(4.0e-2, "N*m/rad", "integral corner at kp/ki = 0.1 s (assumed)")
    torque_limit: Value = Value(
        0.15,
        "N*m",
        "stall torque of a small 12 V gear motor at the wheel (assumed; "
        "traction limit mu*m*g*r/2 = 0.045 N*m is lower, so it never binds on flat ground)",
    )
    torque_rate_limit: Value = Value(5.0, "N*m/s", "motor-driver slew limit: full torque in 30 ms (assumed)")
    idle_power: Value = Value(0.5, "W", "driver and encoder at standstill (assumed)")
    no_load_power: Value = Value(6.0, "W", "12 V x 0.5 A no-load draw at top speed of a small gear motor (assumed)")
    no_load_rpm: Value = Value(
        1000.0, "1/min", "wheel top speed 105 rad/s = 3.1 m/s, near the paper's 3 m/s speed-penalty threshold (assumed)"
    )


@dataclass(frozen=True)
class ArmDescription:
    """One tilt arm: micro servo about body y carrying a brushless motor and propeller."""

    mass: Value = Value(0.045, "kg", "motor 30 g (RX2206 class) + 5-inch propeller 4 g + mount 11 g (assumed)")
    com: Value = Value((0.0, 0.0, 0.02), "m", "motor bell above the servo axis (assumed)")
    pivot: Value = Value(
        (0.0, 0.20, 0.04), "m", "servo axis outboard of the wheels so a tilted 5-inch disc clears them (assumed)"
    )
    rotor_position: Value = Value(
        (0.0, 0.0, 0.03), "m", "propeller hub above the servo axis, in the arm frame (assumed)"
    )
    propeller_radius: Value = Value(0.0635, "m", "5-inch propeller of the calibrated bench run")
    tilt_limit: Value = Value(100.0, "deg", "action maps to +-90 deg (SPEC §2); +-10 deg of mechanical margin")
    servo_kp: Value = Value(0.5, "N*m/rad", "servo position stiffness: ~1 deg droop under the arm's own weight")
    servo_kd: Value = Value(5.0e-3, "N*m*s/rad", "about 0.7 damping ratio on the arm's pivot inertia")
    servo_torque_limit: Value = Value(0.18, "N*m", "MG90S-class micro servo stall torque 1.8 kg*cm")
    servo_speed_limit: Value = Value(10.5, "rad/s", "MG90S-class servo: 0.1 s per 60 deg")
    servo_delay: Value = Value(0.01, "s", "one 100 Hz servo PWM frame plus processing (assumed)")
    rotor_time_constant: Value = Value(0.03, "s", "5-inch motor/propeller spin-up, typical 20-40 ms (assumed)")
    rotor_delay: Value = Value(0.005, "s", "ESC input frame and processing (assumed)")
    drag_torque_coefficient: Value = Value(
        0.012,
        "m",
        "rotor drag torque per unit thrust of a 5x4 propeller, "
        "typical 0.01-0.016 m (assumed); applied only when switched on",
    )


@dataclass(frozen=True)
class RobotDescription:
    """The whole DoubleBee: parts, materials and control interface."""

    base: BaseDescription = field(default_factory=BaseDescription)
    wheel: WheelDescription = field(default_factory=WheelDescription)
    arm: ArmDescription = field(default_factory=ArmDescription)
    friction: Value = Value(0.8, "-", "published: 0.8 static and dynamic (SPEC §2)")
    contact_stiffness: Value = Value(
        1.0e4, "N/m", "penalty contact: 0.37 mm sag under the robot's weight, stable at dt 1 ms (see design.md)"
    )
    contact_damping: Value = Value(1.0e2, "N*s/m", "penalty contact damping: kd*dt/m < 1 at dt 1 ms")
    friction_stiffness: Value = Value(1.0e3, "N*s/m", "viscous regularisation of Coulomb friction (Newton kf)")
    control_rate: Value = Value(50.0, "Hz", "published: policy at 50 Hz (SPEC §1)")
    pwm_offset: Value = Value(1000.0, "us", "published: pwm = clip(1000 + 2|w|, 1000, 2000) (eq. omegatopwm)")
    pwm_per_rad_per_s: Value = Value(2.0, "us*s/rad", "published (eq. omegatopwm)")
    pwm_limits: Value = Value((1000.0, 2000.0), "us", "published (eq. omegatopwm)")
    bench_mass: Value = Value(0.38, "kg", "the sum of the parts above, used to pick the bench run")

    @property
    def total_mass(self) -> float:
        """Sum of the part masses [kg]."""
        return (
            self.base.box_mass.value
            + 2 * self.base.boom_mass.value
            + 2 * self.wheel.mass.value
            + 2 * self.arm.mass.value
        )
