"""The readable parameter description the DoubleBee asset is authored from: the robot the paper simulated.

Frame: body x forward, y left, z up; the base frame's origin is on the wheel axle. Every value carries its
unit and its source, one of:

- **ref** — the paper's public reference implementation (repository ``Louis2099/doubleBee``, SPEC §6), with
  the file it was read from;
- **paper** — the paper's text (SPEC §1–§4);
- **data** — a table in ``$DBEE_DATA`` fitted by project code (``dbee.calibration``);
- **assumed** — chosen by this project, with the reason.

What the reference gives: the weighed mass (3.2182 kg), the centre of mass (0.14 m above the axle), the
rotors' height (0.44 m above the axle), the wheel radius (about 0.058 m, a tape measurement), the wheel torque
limit (0.51 N·m), the servo effort and speed limits, the propulsion and wheel-power tables, the PWM maps and
the 6S pack. What it does not give (lateral spacing, part masses, propeller size, gains) is assumed here so
that the parts add up to exactly those figures: :attr:`RobotDescription.total_mass` and
:attr:`RobotDescription.com_height` are computed from the parts, and ``tests/dbee/test_asset.py`` checks them.

``scripts/build_asset.py`` writes this description to USD. The 0.38 kg 5-inch robot every result before
2026-12-25 used is kept, frozen, as ``assets/doublebee_5in/`` (its README says what it is).
"""

from __future__ import annotations

from dataclasses import dataclass, field

REFERENCE = "Louis2099/doubleBee"
"""The paper's reference implementation (SPEC §6): the repository the ``ref`` sources below point into."""
_LIMITS_FIGURE = f"ref: {REFERENCE} scripts/paper/fig_actuation_limits.py"
_ACTUATORS = f"ref: {REFERENCE} lab/doublebee/assets/doublebee/doublebee_v1.py"


@dataclass(frozen=True)
class Value:
    """A physical value with its unit and the reason (source) it has this value."""

    value: float | tuple[float, ...]
    unit: str
    reason: str


@dataclass(frozen=True)
class Part:
    """One lumped part of the base, a solid box: its mass, centre and half-extents in the base frame."""

    name: str
    mass: Value  # [kg]
    center: Value  # [m] (x, y, z), base frame (origin on the axle)
    half_extents: Value  # [m] of the solid box its inertia is computed from


@dataclass(frozen=True)
class BaseDescription:
    """Central body: the parts the base carries (wheel motors, battery, electronics, frame), and its collider."""

    parts: tuple[Part, ...] = (
        Part(
            "wheel_motors",
            Value(0.50, "kg", "assumed: two 37 mm geared DC motors with encoders (~0.25 kg each) for 0.51 N*m"),
            Value((0.0, 0.0, 0.0), "m", "assumed: on the axle, one beside each wheel"),
            Value((0.025, 0.10, 0.025), "m", "assumed: the pair spans the axle between the wheels"),
        ),
        Part(
            "battery",
            Value(0.70, "kg", "assumed: a 6S 4000-5000 mAh LiPo (ref: 6S pack, 25.2 V full, repository notes)"),
            Value((0.0, 0.0, 0.05), "m", "assumed: low in the frame, just above the axle, to keep the CoM down"),
            Value((0.035, 0.07, 0.025), "m", "assumed: 14 x 7 x 5 cm pack"),
        ),
        Part(
            "electronics",
            Value(0.35, "kg", "assumed: CubeBlack, RoboClaw 2x7A, companion computer, radio and two ESCs (ref notes)"),
            Value((0.0, 0.0, 0.20), "m", "assumed: mid-column"),
            Value((0.05, 0.06, 0.04), "m", "assumed"),
        ),
        Part(
            "frame",
            Value(1.0282, "kg", "assumed: the rest of the weighed 3.2182 kg (ref) after every other part"),
            Value(
                (0.0, 0.0, 0.1521),
                "m",
                "the height that puts the whole robot's CoM 0.14 m above the axle (ref, fig_actuation_limits.py) "
                "given the other parts: a column from the axle to the servo cross-bar, wiring, bumpers",
            ),
            Value((0.04, 0.10, 0.20), "m", "assumed: a column the height of the robot"),
        ),
    )
    box_half_extents: Value = Value(
        (0.045, 0.09, 0.16),
        "m",
        "assumed collider: 9 x 18 x 32 cm body between the wheels; its front face (x = 0.045 m) lies behind the wheel "
        "at every height the floor spans, so a riser meets a wheel before the body",
    )
    box_center: Value = Value(
        (0.0, 0.0, 0.14),
        "m",
        "assumed: the collider's floor 2 cm below the axle, 3.8 cm above flat ground on 5.8 cm wheels; its top 0.30 m "
        "above the axle, below the propeller discs at every tilt (they sweep no lower than 0.29 m at y = 0.05-0.35 m)",
    )


