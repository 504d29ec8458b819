"""Validating a composed stage before any simulation (:func:`validate_stage`): every body, joint and ``dbee:*``
attribute present, in range and consistent, named by prim and attribute where it is not."""

from __future__ import annotations

import math

import numpy as np
from pxr import Usd, UsdGeom, UsdPhysics

from dbee.asset.schema import ATTRIBUTES, BODIES, JOINTS, OPTIONAL_ATTRIBUTES, ROOT, SIDES, AssetError

# isort: split
from dbee.asset.schema import _get, _get_optional, _prim, _prim_paths  # the stage access the jobs share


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
