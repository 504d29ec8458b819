"""The DoubleBee USD asset: authoring, reading dbee's own attributes, listing, override edits, validation.

UsdPhysics carries bodies, mass properties, colliders, joints, limits and the friction material; what it
has no schema for lives as ``dbee:*`` custom attributes on the prim it belongs to, each documented with
its unit (:data:`ATTRIBUTES`). Newton reads the physics; :func:`load_robot_params` reads the rest from
the same composed stage, so a user's override layer changes both.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdPhysics, UsdShade

from dbee.atomic import write_text_atomic
from dbee.calibration import PWM_CENTER, PWM_HALF_RANGE, RotorCalibration, WheelPowerModel
from dbee.description import RobotDescription, Value

ROOT = "/DoubleBee"
SIDES = ("left", "right")
BODIES = ("base", "left_wheel", "right_wheel", "left_arm", "right_arm")
JOINTS = ("left_wheel_joint", "right_wheel_joint", "left_tilt_joint", "right_tilt_joint")


class AssetError(ValueError):
    """An asset that cannot be simulated; the message names the prim, the attribute and the fix."""


@dataclass(frozen=True)
class AttributeSpec:
    """One dbee custom attribute: where it lives, its USD type, unit and meaning."""

    name: str
    prim: str  # "arm", "wheel_joint", "tilt_joint" or "root"
    type_name: str
    unit: str
    doc: str


ATTRIBUTES: tuple[AttributeSpec, ...] = (
    AttributeSpec("dbee:control:rate", "root", "Double", "Hz", "policy/control rate"),
    AttributeSpec("dbee:rotor:pwmOffset", "root", "Double", "us", "pwm = clip(offset + gain*|w|, min, max)"),
    AttributeSpec("dbee:rotor:pwmGain", "root", "Double", "us*s/rad", "PWM per rotor speed command"),
    AttributeSpec("dbee:rotor:pwmLimits", "root", "Double2", "us", "ESC PWM range [min, max]"),
    AttributeSpec(
        "dbee:rotor:thrustPolynomial",
        "arm",
        "DoubleArray",
        "N",
        "thrust = sum_k c_k x^(4-k), x = (pwm - 1500 us)/500 us; highest power first",
    ),
    AttributeSpec(
        "dbee:rotor:powerPolynomial",
        "arm",
        "DoubleArray",
        "W",
        "electrical power = sum_k c_k x^(4-k), x = (pwm - 1500 us)/500 us",
    ),
    AttributeSpec("dbee:rotor:validPwmRange", "arm", "Double2", "us", "PWM range the polynomials were fitted on"),
    AttributeSpec("dbee:rotor:calibrationSource", "arm", "String", "-", "bench run and fit quality"),
    AttributeSpec(
        "dbee:rotor:referenceVoltage", "arm", "Double", "V", "supply voltage V_ref the rotor polynomials hold at"
    ),
    AttributeSpec(
        "dbee:rotor:thrustVoltageExponent",
        "arm",
        "Double",
        "-",
        "thrust at fixed PWM scales as (V/V_ref)^a; 0 = PWM-only (scripts/sysid.py identifies it)",
    ),
    AttributeSpec(
        "dbee:rotor:powerVoltageExponent",
        "arm",
        "Double",
        "-",
        "electrical power at fixed PWM scales as (V/V_ref)^b; 0 = PWM-only (scripts/sysid.py identifies it)",
    ),
    AttributeSpec("dbee:rotor:position", "arm", "Double3", "m", "propeller hub in the arm frame"),
    AttributeSpec(
        "dbee:rotor:spinDirection",
        "arm",
        "Int",
        "-",
        "+1 spins counter-clockwise seen from above the disc (+z), -1 clockwise",
    ),
    AttributeSpec("dbee:rotor:timeConstant", "arm", "Double", "s", "first-order lag of rotor speed"),
    AttributeSpec(
        "dbee:rotor:commandDelay", "arm", "Double", "s", "pure delay of the speed command (<= 1 control period)"
    ),
    AttributeSpec(
        "dbee:rotor:dragTorqueCoefficient",
        "arm",
        "Double",
        "m",
        "rotor drag reaction torque per unit thrust (switchable effect)",
    ),
    AttributeSpec("dbee:servo:kp", "tilt_joint", "Double", "N*m/rad", "servo position stiffness"),
    AttributeSpec("dbee:servo:kd", "tilt_joint", "Double", "N*m*s/rad", "servo damping"),
    AttributeSpec("dbee:servo:torqueLimit", "tilt_joint", "Double", "N*m", "servo torque saturation"),
    AttributeSpec("dbee:servo:speedLimit", "tilt_joint", "Double", "rad/s", "servo setpoint slew limit"),
    AttributeSpec(
        "dbee:servo:commandDelay", "tilt_joint", "Double", "s", "pure delay of the tilt command (<= 1 control period)"
    ),
    AttributeSpec("dbee:wheel:kp", "wheel_joint", "Double", "N*m*s/rad", "PI speed loop proportional gain"),
    AttributeSpec("dbee:wheel:ki", "wheel_joint", "Double", "N*m/rad", "PI speed loop integral gain"),
    AttributeSpec("dbee:wheel:torqueLimit", "wheel_joint", "Double", "N*m", "wheel motor torque saturation"),
    AttributeSpec("dbee:wheel:torqueRateLimit", "wheel_joint", "Double", "N*m/s", "wheel torque slew limit"),
    AttributeSpec(
        "dbee:wheel:powerPolynomialRpm",
        "wheel_joint",
        "DoubleArray",
        "W",
        "P_rpm(n) = c0 n^2 + c1 n + c2, n = |wheel speed reference| in 1/min",
    ),
)

# Attributes an asset may leave unauthored: absent means the effect is off (the declared model), so assets
# authored before the effect existed stay valid and bit-identical. Authored, they are validated and read
# like ATTRIBUTES; write_override creates them on the prim when an edit names one.
OPTIONAL_ATTRIBUTES: tuple[tuple[AttributeSpec, object], ...] = (
    (
        AttributeSpec(
            "dbee:rotor:groundEffectRadius",
            "arm",
            "Double",
            "m",
            "effective rotor radius R of the Cheeseman-Bennett ground effect T/T_inf = 1/(1-(R/4z)^2), z the hub "
            "height above the terrain; 0 (or unauthored) = off (scripts/sysid.py identifies it)",
        ),
        0.0,
    ),
    (
        AttributeSpec(
            "dbee:rotor:dragTorqueEnabled",
            "arm",
            "Bool",
            "-",
            "apply the rotor drag reaction torque -s*k*T about each rotor axis (k = dbee:rotor:dragTorqueCoefficient, "
            "s = dbee:rotor:spinDirection, T the thrust); false (or unauthored) = the paper's model without it; the "
            "simulator ORs it with SimConfig.rotor_drag_torque; one kernel switch, so both arms must agree",
        ),
        False,
    ),
    (
        AttributeSpec(
            "dbee:wheel:torqueSpeedSlope",
            "wheel_joint",
            "Double",
            "N*m*s/rad",
            "back-EMF torque-speed slope b = k_t*k_e/R of the wheel motor: torque limited to [-tau_s - b*w, "
            "tau_s - b*w], tau_s = dbee:wheel:torqueLimit, w the encoder speed; 0 (or unauthored) = the constant "
            "limit (dbee.sysid.effects.BackEmfTorqueLimit identifies it)",
        ),
        0.0,
    ),
    (
        AttributeSpec(
            "dbee:wheel:rollingResistance",
            "wheel_joint",
            "Double",
            "-",
            "rolling-resistance coefficient C_rr: torque -C_rr*N*r*clamp(w/w_db, -1, 1) on the wheel about its "
            "axle, N the quasi-static normal load (weight less vertical thrust, half per wheel on the ground), r the "
            "wheel radius, w its rolling rate; 0 (or unauthored) = off (dbee.sysid.effects.RollingResistance "
            "identifies it)",
        ),
        0.0,
    ),
    (
        AttributeSpec(
            "dbee:wheel:powerSpeedLimit",
            "wheel_joint",
            "Double",
            "1/min",
            "speed at which P_rpm is capped: P_rpm(min(n, limit)), n = |wheel speed reference|; the motor cannot "
            "run faster than its top speed and the no-load P_rpm has no data above it; 0 (or unauthored) = no cap, "
            "SPEC's P_rpm on the reference (a departure from SPEC when authored)",
        ),
        0.0,
    ),
)


def _prim_paths(role: str) -> list[str]:
    if role == "root":
        return [ROOT]
    if role == "arm":
        return [f"{ROOT}/{side}_arm" for side in SIDES]
    if role == "wheel_joint":
        return [f"{ROOT}/joints/{side}_wheel_joint" for side in SIDES]
    if role == "tilt_joint":
        return [f"{ROOT}/joints/{side}_tilt_joint" for side in SIDES]
    raise KeyError(role)


def _set(prim: Usd.Prim, spec: AttributeSpec, value, source: str | None = None) -> None:
    """Author a dbee attribute: ``value`` a :class:`dbee.description.Value` (its reason becomes the source) or a
    plain value with ``source``, the sentence ``edit_asset.py --list`` shows beside it."""
    if isinstance(value, Value):
        value, source = value.value, value.reason
    attr = prim.CreateAttribute(spec.name, getattr(Sdf.ValueTypeNames, spec.type_name), custom=True)
    attr.SetDocumentation(f"[{spec.unit}] {spec.doc}")
    attr.SetCustomDataByKey("unit", spec.unit)
    if source:
        attr.SetCustomDataByKey("source", source)
    if spec.type_name == "DoubleArray":
        value = list(value)
    elif spec.type_name.startswith("Double") and spec.type_name[-1].isdigit():
        value = getattr(Gf, f"Vec{spec.type_name[-1]}d")(*value)
    attr.Set(value)


def _spec(name: str) -> AttributeSpec:
    for spec in (*ATTRIBUTES, *(o[0] for o in OPTIONAL_ATTRIBUTES)):
        if spec.name == name:
            return spec
    raise KeyError(name)


def _box_inertia(mass: float, half: tuple[float, float, float]) -> np.ndarray:
    lx, ly, lz = (2 * h for h in half)
    return mass / 12.0 * np.array([ly**2 + lz**2, lx**2 + lz**2, lx**2 + ly**2])


def _cite(attr: Usd.Attribute, source: str) -> Usd.Attribute:
    """Record where a UsdPhysics or geometry value comes from (``edit_asset.py --list`` shows it)."""
    attr.SetCustomDataByKey("source", source)
    return attr


def _set_mass(prim: Usd.Prim, mass: float, com, inertia_diag, source: str) -> None:
    api = UsdPhysics.MassAPI.Apply(prim)
    _cite(api.CreateMassAttr(float(mass)), source)
    _cite(api.CreateCenterOfMassAttr(Gf.Vec3f(*map(float, com))), source)
    _cite(api.CreateDiagonalInertiaAttr(Gf.Vec3f(*map(float, inertia_diag))), f"solid boxes of the parts: {source}")
    api.CreatePrincipalAxesAttr(Gf.Quatf(1.0, 0.0, 0.0, 0.0))


def parts_mass_properties(parts) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass [kg], centre of mass [m] (3,) and diagonal inertia about it [kg*m^2] (3,) of solid-box
    :class:`dbee.description.Part` s laid out symmetric about the x-z and y-z planes (no products of inertia)."""
    masses = np.array([p.mass.value for p in parts], np.float64)
    centers = np.array([p.center.value for p in parts], np.float64)
    mass = float(masses.sum())
    com = (masses[:, None] * centers).sum(axis=0) / mass
    inertia = np.zeros(3)
    for m, c, part in zip(masses, centers, parts, strict=True):
        d = c - com
        inertia += _box_inertia(m, part.half_extents.value) + m * (d @ d - d**2)  # parallel axes
    return mass, com, inertia


