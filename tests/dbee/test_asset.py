"""dbee.asset: the shipped DoubleBee asset, its validation, override layers and the parameter listing."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
from pxr import Sdf, Usd

from dbee.asset import (
    ATTRIBUTES,
    BODIES,
    ROOT,
    AssetError,
    list_parameters,
    load_robot_params,
    open_stage,
    robot_heights,
    validate_stage,
    write_override,
)
from dbee.asset.schema import _prim_paths
from dbee.description import RobotDescription
from dbee.sim import DEFAULT_ASSET, SimConfig, Simulator


@pytest.fixture
def base_copy(tmp_path):
    """A private copy of the shipped asset (so in-memory edits never reach the shared layer registry)."""
    folder = tmp_path / "base"
    folder.mkdir()
    path = folder / "doublebee.usda"
    shutil.copy(DEFAULT_ASSET, path)
    return path


def edited_copy(path, edit):
    """Open ``path`` (a private copy), apply ``edit(stage)`` in memory, return the stage."""
    stage = Usd.Stage.Open(str(path))
    edit(stage)
    return stage


def test_load_robot_params_of_shipped_asset():
    d = RobotDescription()
    p = load_robot_params(open_stage(DEFAULT_ASSET))
    # Sums and conversions of the description's float values, written as float32 by UsdPhysics: 1e-6.
    assert p.total_mass == pytest.approx(d.total_mass, rel=1e-6)
    assert p.control_rate == 50.0
    assert (p.pwm_offset, p.pwm_gain, p.pwm_limits) == (1000.0, 2.0, (1000.0, 2000.0))
    assert p.spin_direction == (1, -1)  # counter-rotating rotors
    limit = math.radians(d.arm.tilt_limit.value)
    for lo, hi in p.tilt_limits:  # the USD limits are degrees; RobotParams holds radians
        assert lo == pytest.approx(-limit, rel=1e-6) and hi == pytest.approx(limit, rel=1e-6)
    assert p.wheel_radius == pytest.approx((0.058, 0.058), rel=1e-12)  # SPEC §6: the reference's tape measurement
    assert p.wheel_torque_limit == (0.51, 0.51)  # SPEC §6
    assert p.servo_speed_limit == (d.arm.servo_speed_limit.value,) * 2
    assert p.rotor_delay == (d.arm.rotor_delay.value,) * 2
    assert p.wheel_kp == (d.wheel.kp.value,) * 2
    assert p.rotor_position == (tuple(d.arm.rotor_position.value),) * 2
    # Hover needs 3.2182 kg * 9.81 / 2 = 15.8 N per rotor, which PWM2TE.csv gives between 1500 and 1600 us.
    assert 2.0 * p.thrust(p.hover_pwm()) == pytest.approx(p.total_mass * 9.81, rel=2e-3)
    assert 1550.0 < p.hover_pwm() < 1600.0
    # The wheel power is held at the table's last point, 300 1/min (no extrapolation).
    assert p.wheel_power_speed_limit == (300.0, 300.0)


def test_the_shipped_robot_is_the_papers():
    """SPEC §6, read from the reference implementation: 3.2182 kg weighed (1 %), CoM 0.14 m and rotors 0.44 m above
    the axle, thrust/weight 1.16 at the hybrid_mode branch's 1650 us cap and about 2.1 at the paper's 2000 us.
    Read from the USD itself (bodies, their placements and mass properties), not from the description."""
    stage = open_stage(DEFAULT_ASSET)
    p = load_robot_params(stage)
    assert p.total_mass == pytest.approx(3.2182, rel=0.01)
    heights = robot_heights(stage)
    com = heights.com
    assert com[2] == pytest.approx(0.14, abs=2e-3) and abs(com[0]) < 1e-6 and abs(com[1]) < 1e-6
    assert heights.rotor == pytest.approx(0.44, abs=1e-6)
    assert com[2] == pytest.approx(RobotDescription().com_height, abs=1e-6)  # the USD is what the description says
    weight = p.total_mass * 9.81
    assert 2.0 * p.thrust(2000.0) / weight == pytest.approx(2.10, abs=0.01)
    hybrid_mode = load_robot_params(open_stage(DEFAULT_ASSET.with_name("pwm_hybrid_mode.usda")))
    assert (hybrid_mode.pwm_gain, hybrid_mode.pwm_limits) == (1.3, (1000.0, 1650.0))
    assert 2.0 * hybrid_mode.thrust(hybrid_mode.pwm_limits[1]) / weight == pytest.approx(1.16, abs=0.01)
    # Action +-1 is 500 rad/s of rotor speed (SPEC §2): both maps reach their cap exactly there.
    for robot in (p, hybrid_mode):
        assert robot.pwm_offset + robot.pwm_gain * 500.0 == pytest.approx(robot.pwm_limits[1])


def test_the_five_inch_robot_still_loads():
    from dbee.sim import FIVE_INCH_ASSET

    p = load_robot_params(open_stage(FIVE_INCH_ASSET))
    assert p.total_mass == pytest.approx(0.38, rel=1e-3) and p.wheel_radius == pytest.approx((0.03, 0.03))


# ------------------------------------------------------------------------------------------------------
# validation: each error names the prim and the attribute


@pytest.mark.parametrize(
    ("edits", "where"),
    [
        ({"base.physics:mass": "-0.1"}, "/DoubleBee/base.physics:mass"),
        # Principal moments 1e-4, 1e-4, 1e-3 violate the triangle inequality: no physical body has them.
        ({"left_wheel.physics:diagonalInertia": "(1e-4, 1e-4, 1e-3)"}, "/DoubleBee/left_wheel.physics:diagonalInertia"),
        ({"right_arm.physics:diagonalInertia": "(-1e-6, 9e-6, 6e-6)"}, "/DoubleBee/right_arm.physics:diagonalInertia"),
        # -x^2 + 2 rises then falls over x in [-1, 1].
        (
            {"left_arm.dbee:rotor:thrustPolynomial": "[0, 0, -1, 0, 2]"},
            "/DoubleBee/left_arm.dbee:rotor:thrustPolynomial",
        ),
        # 30 ms is more than one 20 ms control period.
        ({"right_arm.dbee:rotor:commandDelay": "0.03"}, "/DoubleBee/right_arm.dbee:rotor:commandDelay"),
        (
            {"left_tilt_joint.dbee:servo:commandDelay": "0.021"},
            "/DoubleBee/joints/left_tilt_joint.dbee:servo:commandDelay",
        ),
        ({"left_tilt_joint.dbee:servo:speedLimit": "0"}, "/DoubleBee/joints/left_tilt_joint.dbee:servo:speedLimit"),
        ({"base.physics:mass": "0"}, "/DoubleBee/base.physics:mass"),
        ({"base.physics:mass": "inf"}, "/DoubleBee/base.physics:mass"),
        # A thrust table that does not increase: flat over the whole range.
        (
            {"right_arm.dbee:rotor:thrustPolynomial": "[0, 0, 0, 0, 5]"},
            "/DoubleBee/right_arm.dbee:rotor:thrustPolynomial",
        ),
        # A PWM cap below the offset: no command could spin the rotors.
        ({"/DoubleBee.dbee:rotor:pwmLimits": "(900, 950)"}, "/DoubleBee.dbee:rotor:pwmLimits"),
        ({"/DoubleBee.dbee:rotor:pwmGain": "-2"}, "/DoubleBee.dbee:rotor:pwmGain"),
        ({"materials/rubber.physics:staticFriction": "-0.5"}, "/DoubleBee/materials/rubber.physics:staticFriction"),
        ({"left_wheel/collision.radius": "-0.02"}, "/DoubleBee/left_wheel/collision.radius"),
    ],
)
def test_bad_override_is_refused_and_never_written(base_copy, tmp_path, edits, where):
    out = tmp_path / "bad.usda"
    with pytest.raises(AssetError) as info:
        write_override(base_copy, edits, out)
    prim, attribute = where.rsplit(".", 1)
    assert prim in str(info.value) and attribute in str(info.value), str(info.value)
    assert not out.exists()  # validation runs before the layer is saved


def test_missing_prim_is_named(base_copy):
    stage = edited_copy(base_copy, lambda s: s.RemovePrim(f"{ROOT}/left_wheel"))
    with pytest.raises(AssetError, match="missing prim /DoubleBee/left_wheel"):
        validate_stage(stage)


def test_tilt_joint_without_limits_is_named(base_copy):
    path = f"{ROOT}/joints/right_tilt_joint"
    stage = edited_copy(base_copy, lambda s: s.GetPrimAtPath(path).RemoveProperty("physics:lowerLimit"))
    with pytest.raises(AssetError) as info:
        validate_stage(stage)
    assert path in str(info.value) and "physics:lowerLimit" in str(info.value)


def test_missing_dbee_attribute_is_named(base_copy):
    path = f"{ROOT}/joints/left_wheel_joint"
    stage = edited_copy(base_copy, lambda s: s.GetPrimAtPath(path).RemoveProperty("dbee:wheel:ki"))
    with pytest.raises(AssetError) as info:
        validate_stage(stage)
    assert path in str(info.value) and "dbee:wheel:ki" in str(info.value)


def test_body_without_mass_api_is_named(base_copy):
    stage = edited_copy(base_copy, lambda s: s.GetPrimAtPath(f"{ROOT}/base").RemoveProperty("physics:mass"))
    with pytest.raises(AssetError, match=r"/DoubleBee/base\.physics:mass"):
        validate_stage(stage)


def test_missing_asset_file_raises(tmp_path):
    with pytest.raises(AssetError, match="not found"):
        open_stage(tmp_path / "nope.usda")


def test_override_moved_away_from_its_base_names_the_sublayer(base_copy, tmp_path):
    """Moved elsewhere, an override opens over nothing; its missing sublayer is named, not a missing prim."""
    override = tmp_path / "edits" / "heavier.usda"
    override.parent.mkdir()
    write_override(base_copy, {"base.physics:mass": "0.30"}, override)
    moved = tmp_path / "elsewhere" / "deeper" / "heavier.usda"
    moved.parent.mkdir(parents=True)
    moved.write_bytes(override.read_bytes())
    with pytest.raises(AssetError, match=r"sublayer '\.\./base/doublebee\.usda' not found"):
        open_stage(moved)
    assert open_stage(override).GetPrimAtPath("/DoubleBee/base")  # in place it resolves


# ------------------------------------------------------------------------------------------------------
# override layers


def test_write_override_layer(base_copy, tmp_path, device):
    before = base_copy.read_bytes()
    out_dir = tmp_path / "edits"
    out_dir.mkdir()
    out = out_dir / "heavier.usda"
    edits = {"base.physics:mass": "0.30", "left_tilt_joint.dbee:servo:kp": "0.7"}
    write_override(base_copy, edits, out)

    # The base is untouched, byte for byte.
    assert base_copy.read_bytes() == before

    # The override sublayers the base by a relative path and holds only 'over' opinions.
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["../base/doublebee.usda"]
    specs = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: specs.append(p) if p.IsPrimPath() else None)
    assert specs, "override layer holds no prim opinions"
    for path in specs:
        assert layer.GetPrimAtPath(path).specifier == Sdf.SpecifierOver, f"{path} is not an over"
    authored = {str(p) for p in _authored_properties(layer)}
    assert authored == {"/DoubleBee/base.physics:mass", "/DoubleBee/joints/left_tilt_joint.dbee:servo:kp"}
    # The layer carries the base's stage metadata: without it USD opens it Y-up in centimetres.
    base_layer = Sdf.Layer.FindOrOpen(str(base_copy))
    for key in ("upAxis", "metersPerUnit", "kilogramsPerUnit"):
        assert layer.pseudoRoot.GetInfo(key) == base_layer.pseudoRoot.GetInfo(key), key
    assert layer.defaultPrim == base_layer.defaultPrim

    # The pair moves together: relative sublayer still resolves after moving both folders.
    moved = tmp_path / "moved"
    moved.mkdir()
    shutil.copytree(base_copy.parent, moved / "base")
    shutil.copytree(out_dir, moved / "edits")
    kp = RobotDescription().arm.servo_kp.value
    assert load_robot_params(open_stage(moved / "edits" / "heavier.usda")).servo_kp == (0.7, kp)

    # A simulator built from the override sees both changes: Newton's model (mass) and dbee's params (gain).
    sim = Simulator(SimConfig(asset=out, world_count=2, device=device))
    base_idx = sim.index.base_body.numpy()
    np.testing.assert_allclose(sim.model.body_mass.numpy()[base_idx], 0.30, rtol=1e-6)
    assert sim.robot.servo_kp == (0.7, kp)
    np.testing.assert_allclose(sim.params.servo_kp.numpy(), [0.7, kp], rtol=1e-6)
    # Total mass: the base now 0.30 kg instead of its parts' sum.
    base = sum(part.mass.value for part in RobotDescription().base.parts)
    assert sim.robot.total_mass == pytest.approx(RobotDescription().total_mass - base + 0.30, rel=1e-6)


def _authored_properties(layer):
    found = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: found.append(p) if p.IsPropertyPath() else None)
    return found


def test_list_parameters_lists_every_dbee_attribute_with_its_unit():
    entries = list_parameters(open_stage(DEFAULT_ASSET))
    index = {(e.prim, e.attribute): e for e in entries}
    for spec in ATTRIBUTES:
        for path in _prim_paths(spec.prim):
            entry = index.get((path, spec.name))
            assert entry is not None, f"{path}.{spec.name} not listed"
            assert entry.unit == spec.unit and entry.unit not in ("", "?")
            assert entry.doc.startswith(f"[{spec.unit}]")
    # Nothing listed without a unit, and the dbee attributes listed are exactly the specified ones.
    assert all(e.unit and e.unit != "?" for e in entries)
    dbee = {k for k in index if k[1].startswith("dbee:")}
    shipped_options = {("wheel_joint", "dbee:wheel:powerSpeedLimit")}  # held at RPM2POWER.csv's last point
    expected = {(p, s.name) for s in ATTRIBUTES for p in _prim_paths(s.prim)}
    assert dbee == expected | {(p, name) for role, name in shipped_options for p in _prim_paths(role)}
    # The UsdPhysics values are listed too, e.g. every body's mass in kg.
    for body in BODIES:
        assert index[(f"{ROOT}/{body}", "physics:mass")].unit == "kg"


# ------------------------------------------------------------------------------------------------------
# optional effect attributes: unauthored (off) in the shipped asset, authored by an override edit

EFFECT_ATTRIBUTES = {
    "dbee:wheel:torqueSpeedSlope": ("wheel_joint", "N*m*s/rad"),
    "dbee:wheel:rollingResistance": ("wheel_joint", "-"),
    "dbee:rotor:dragTorqueEnabled": ("arm", "-"),
}
# dbee:wheel:powerSpeedLimit is authored in the shipped asset: the wheel power is held at RPM2POWER.csv's last point.


def test_effect_attributes_round_trip_through_an_override(base_copy, tmp_path):
    from dbee.asset import OPTIONAL_ATTRIBUTES
    from dbee.sim import ActuatorParams

    # Absent = off: the shipped asset leaves them unauthored and loads with the effects off.
    stage = open_stage(base_copy)
    for name, (role, _) in EFFECT_ATTRIBUTES.items():
        for path in _prim_paths(role):
            attr = stage.GetPrimAtPath(path).GetAttribute(name)
            assert not (attr and attr.HasAuthoredValue()), f"{path}.{name} is authored in the shipped asset"
    p = load_robot_params(stage)
    assert (p.wheel_torque_speed_slope, p.wheel_rolling_resistance, p.drag_torque_enabled) == ((0, 0), (0, 0), False)
    assert p.wheel_power_speed_limit == (300.0, 300.0)

    # Written through the editing API (distinct left/right values, so a swap would show), loaded back.
    edits = {
        "left_wheel_joint.dbee:wheel:torqueSpeedSlope": "4e-3",
        "right_wheel_joint.dbee:wheel:torqueSpeedSlope": "5.5e-3",
        "left_wheel_joint.dbee:wheel:rollingResistance": "0.03",
        "right_wheel_joint.dbee:wheel:rollingResistance": "0.045",
        "left_arm.dbee:rotor:dragTorqueEnabled": "true",
        "right_arm.dbee:rotor:dragTorqueEnabled": "true",
        "left_wheel_joint.dbee:wheel:powerSpeedLimit": "1000",
        "right_wheel_joint.dbee:wheel:powerSpeedLimit": "1100",
    }
    out = tmp_path / "effects.usda"
    write_override(base_copy, edits, out)
    p = load_robot_params(open_stage(out))
    assert p.wheel_torque_speed_slope == (4e-3, 5.5e-3)  # USD doubles: exact
    assert p.wheel_rolling_resistance == (0.03, 0.045)
    assert p.drag_torque_enabled is True
    assert p.wheel_power_speed_limit == (1000.0, 1100.0)
    # The override holds just these opinions, each documented with its unit like every dbee attribute.
    layer = Sdf.Layer.FindOrOpen(str(out))
    authored = {str(path) for path in _authored_properties(layer)}
    expected = {f"{ROOT}/joints/{s}_wheel_joint.dbee:wheel:{n}" for s in ("left", "right")
                for n in ("torqueSpeedSlope", "rollingResistance", "powerSpeedLimit")}  # fmt: skip
    assert authored == expected | {f"{ROOT}/{s}_arm.dbee:rotor:dragTorqueEnabled" for s in ("left", "right")}
    index = {(e.prim, e.attribute): e for e in list_parameters(open_stage(out))}
    specs = {spec.name: spec for spec, _ in OPTIONAL_ATTRIBUTES}
    for name, (role, unit) in EFFECT_ATTRIBUTES.items():
        assert specs[name].unit == unit and specs[name].prim == role
        for path in _prim_paths(role):
            entry = index[(path, name)]
            assert entry.unit == unit and entry.doc.startswith(f"[{unit}]")
    # The device parameters carry them per wheel.
    params = ActuatorParams.from_robot(p, 3, "cpu")
    np.testing.assert_allclose(params.wheel_torque_speed_slope.numpy(), [4e-3, 5.5e-3], rtol=1e-7)
    np.testing.assert_allclose(params.wheel_rolling_resistance.numpy(), [0.03, 0.045], rtol=1e-7)
    np.testing.assert_allclose(params.wheel_radius.numpy(), p.wheel_radius, rtol=1e-7)
    np.testing.assert_allclose(params.wheel_power_speed_limit.numpy(), [1000.0, 1100.0], rtol=1e-7)

    # Switched back off by a second edit of the same attributes.
    off = {k: ("false" if k.endswith("Enabled") else "0") for k in edits}
    write_override(base_copy, off, tmp_path / "off.usda")
    p = load_robot_params(open_stage(tmp_path / "off.usda"))
    assert (p.wheel_torque_speed_slope, p.wheel_rolling_resistance, p.drag_torque_enabled) == ((0, 0), (0, 0), False)
    assert p.wheel_power_speed_limit == (0.0, 0.0)


@pytest.mark.parametrize(
    ("edits", "where"),
    [
        ({"left_wheel_joint.dbee:wheel:torqueSpeedSlope": "-1e-3"}, "/DoubleBee/joints/left_wheel_joint"),
        ({"right_wheel_joint.dbee:wheel:rollingResistance": "nan"}, "/DoubleBee/joints/right_wheel_joint"),
        # One kernel switch for both rotors: an asset that enables one arm only is ambiguous.
        ({"left_arm.dbee:rotor:dragTorqueEnabled": "true"}, "/DoubleBee/left_arm"),
        ({"right_arm.dbee:rotor:dragTorqueEnabled": "maybe"}, "/DoubleBee/right_arm"),
    ],
)
def test_bad_effect_attribute_is_refused(base_copy, tmp_path, edits, where):
    out = tmp_path / "bad.usda"
    with pytest.raises(AssetError) as info:
        write_override(base_copy, edits, out)
    attribute = next(iter(edits)).rsplit(".", 1)[1]
    assert where in str(info.value) and attribute in str(info.value), str(info.value)
    assert not out.exists()


# ------------------------------------------------------------------------------------------------------
# bad files and bad destinations: one line naming the file and the fix, the base never touched


@pytest.mark.parametrize(
    ("content", "says"),
    [
        (b"", "not a valid usda layer"),
        (b'#usda 1.0\n(\n def Xform "A" {\n', "Expected )"),
        (bytes(range(256)) * 8, "not a valid usda layer"),
        (b"#usda 1.0\n", "no /DoubleBee prim"),
    ],
    ids=["empty", "syntax-error", "random", "not-a-robot"],
)
def test_an_unreadable_asset_is_one_clear_error(tmp_path, content, says):
    path = tmp_path / "robot.usda"
    path.write_bytes(content)
    with pytest.raises(AssetError) as info:
        open_stage(path)
    message = str(info.value)
    assert str(path) in message and says in message and "\n" not in message


def test_a_truncated_asset_is_one_clear_error(tmp_path):
    path = tmp_path / "robot.usda"
    path.write_bytes(DEFAULT_ASSET.read_bytes()[:3000])
    with pytest.raises(AssetError, match="not a readable USD layer") as info:
        open_stage(path)
    assert "\n" not in str(info.value)


def test_an_override_never_replaces_its_base(base_copy, tmp_path):
    before = base_copy.read_bytes()
    with pytest.raises(AssetError, match="is the base asset itself"):
        write_override(base_copy, {"base.physics:mass": "3.0"}, base_copy)
    with pytest.raises(AssetError, match="is a folder"):
        write_override(base_copy, {"base.physics:mass": "3.0"}, tmp_path)
    with pytest.raises(AssetError, match="does not exist"):
        write_override(base_copy, {"base.physics:mass": "3.0"}, tmp_path / "missing" / "robot.usda")
    assert base_copy.read_bytes() == before


def test_every_value_of_the_shipped_asset_names_its_source():
    """issue 36: ``edit_asset.py --list`` shows each value with its unit and its source (paper, reference
    implementation, data, or an assumption with its reason), read from the USD's customData."""
    missing = [
        f"{e.prim}.{e.attribute}"
        for e in list_parameters(open_stage(DEFAULT_ASSET))
        if not e.source and e.attribute != "dbee:rotor:calibrationSource"  # that one is itself the source
    ]
    assert not missing, f"values without a source: {missing}"
    sources = {
        e.attribute: e.source for e in list_parameters(open_stage(DEFAULT_ASSET)) if e.prim.endswith("_wheel_joint")
    }
    assert "fig_actuation_limits.py" in sources["dbee:wheel:torqueLimit"]  # SPEC §6's figure, by its file
