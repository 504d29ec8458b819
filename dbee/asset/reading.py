"""Reading an asset: :func:`open_stage`, dbee's own parameters (:func:`load_robot_params`, validated first) and
the robot's heights (:func:`robot_heights`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdPhysics

from dbee.asset.schema import BODIES, ROOT, SIDES, AssetError, _get, _get_optional, _prim, _prim_paths
from dbee.asset.validation import validate_stage
from dbee.calibration import PWM_CENTER, PWM_HALF_RANGE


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