def author_asset(
    path: str | Path,
    description: RobotDescription,
    rotor: RotorCalibration,
    wheel_power: WheelPowerModel,
    *,
    rotor_source: str,
    wheel_power_speed_limit: float,
    wheel_power_source: str = "",
) -> Usd.Stage:
    """Write the DoubleBee asset to ``path`` from its description and its calibration: ``rotor`` fitted from
    ``rotor_source`` (a data path, said in dbee:rotor:calibrationSource), the wheels' ``P_rpm`` (fitted from
    ``wheel_power_source``) held beyond ``wheel_power_speed_limit`` [1/min] (dbee:wheel:powerSpeedLimit, 0: uncapped).
    Every value records its source (customData ``source``), which ``list_parameters`` returns."""
    d = description
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, ROOT).GetPrim()
    stage.SetDefaultPrim(root)
    UsdPhysics.ArticulationRootAPI.Apply(root)
    root.SetDocumentation("DoubleBee bicopter on two tilt servos and two wheels; authored by scripts/build_asset.py")
    scene = UsdPhysics.Scene.Define(stage, "/physicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)

    material = UsdShade.Material.Define(stage, f"{ROOT}/materials/rubber")
    mat_api = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    _cite(mat_api.CreateStaticFrictionAttr(float(d.friction.value)), d.friction.reason)
    _cite(mat_api.CreateDynamicFrictionAttr(float(d.friction.value)), d.friction.reason)
    _cite(mat_api.CreateRestitutionAttr(0.0), "assumed: rubber tyres on hard ground do not bounce")
    mat_prim = material.GetPrim()
    for name, v in (("newton:contactStiffness", d.contact_stiffness), ("newton:contactDamping", d.contact_damping),
                    ("newton:contactFrictionGain", d.friction_stiffness)):  # fmt: skip
        attr = mat_prim.CreateAttribute(name, Sdf.ValueTypeNames.Float)
        attr.Set(float(v.value))
        _cite(attr, v.reason)

    def collider(geom) -> None:
        UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
        binding = UsdShade.MaterialBindingAPI.Apply(geom.GetPrim())
        binding.Bind(material, UsdShade.Tokens.weakerThanDescendants, "physics")

    def body(name: str, position) -> Usd.Prim:
        xf = UsdGeom.Xform.Define(stage, f"{ROOT}/{name}")
        xf.AddTranslateOp().Set(Gf.Vec3d(*position))
        UsdPhysics.RigidBodyAPI.Apply(xf.GetPrim())
        return xf.GetPrim()

    axle_height = d.wheel.radius.value
    base = body("base", (0.0, 0.0, axle_height))
    box = UsdGeom.Cube.Define(stage, f"{ROOT}/base/collision")
    _cite(box.CreateSizeAttr(1.0), "unit cube scaled to the collider: " + d.base.box_half_extents.reason)
    box.AddTranslateOp().Set(Gf.Vec3d(*d.base.box_center.value))
    box.AddScaleOp().Set(Gf.Vec3f(*(2 * h for h in d.base.box_half_extents.value)))
    collider(box)
    base_mass, base_com, base_inertia = parts_mass_properties(d.base.parts)
    parts = ", ".join(f"{p.name} {p.mass.value} kg ({p.mass.reason})" for p in d.base.parts)
    _set_mass(base, base_mass, base_com, base_inertia, f"sum of dbee.description's base parts: {parts}")

    r, w_mass = d.wheel.radius.value, d.wheel.mass.value
    width = d.wheel.width.value
    wheel_inertia = (w_mass * (r**2 / 4 + width**2 / 12), w_mass * r**2 / 2, w_mass * (r**2 / 4 + width**2 / 12))
    arm_mass = d.arm.mass.value
    arm_inertia = _box_inertia(arm_mass, d.arm.inertia_half_extents.value)
    arm_com = np.array(d.arm.com.value)
    pivot = np.array(d.arm.pivot.value)
    for side, sign in zip(SIDES, (1.0, -1.0), strict=True):
        y = sign * d.wheel.lateral_offset.value
        wheel = body(f"{side}_wheel", (0.0, y, axle_height))
        sphere = UsdGeom.Sphere.Define(stage, f"{ROOT}/{side}_wheel/collision")
        _cite(sphere.CreateRadiusAttr(r), d.wheel.radius.reason)
        collider(sphere)
        visual = UsdGeom.Cylinder.Define(stage, f"{ROOT}/{side}_wheel/visual")
        _cite(visual.CreateRadiusAttr(r), d.wheel.radius.reason)
        _cite(visual.CreateHeightAttr(width), d.wheel.width.reason)
        visual.CreateAxisAttr("Y")
        visual.CreatePurposeAttr(UsdGeom.Tokens.render)
        _set_mass(wheel, w_mass, (0.0, 0.0, 0.0), wheel_inertia, d.wheel.mass.reason)

        arm_pos = (pivot[0], sign * pivot[1], axle_height + pivot[2])
        arm = body(f"{side}_arm", arm_pos)
        disc = UsdGeom.Cylinder.Define(stage, f"{ROOT}/{side}_arm/propeller")
        _cite(disc.CreateRadiusAttr(d.arm.propeller_radius.value), d.arm.propeller_radius.reason)
        _cite(disc.CreateHeightAttr(0.008), "assumed: an 8 mm thick disc, the blades' swept volume as a collider")
        disc.CreateAxisAttr("Z")
        disc.AddTranslateOp().Set(Gf.Vec3d(*d.arm.rotor_position.value))
        collider(disc)
        _set_mass(arm, arm_mass, arm_com, arm_inertia, f"{d.arm.mass.reason}; CoM: {d.arm.com.reason}")

        cal = rotor
        fit = f"data: fitted by dbee.calibration from {rotor_source}"
        values = {
            "dbee:rotor:thrustPolynomial": Value(cal.thrust.coefficients, "N", fit),
            "dbee:rotor:powerPolynomial": Value(cal.power.coefficients, "W", fit),
            "dbee:rotor:validPwmRange": Value(cal.thrust.pwm_range, "us", f"the PWM span of {rotor_source}"),
            "dbee:rotor:calibrationSource": (
                f"{rotor_source} at {cal.voltage:.2f} V: thrust RMSE {cal.thrust.rmse:.4f} N "
                f"(max {cal.thrust.max_error:.4f} N), power RMSE {cal.power.rmse:.3f} W "
                f"(max {cal.power.max_error:.3f} W), {cal.thrust.samples} points"
            ),
            "dbee:rotor:referenceVoltage": Value(cal.voltage, "V", d.propulsion.reference_voltage.reason),
            # The PWM-only model the paper uses: supply voltage not declared until sysid adds it.
            "dbee:rotor:thrustVoltageExponent": Value(
                0.0, "-", "the paper's PWM-only model (scripts/sysid.py fits it)"
            ),
            "dbee:rotor:powerVoltageExponent": Value(0.0, "-", "the paper's PWM-only model (scripts/sysid.py fits it)"),
            "dbee:rotor:position": d.arm.rotor_position,
            # Counter-rotation (SPEC §2: w_p1 = +500 a, w_p2 = -500 a): left spins +z, right -z.
            "dbee:rotor:spinDirection": Value(1 if side == "left" else -1, "-", "paper: counter-rotation (SPEC §2)"),
            "dbee:rotor:timeConstant": d.arm.rotor_time_constant,
            "dbee:rotor:commandDelay": d.arm.rotor_delay,
            "dbee:rotor:dragTorqueCoefficient": d.arm.drag_torque_coefficient,
        }
        for name, value in values.items():
            _set(arm, _spec(name), value)

        for kind, child, anchor in (("wheel", f"{side}_wheel", (0.0, y, 0.0)), ("tilt", f"{side}_arm", None)):
            joint = UsdPhysics.RevoluteJoint.Define(stage, f"{ROOT}/joints/{side}_{kind}_joint")
            joint.CreateBody0Rel().SetTargets([base.GetPath()])
            joint.CreateBody1Rel().SetTargets([Sdf.Path(f"{ROOT}/{child}")])
            joint.CreateAxisAttr("Y")
            local0 = anchor if anchor is not None else (pivot[0], sign * pivot[1], pivot[2])
            joint.CreateLocalPos0Attr(Gf.Vec3f(*local0))
            joint.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
            joint.CreateLocalRot0Attr(Gf.Quatf(1.0))
            joint.CreateLocalRot1Attr(Gf.Quatf(1.0))
            prim = joint.GetPrim()
            if kind == "tilt":
                limit = d.arm.tilt_limit.value
                _cite(joint.CreateLowerLimitAttr(-limit), d.arm.tilt_limit.reason)
                _cite(joint.CreateUpperLimitAttr(limit), d.arm.tilt_limit.reason)
                for name, value in (
                    ("dbee:servo:kp", d.arm.servo_kp),
                    ("dbee:servo:kd", d.arm.servo_kd),
                    ("dbee:servo:torqueLimit", d.arm.servo_torque_limit),
                    ("dbee:servo:speedLimit", d.arm.servo_speed_limit),
                    ("dbee:servo:commandDelay", d.arm.servo_delay),
                ):
                    _set(prim, _spec(name), value)
            else:
                for name, value in (
                    ("dbee:wheel:kp", d.wheel.kp),
                    ("dbee:wheel:ki", d.wheel.ki),
                    ("dbee:wheel:torqueLimit", d.wheel.torque_limit),
                    ("dbee:wheel:torqueRateLimit", d.wheel.torque_rate_limit),
                    ("dbee:wheel:powerPolynomialRpm", Value(wheel_power.coefficients, "W", wheel_power_source)),
                ):
                    _set(prim, _spec(name), value)
                if wheel_power_speed_limit > 0.0:
                    limit = Value(float(wheel_power_speed_limit), "1/min", d.wheel.top_speed.reason)
                    _set(prim, _spec("dbee:wheel:powerSpeedLimit"), limit)

    for name, value in (
        ("dbee:control:rate", d.control_rate),
        ("dbee:rotor:pwmOffset", d.pwm_offset),
        ("dbee:rotor:pwmGain", d.pwm_per_rad_per_s),
        ("dbee:rotor:pwmLimits", d.pwm_limits),
    ):
        _set(root, _spec(name), value)
    stage.GetRootLayer().Save()
    return stage


# ----------------------------------------------------------------------------------------------------
# Reading, listing, editing


def open_stage(path: str | Path) -> Usd.Stage:
    """Open an asset (or an override layer over one); a clear error if it does not exist or parse."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"{path}: asset file not found")
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:  # a truncated, random or syntax-error layer: pxr's multi-line parser message
        # Each pxr line reads "Error in '<function>' at line N in file F : '<message>'": keep the first message.
        messages = [line.split(" : ", 1)[1].strip(" '") for line in str(exc).splitlines() if " : " in line]
        reason = " ".join((messages[0] if messages else str(exc)).split())[:200]
        raise AssetError(f"{path}: not a readable USD layer ({reason}); rebuild it or restore it") from None
    if stage is None:
        raise AssetError(f"{path}: not a readable USD layer")
    if not stage.GetPrimAtPath(ROOT):
        raise AssetError(f"{path}: no {ROOT} prim; not a DoubleBee asset (scripts/build_asset.py writes one)")
    # An override moved away from its base still opens, over nothing: say so before a missing prim does.
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        for sub in layer.subLayerPaths:
            if Sdf.Layer.FindOrOpenRelativeToLayer(layer, sub) is None:
                raise AssetError(f"{layer.realPath}: sublayer {sub!r} not found (paths resolve relative to this file); "
                                 "fix the path in subLayers or write the override again next to its base")  # fmt: skip
    return stage


def _prim(stage: Usd.Stage, path: str) -> Usd.Prim:
    prim = stage.GetPrimAtPath(path)
    if not prim or not prim.IsValid():
        raise AssetError(f"missing prim {path}: the asset must define it (rebuild with scripts/build_asset.py)")
    return prim


def _get(stage: Usd.Stage, path: str, name: str):
    attr = _prim(stage, path).GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        raise AssetError(f"{path}: attribute {name} is missing; author it (see dbee.asset.ATTRIBUTES)")
    value = attr.Get()
    if hasattr(value, "__len__") and not isinstance(value, str):  # Gf vectors and arrays
        return tuple(float(v) for v in value)
    return value


def _get_optional(stage: Usd.Stage, path: str, name: str):
    """An :data:`OPTIONAL_ATTRIBUTES` value: authored, or the default that means the effect is off."""
    attr = _prim(stage, path).GetAttribute(name)
    if attr and attr.HasAuthoredValue():
        return _get(stage, path, name)
    return dict((spec.name, default) for spec, default in OPTIONAL_ATTRIBUTES)[name]


@dataclass(frozen=True)
class RobotParams:
    """dbee's actuator parameters read from a stage; per-side tuples are (left, right)."""

    control_rate: float  # [Hz]
    pwm_offset: float  # [µs]
    pwm_gain: float  # [µs·s/rad]
    pwm_limits: tuple[float, float]  # [µs]
    thrust_polynomial: tuple[tuple[float, ...], tuple[float, ...]]  # [N] in x=(pwm-1500)/500
    power_polynomial: tuple[tuple[float, ...], tuple[float, ...]]  # [W]
    valid_pwm_range: tuple[tuple[float, float], tuple[float, float]]  # [µs]
    reference_voltage: tuple[float, float]  # [V] supply voltage the polynomials hold at
    thrust_voltage_exponent: tuple[float, float]  # [-] thrust ∝ (V/V_ref)^a at fixed PWM
    power_voltage_exponent: tuple[float, float]  # [-] power ∝ (V/V_ref)^b at fixed PWM
    rotor_position: tuple[tuple[float, ...], tuple[float, ...]]  # [m] arm frame
    spin_direction: tuple[int, int]  # [-]
    rotor_time_constant: tuple[float, float]  # [s]
    rotor_delay: tuple[float, float]  # [s]
    drag_torque_coefficient: tuple[float, float]  # [m]
    servo_kp: tuple[float, float]  # [N·m/rad]
    servo_kd: tuple[float, float]  # [N·m·s/rad]
    servo_torque_limit: tuple[float, float]  # [N·m]
    servo_speed_limit: tuple[float, float]  # [rad/s]
    servo_delay: tuple[float, float]  # [s]
    tilt_limits: tuple[tuple[float, float], tuple[float, float]]  # [rad]
    wheel_kp: tuple[float, float]  # [N·m·s/rad]
    wheel_ki: tuple[float, float]  # [N·m/rad]
    wheel_torque_limit: tuple[float, float]  # [N·m]
    wheel_torque_rate_limit: tuple[float, float]  # [N·m/s]
    wheel_power_polynomial: tuple[tuple[float, ...], tuple[float, ...]]  # [W] in rpm
    wheel_radius: tuple[float, float]  # [m]
    propeller_radius: tuple[float, float]  # [m] of the propeller disc colliders
    total_mass: float  # [kg]
    # [m] Cheeseman-Bennett effective rotor radius (dbee:rotor:groundEffectRadius); 0: no ground effect
    ground_effect_radius: tuple[float, float] = (0.0, 0.0)
    # [-] rotor drag reaction torque switched on by the asset (dbee:rotor:dragTorqueEnabled, both arms); False: off
    drag_torque_enabled: bool = False
    # [N·m·s/rad] back-EMF torque-speed slope of the wheel motors (dbee:wheel:torqueSpeedSlope); 0: constant limit
    wheel_torque_speed_slope: tuple[float, float] = (0.0, 0.0)
    # [-] wheel rolling-resistance coefficient (dbee:wheel:rollingResistance); 0: none
    wheel_rolling_resistance: tuple[float, float] = (0.0, 0.0)
    # [1/min] speed at which the wheel power P_rpm is capped (dbee:wheel:powerSpeedLimit); 0: no cap (SPEC)
    wheel_power_speed_limit: tuple[float, float] = (0.0, 0.0)

    def thrust(self, pwm: float, side: int = 0) -> float:
        """Static thrust [N] of one rotor at ``pwm`` [µs] (host-side, for checks and hover estimates)."""
        return max(0.0, float(np.polyval(self.thrust_polynomial[side], (pwm - PWM_CENTER) / PWM_HALF_RANGE)))

    def hover_pwm(self) -> float:
        """PWM [µs] at which the two rotors together carry the robot's weight at g = 9.81 m/s²."""
        lo, hi = self.valid_pwm_range[0]
        grid = np.linspace(lo, hi, 10001)
        thrust = np.array([self.thrust(p, 0) + self.thrust(p, 1) for p in grid])
        need = self.total_mass * 9.81
        if thrust.max() < need:
            raise AssetError(f"rotors give at most {thrust.max():.2f} N, below the weight {need:.2f} N")
        return float(grid[np.argmax(thrust >= need)])


def load_robot_params(stage: Usd.Stage) -> RobotParams:
    """Read every dbee attribute, the tilt limits, wheel radii and total mass from a (validated) stage."""
    validate_stage(stage)

    def pair(role: str, name: str):
        return tuple(_get(stage, p, name) for p in _prim_paths(role))

    tilt = []
    for side in SIDES:
        joint = UsdPhysics.RevoluteJoint(_prim(stage, f"{ROOT}/joints/{side}_tilt_joint"))
        tilt.append((math.radians(joint.GetLowerLimitAttr().Get()), math.radians(joint.GetUpperLimitAttr().Get())))
    radius = tuple(
        float(UsdGeom.Sphere(_prim(stage, f"{ROOT}/{s}_wheel/collision")).GetRadiusAttr().Get()) for s in SIDES
    )
    propeller = tuple(
        float(UsdGeom.Cylinder(_prim(stage, f"{ROOT}/{s}_arm/propeller")).GetRadiusAttr().Get()) for s in SIDES
    )
    mass = sum(float(UsdPhysics.MassAPI(_prim(stage, f"{ROOT}/{b}")).GetMassAttr().Get()) for b in BODIES)
    return RobotParams(
        control_rate=float(_get(stage, ROOT, "dbee:control:rate")),
        pwm_offset=float(_get(stage, ROOT, "dbee:rotor:pwmOffset")),
        pwm_gain=float(_get(stage, ROOT, "dbee:rotor:pwmGain")),
        pwm_limits=_get(stage, ROOT, "dbee:rotor:pwmLimits"),
        thrust_polynomial=pair("arm", "dbee:rotor:thrustPolynomial"),
        power_polynomial=pair("arm", "dbee:rotor:powerPolynomial"),
        valid_pwm_range=pair("arm", "dbee:rotor:validPwmRange"),
        reference_voltage=pair("arm", "dbee:rotor:referenceVoltage"),
        thrust_voltage_exponent=pair("arm", "dbee:rotor:thrustVoltageExponent"),
        power_voltage_exponent=pair("arm", "dbee:rotor:powerVoltageExponent"),
        rotor_position=pair("arm", "dbee:rotor:position"),
        spin_direction=tuple(int(v) for v in pair("arm", "dbee:rotor:spinDirection")),
        rotor_time_constant=pair("arm", "dbee:rotor:timeConstant"),
        rotor_delay=pair("arm", "dbee:rotor:commandDelay"),
        drag_torque_coefficient=pair("arm", "dbee:rotor:dragTorqueCoefficient"),
        servo_kp=pair("tilt_joint", "dbee:servo:kp"),
        servo_kd=pair("tilt_joint", "dbee:servo:kd"),
        servo_torque_limit=pair("tilt_joint", "dbee:servo:torqueLimit"),
        servo_speed_limit=pair("tilt_joint", "dbee:servo:speedLimit"),
        servo_delay=pair("tilt_joint", "dbee:servo:commandDelay"),
        tilt_limits=tuple(tilt),
        wheel_kp=pair("wheel_joint", "dbee:wheel:kp"),
        wheel_ki=pair("wheel_joint", "dbee:wheel:ki"),
        wheel_torque_limit=pair("wheel_joint", "dbee:wheel:torqueLimit"),
        wheel_torque_rate_limit=pair("wheel_joint", "dbee:wheel:torqueRateLimit"),
        wheel_power_polynomial=pair("wheel_joint", "dbee:wheel:powerPolynomialRpm"),
        wheel_radius=radius,
        propeller_radius=propeller,
        total_mass=mass,
        ground_effect_radius=tuple(
            float(_get_optional(stage, p, "dbee:rotor:groundEffectRadius")) for p in _prim_paths("arm")
        ),
        # validate_stage checked that both arms agree
        drag_torque_enabled=bool(_get_optional(stage, _prim_paths("arm")[0], "dbee:rotor:dragTorqueEnabled")),
        wheel_torque_speed_slope=tuple(
            float(_get_optional(stage, p, "dbee:wheel:torqueSpeedSlope")) for p in _prim_paths("wheel_joint")
        ),
        wheel_rolling_resistance=tuple(
            float(_get_optional(stage, p, "dbee:wheel:rollingResistance")) for p in _prim_paths("wheel_joint")
        ),
        wheel_power_speed_limit=tuple(
            float(_get_optional(stage, p, "dbee:wheel:powerSpeedLimit")) for p in _prim_paths("wheel_joint")
        ),
    )


@dataclass(frozen=True)
class RobotHeights:
    """Heights [m] above the wheel axle of an upright robot with its arms at 0 tilt, read from the stage."""

    com: tuple[float, float, float]  # the whole robot's centre of mass (x, y, z), base frame
    pivot: float  # the servo (tilt) axes
    rotor: float  # the propeller hubs


def robot_heights(stage: Usd.Stage) -> RobotHeights:
    """The whole robot's CoM and the servo-axis and hub heights, from the bodies' placements and mass properties
    (what the simulator builds), not from the description the asset was authored from."""

    def translate(path: str) -> np.ndarray:
        return np.array(_prim(stage, path).GetAttribute("xformOp:translate").Get(), np.float64)

    base = translate(f"{ROOT}/base")
    total, moment = 0.0, np.zeros(3)
    for body in BODIES:
        api = UsdPhysics.MassAPI(_prim(stage, f"{ROOT}/{body}"))
        mass = float(api.GetMassAttr().Get())
        total += mass
        moment += mass * (translate(f"{ROOT}/{body}") + np.array(api.GetCenterOfMassAttr().Get(), np.float64))
    pivot = translate(f"{ROOT}/left_arm") - base
    hub = pivot + np.array(_get(stage, f"{ROOT}/left_arm", "dbee:rotor:position"), np.float64)
    return RobotHeights(tuple(float(v) for v in moment / total - base), float(pivot[2]), float(hub[2]))


@dataclass(frozen=True)
class ParameterEntry:
    """One editable parameter as listed by ``edit_asset.py --list``."""

    prim: str
    attribute: str
    value: object
    unit: str
    doc: str
    source: str = ""  # where the value comes from (paper, reference implementation, data, or an assumption)


_PHYSICS_UNITS = {
    "physics:mass": "kg",
    "physics:centerOfMass": "m",
    "physics:diagonalInertia": "kg*m^2",
    "physics:lowerLimit": "deg",
    "physics:upperLimit": "deg",
    "physics:staticFriction": "-",
    "physics:dynamicFriction": "-",
    "physics:restitution": "-",
    "radius": "m",
    "height": "m",
    "size": "m",
    "newton:contactStiffness": "N/m",
    "newton:contactDamping": "N*s/m",
    "newton:contactFrictionGain": "N*s/m",
}


def list_parameters(stage: Usd.Stage) -> list[ParameterEntry]:
    """Every physical parameter of the asset: dbee attributes and the UsdPhysics/geometry values."""
    entries = []
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            name = attr.GetName()
            if not attr.HasAuthoredValue():
                continue
            if name.startswith("dbee:"):
                unit = attr.GetCustomDataByKey("unit") or "?"
                doc = attr.GetDocumentation()
            elif name in _PHYSICS_UNITS:
                unit, doc = _PHYSICS_UNITS[name], ""
            else:
                continue
            value = attr.Get()
            if hasattr(value, "__len__") and not isinstance(value, str):
                value = tuple(round(float(v), 12) for v in value)
            source = attr.GetCustomDataByKey("source") or ""
            entries.append(ParameterEntry(str(prim.GetPath()), name, value, unit, doc, source))
    return entries


def resolve_prim(stage: Usd.Stage, prim_or_name: str) -> Usd.Prim:
    """A prim by absolute path, by path below the default prim, or by a unique prim name."""
    if prim_or_name.startswith("/"):
        return _prim(stage, prim_or_name)
    candidate = stage.GetPrimAtPath(f"{ROOT}/{prim_or_name}")
    if candidate:
        return candidate
    matches = [p for p in stage.Traverse() if p.GetName() == prim_or_name]
    if len(matches) != 1:
        where = ", ".join(str(p.GetPath()) for p in matches) or "none"
        raise AssetError(f"prim name {prim_or_name!r} matches {len(matches)} prims ({where}); use a full path")
    return matches[0]


def _parse_value(attr: Usd.Attribute, text: str):
    type_name = attr.GetTypeName()
    scalar = type_name.scalarType
    if type_name.isArray or str(type_name).startswith(("double2", "double3", "float2", "float3")):
        items = [float(v) for v in text.replace("(", "").replace(")", "").replace("[", "").replace("]", "").split(",")]
        if type_name.isArray:
            return items
        return type_name.type.pythonClass(*items)
    if scalar == Sdf.ValueTypeNames.Int:
        return int(text)
    if scalar == Sdf.ValueTypeNames.String:
        return text
    if scalar == Sdf.ValueTypeNames.Bool:
        word = text.strip().lower()
        if word not in ("1", "true", "yes", "on", "0", "false", "no", "off"):
            raise ValueError(f"{text!r} is not a boolean (true/false, 1/0, yes/no, on/off)")
        return word in ("1", "true", "yes", "on")
    return float(text)


def write_override(base_path: str | Path, edits: dict[str, str], out_path: str | Path) -> Usd.Stage:
    """Write ``edits`` (``PRIM_OR_NAME.ATTR`` -> value text) as an override layer over ``base_path``.

    The base file is not touched: ``out_path`` sublayers it and holds only ``over`` opinions. The
    composed result is validated before the layer is saved, so a bad edit never reaches disk.
    """
    base_path, out_path = Path(base_path).resolve(), Path(out_path).resolve()
    if out_path == base_path:
        raise AssetError(f"--out {out_path} is the base asset itself: an override must sublayer the base, not replace "
                         "it; write it to another file (e.g. my_robot.usda)")  # fmt: skip
    if out_path.is_dir():
        raise AssetError(f"--out {out_path} is a folder; give the override's file name, e.g. {out_path}/my_robot.usda")
    if not out_path.parent.is_dir():
        raise AssetError(f"--out {out_path}: folder {out_path.parent} does not exist; create it first")
    base = open_stage(base_path)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths.append(str(base_path))
    stage = Usd.Stage.Open(layer)
    stage.SetEditTarget(Usd.EditTarget(layer))
    # Stage metadata is read from the root layer only: without the base's up axis a Z-up asset loads as
    # Y-up (Newton then turns the robot 90 degrees about x); units and the default prim likewise.
    for key in ("upAxis", "metersPerUnit", "kilogramsPerUnit"):
        if base.HasAuthoredMetadata(key):
            stage.SetMetadata(key, base.GetMetadata(key))
    if base.GetRootLayer().defaultPrim:
        layer.defaultPrim = base.GetRootLayer().defaultPrim
    for key, text in edits.items():
        prim_part, sep, attr_name = key.rpartition(".")
        if not sep or not prim_part or not attr_name:
            raise AssetError(f"bad edit {key!r}: expected PRIM_OR_NAME.ATTRIBUTE=VALUE, e.g. base.physics:mass=0.3")
        prim = resolve_prim(stage, prim_part)
        attr = prim.GetAttribute(attr_name)
        optional = {spec.name: spec for spec, _ in OPTIONAL_ATTRIBUTES}
        if not attr and attr_name in optional:  # an effect the base asset leaves off: author it on this layer
            spec = optional[attr_name]
            attr = prim.CreateAttribute(spec.name, getattr(Sdf.ValueTypeNames, spec.type_name), custom=True)
            attr.SetDocumentation(f"[{spec.unit}] {spec.doc}")
            attr.SetCustomDataByKey("unit", spec.unit)
        if not attr:
            raise AssetError(f"{prim.GetPath()} has no attribute {attr_name}; list them with edit_asset.py --list")
        try:
            value = _parse_value(attr, text)
        except (TypeError, ValueError) as exc:
            raise AssetError(f"{prim.GetPath()}.{attr_name}: cannot parse {text!r} as {attr.GetTypeName()}") from exc
        attr.Set(value)
    validate_stage(stage)
    # The written layer points at the base by a path relative to itself, so the pair can be moved together.
    written = Sdf.Layer.CreateAnonymous(".usda")
    written.TransferContent(layer)  # a copy no stage composes, so the relative path is not resolved here
    written.subLayerPaths[0] = os.path.relpath(base_path, out_path.parent)
    text = written.ExportToString()
    write_text_atomic(out_path, text)
    return open_stage(out_path)


# ----------------------------------------------------------------------------------------------------
# Validation


def validate_stage(stage: Usd.Stage) -> None:
    """Raise :class:`AssetError` naming the prim and attribute of the first problem found."""
    for name in BODIES:
        prim = _prim(stage, f"{ROOT}/{name}")
        if not prim.HasAPI(UsdPhysics.RigidBodyAPI):
            raise AssetError(f"{prim.GetPath()}: not a rigid body; apply UsdPhysics.RigidBodyAPI")
        mass_api = UsdPhysics.MassAPI(prim)
        mass = mass_api.GetMassAttr().Get() if prim.HasAPI(UsdPhysics.MassAPI) else None
        if mass is None or not (math.isfinite(mass) and mass > 0.0):
            raise AssetError(f"{prim.GetPath()}.physics:mass = {mass}: must be a positive, finite mass in kg")
        inertia = mass_api.GetDiagonalInertiaAttr().Get()
        if inertia is None:
            raise AssetError(f"{prim.GetPath()}.physics:diagonalInertia missing: author it in kg*m^2")
        i = sorted(float(v) for v in inertia)
        if i[0] <= 0.0 or i[0] + i[1] < i[2] * (1.0 - 1e-6):
            raise AssetError(
                f"{prim.GetPath()}.physics:diagonalInertia = {tuple(inertia)}: must be positive and satisfy the "
                "triangle inequality (a physical, positive-definite inertia)"
            )
    for name in JOINTS:
        prim = _prim(stage, f"{ROOT}/joints/{name}")
        if not prim.IsA(UsdPhysics.RevoluteJoint):
            raise AssetError(f"{prim.GetPath()}: must be a UsdPhysics.RevoluteJoint")
        if "tilt" in name:
            joint = UsdPhysics.RevoluteJoint(prim)
            lo, hi = joint.GetLowerLimitAttr().Get(), joint.GetUpperLimitAttr().Get()
            if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)) or not lo < 0.0 < hi:
                raise AssetError(
                    f"{prim.GetPath()}: physics:lowerLimit/upperLimit = {lo}/{hi}; a tilt servo needs finite "
                    "limits in degrees around 0 (e.g. -100/100)"
                )
    for spec in ATTRIBUTES:
        for path in _prim_paths(spec.prim):
            _get(stage, path, spec.name)
    for spec, _ in OPTIONAL_ATTRIBUTES:
        values = {path: _get_optional(stage, path, spec.name) for path in _prim_paths(spec.prim)}
        for path, value in values.items():
            if spec.type_name == "Bool":
                if not isinstance(value, bool):
                    raise AssetError(f"{path}.{spec.name} = {value!r}: must be a bool (false: effect off)")
            elif not (math.isfinite(value) and value >= 0.0):
                raise AssetError(f"{path}.{spec.name} = {value}: must be finite and >= 0 {spec.unit} (0: effect off)")
        if spec.type_name == "Bool" and len(set(values.values())) > 1:
            where = ", ".join(f"{path} = {value}" for path, value in values.items())
            raise AssetError(
                f"{spec.name} differs between prims ({where}): the simulator has one switch; set it on both"
            )
    for side in SIDES:
        path = f"{ROOT}/{side}_arm"
        lo_valid, hi_valid = _get(stage, path, "dbee:rotor:validPwmRange")
        for name in ("dbee:rotor:thrustPolynomial", "dbee:rotor:powerPolynomial"):
            coeffs = _get(stage, path, name)
            if len(coeffs) != 5:
                raise AssetError(f"{path}.{name}: needs 5 coefficients (degree 4), got {len(coeffs)}")
        thrust = np.polyval(
            _get(stage, path, "dbee:rotor:thrustPolynomial"), (np.linspace(1000, 2000, 201) - 1500) / 500
        )
        if np.any(np.diff(thrust) <= 0.0):
            raise AssetError(
                f"{path}.dbee:rotor:thrustPolynomial: thrust is not increasing over 1000-2000 us; refit it "
                "(dbee.calibration) or fix the coefficients"
            )
        if not lo_valid <= 1000.0 + 1e-6 or not hi_valid >= 2000.0 - 1e-6:
            raise AssetError(
                f"{path}.dbee:rotor:validPwmRange = ({lo_valid}, {hi_valid}): the simulator evaluates 1000-2000 us; "
                "calibrate on a sweep that covers it instead of extrapolating"
            )
        for name in ("dbee:rotor:timeConstant",):
            if not _get(stage, path, name) > 0.0:
                raise AssetError(f"{path}.{name}: must be a positive time in s")
        if _get(stage, path, "dbee:rotor:spinDirection") not in (-1, 1):
            raise AssetError(f"{path}.dbee:rotor:spinDirection: must be +1 or -1")
    _validate_geometry_and_pwm(stage)
    rate = _get(stage, ROOT, "dbee:control:rate")
    for role, name in (("arm", "dbee:rotor:commandDelay"), ("tilt_joint", "dbee:servo:commandDelay")):
        for path in _prim_paths(role):
            delay = _get(stage, path, name)
            if not 0.0 <= delay <= 1.0 / rate:
                raise AssetError(f"{path}.{name} = {delay} s: must lie in [0, {1.0 / rate:.3f}] s (one control period)")
    for role, names in (
        ("tilt_joint", ("dbee:servo:torqueLimit", "dbee:servo:speedLimit", "dbee:servo:kp")),
        ("wheel_joint", ("dbee:wheel:torqueLimit", "dbee:wheel:torqueRateLimit")),
    ):
        for path in _prim_paths(role):
            for name in names:
                if not _get(stage, path, name) > 0.0:
                    raise AssetError(f"{path}.{name}: must be positive")


