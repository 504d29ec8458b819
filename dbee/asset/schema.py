"""The asset's schema: its prims (bodies, joints), every ``dbee:*`` attribute with its unit and role
(:data:`ATTRIBUTES`, :data:`OPTIONAL_ATTRIBUTES`), and the typed access to a stage's prims and attributes that
the other jobs share."""

from __future__ import annotations

from dataclasses import dataclass

from pxr import Usd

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


def _spec(name: str) -> AttributeSpec:
    for spec in (*ATTRIBUTES, *(o[0] for o in OPTIONAL_ATTRIBUTES)):
        if spec.name == name:
            return spec
    raise KeyError(name)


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