@dataclass(frozen=True)
class WheelDescription:
    """One driven wheel on a revolute joint about body y."""

    radius: Value = Value(
        0.058,
        "m",
        f"{_LIMITS_FIGURE} (a 5.5-6.0 cm tape measurement, the one number the reference flags to re-measure). "
        "The paper's '6 cm wheel diameter' (SPEC §1) is read as this radius: a 3 cm wheel could not carry a 3.2 kg "
        "robot whose CoM is 0.14 m above the axle over 1-13 cm risers, and the reference's own riser analysis uses r",
    )
    width: Value = Value(0.03, "m", "assumed tyre width, visual only: the collider is a sphere (see design.md)")
    mass: Value = Value(0.10, "kg", "assumed: an 11.6 cm rubber tyre on a plastic hub")
    lateral_offset: Value = Value(
        0.13, "m", "assumed axle half-track: the 18 cm body plus the wheel-motor pair and tyre clearance"
    )
    kp: Value = Value(
        0.15,
        "N*m*s/rad",
        "assumed PI speed loop (eq. wheel_speed_pi): ~25 rad/s bandwidth on the reflected robot inertia per wheel "
        "(m/2)r^2 = 5.4e-3 kg*m^2; kp*dt/I_wheel = 0.9 < 1 at dt 1 ms with the wheel in the air",
    )
    ki: Value = Value(1.5, "N*m/rad", "assumed: integral corner at kp/ki = 0.1 s")
    torque_limit: Value = Value(
        0.51,
        "N*m",
        f"{_LIMITS_FIGURE} (per-wheel effort limit): below the (W/2)*sqrt(2rh - h^2) a wheel needs to lift its share "
        "of the axle over any riser above 1 cm, so wheels alone cannot climb",
    )
    torque_rate_limit: Value = Value(17.0, "N*m/s", "assumed motor-driver slew limit: full torque in 30 ms")
    top_speed: Value = Value(
        300.0,
        "1/min",
        "data: the last point of reference/doublebee/RPM2POWER.csv (31.4 rad/s, 1.82 m/s at r = 0.058 m); the wheel "
        "power is held there beyond it (no extrapolation)",
    )


@dataclass(frozen=True)
class ArmDescription:
    """One tilt arm: a servo about body y carrying a brushless motor and propeller."""

    mass: Value = Value(
        0.22,
        "kg",
        "assumed: motor for ~16 N hover thrust per rotor on 6S (~0.14 kg) + 12-inch propeller 0.025 kg + ESC and mount",
    )
    com: Value = Value((0.0, 0.0, 0.03), "m", "assumed: the motor bell above the servo axis, in the arm frame")
    inertia_half_extents: Value = Value(
        (0.076, 0.076, 0.03),
        "m",
        "assumed: a solid box enclosing the motor and the inner half of the blades (the arm's inertia)",
    )
    pivot: Value = Value(
        (0.0, 0.20, 0.40),
        "m",
        "servo axis; z = the rotors' 0.44 m above the axle (ref, fig_actuation_limits.py) less rotor_position; "
        "y assumed: two 12-inch discs (r 0.152 m) 5 cm apart at the centre line and clear of the body",
    )
    rotor_position: Value = Value((0.0, 0.0, 0.04), "m", "assumed: propeller hub above the servo axis, arm frame")
    propeller_radius: Value = Value(
        0.152,
        "m",
        "assumed 12-inch propeller: the reference's table gives no size; a 12-15-inch prop on 6S is what lifts "
        "16 N per rotor at the ~10 gf/W the hardware's own power figures imply (SPEC §4, data README)",
    )
    tilt_limit: Value = Value(100.0, "deg", "paper: action maps to +-90 deg (SPEC §2); +-10 deg of mechanical margin")
    servo_kp: Value = Value(
        10.0, "N*m/rad", "assumed position stiffness: under 0.5 deg droop from the arm's 0.065 N*m gravity moment"
    )
    servo_kd: Value = Value(
        0.12, "N*m*s/rad", "assumed: about 0.7 damping ratio on the arm's 7e-4 kg*m^2 pivot inertia"
    )
    servo_torque_limit: Value = Value(5.0, "N*m", f"{_ACTUATORS} (propeller_servos effort_limit)")
    servo_speed_limit: Value = Value(2.0, "rad/s", f"{_ACTUATORS} (propeller_servos velocity_limit)")
    servo_delay: Value = Value(
        0.02,
        "s",
        f"one control period, the most the model holds; {_ACTUATORS} randomises 40-100 ms (2-5 steps, 'guessed')",
    )
    rotor_time_constant: Value = Value(
        0.06,
        "s",
        "assumed: spin-up of a 12-inch propeller on a ~0.14 kg motor, typically 50-80 ms; with the 20 ms delay it puts "
        "63 % of a thrust step at 80 ms, inside the 100-200 ms the reference's notes measure end to end for "
        f"MAVLink + ESC + spin-up ({_ACTUATORS})",
    )
    rotor_delay: Value = Value(0.02, "s", "one control period, the most the model holds (see rotor_time_constant)")
    drag_torque_coefficient: Value = Value(
        0.016,
        "m",
        "rotor drag torque per unit thrust of a 12-inch propeller, typical 0.012-0.02 m (assumed); "
        "applied only when switched on",
    )