def _validate_geometry_and_pwm(stage: Usd.Stage) -> None:
    """Collider sizes, friction and the PWM map: the values a hand edit most often gets wrong."""
    for side in SIDES:
        for path, schema in ((f"{ROOT}/{side}_wheel/collision", UsdGeom.Sphere), (f"{ROOT}/{side}_arm/propeller",
                                                                                   UsdGeom.Cylinder)):  # fmt: skip
            radius = schema(_prim(stage, path)).GetRadiusAttr().Get()
            if radius is None or not (math.isfinite(radius) and radius > 0.0):
                raise AssetError(f"{path}.radius = {radius}: must be a positive, finite length in m")
    for prim in stage.Traverse():
        if prim.HasAPI(UsdPhysics.MaterialAPI):
            api = UsdPhysics.MaterialAPI(prim)
            for attr in (api.GetStaticFrictionAttr(), api.GetDynamicFrictionAttr()):
                value = attr.Get()
                if value is not None and not (math.isfinite(value) and value >= 0.0):
                    raise AssetError(f"{prim.GetPath()}.{attr.GetName()} = {value}: must be finite and >= 0")
    offset = _get(stage, ROOT, "dbee:rotor:pwmOffset")
    gain = _get(stage, ROOT, "dbee:rotor:pwmGain")
    lo, hi = _get(stage, ROOT, "dbee:rotor:pwmLimits")
    if not (math.isfinite(gain) and gain > 0.0):
        raise AssetError(f"{ROOT}.dbee:rotor:pwmGain = {gain}: must be a positive PWM per rad/s (the paper's is 2)")
    if not (math.isfinite(offset) and math.isfinite(lo) and math.isfinite(hi) and lo <= offset < hi):
        raise AssetError(
            f"{ROOT}.dbee:rotor:pwmLimits = ({lo}, {hi}) with dbee:rotor:pwmOffset = {offset}: the cap must lie above "
            "the offset and the offset within the limits (the paper's map: offset 1000, limits 1000-2000 us)"
        )
