"""Authoring the asset from the robot's description and the bench calibration (:func:`author_asset`, what
``scripts/build_asset.py`` writes): UsdPhysics bodies, mass properties, colliders, joints and material, and every
``dbee:*`` attribute with its source."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade

from dbee.asset.schema import ROOT, SIDES, AttributeSpec, _spec
from dbee.calibration import RotorCalibration, WheelPowerModel
from dbee.description import RobotDescription, Value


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