@dataclass(frozen=True)
class PropulsionDescription:
    """Where the rotors' thrust and power curves come from, and the pack they hold at."""

    table: Value = Value(
        0.0,
        "-",
        "data: reference/doublebee/PWM2TE.csv (ref, velocity/mdp/): thrust per propeller [N] and power [W] at "
        "1000-2000 us, fitted by dbee.calibration.fit_propulsion_table in the degree-4 form of SPEC §1",
    )
    reference_voltage: Value = Value(
        22.2,
        "V",
        "assumed: a 6S pack's nominal voltage (ref: 6S, 25.2 V full); the table records no voltage, and the "
        "voltage effect is off (exponents 0) until the sysid loop identifies it",
    )


@dataclass(frozen=True)
class RobotDescription:
    """The whole DoubleBee: parts, materials and control interface."""

    base: BaseDescription = field(default_factory=BaseDescription)
    wheel: WheelDescription = field(default_factory=WheelDescription)
    arm: ArmDescription = field(default_factory=ArmDescription)
    propulsion: PropulsionDescription = field(default_factory=PropulsionDescription)
    friction: Value = Value(0.8, "-", "paper: 0.8 static and dynamic (SPEC §2)")
    contact_stiffness: Value = Value(
        1.0e5, "N/m", "penalty contact: 0.3 mm sag under the 3.2 kg robot's weight, stable at dt 1 ms (design.md)"
    )
    contact_damping: Value = Value(1.0e3, "N*s/m", "penalty contact damping: kd*dt/m = 0.3 < 1 at dt 1 ms")
    friction_stiffness: Value = Value(1.0e3, "N*s/m", "viscous regularisation of Coulomb friction (Newton kf)")
    control_rate: Value = Value(50.0, "Hz", "paper: policy at 50 Hz (SPEC §1); ref: physics 5 ms, decimation 4")
    pwm_offset: Value = Value(1000.0, "us", "paper: pwm = clip(1000 + 2|w|, 1000, 2000) (eq. omegatopwm)")
    pwm_per_rad_per_s: Value = Value(
        2.0,
        "us*s/rad",
        "paper (eq. omegatopwm), ref branch propeller_only; ref branch hybrid_mode uses 1.3 up to 1650 us: "
        "assets/doublebee/pwm_hybrid_mode.usda",
    )
    pwm_limits: Value = Value((1000.0, 2000.0), "us", "paper (eq. omegatopwm)")

    @property
    def total_mass(self) -> float:
        """Sum of the part masses [kg]."""
        return sum(p.mass.value for p in self.base.parts) + 2 * self.wheel.mass.value + 2 * self.arm.mass.value

    @property
    def com_height(self) -> float:
        """Height [m] of the whole robot's centre of mass above the wheel axle, upright with the arms at 0."""
        arm_z = self.arm.pivot.value[2] + self.arm.com.value[2]
        moment = sum(p.mass.value * p.center.value[2] for p in self.base.parts) + 2 * self.arm.mass.value * arm_z
        return moment / self.total_mass

    @property
    def rotor_height(self) -> float:
        """Height [m] of the propeller hubs above the wheel axle with the arms at 0 tilt."""
        return self.arm.pivot.value[2] + self.arm.rotor_position.value[2]
