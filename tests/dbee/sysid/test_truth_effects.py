"""Truth cases for library effects beyond supply voltage and command delay (issue 7 §5), analysed blind.

``dbee.sysid.truth.EFFECT_CASES``: ``ground_effect`` (the rotor kernel's Cheeseman-Bennett term, R = 0.0635 m,
flights 0.03-0.2 m above resting height), ``rotor_lag`` (rotor time constant 0.08 s against the declared
0.03 s, flown in its own Simulator: the time constant is per rotor, not per world) and ``rotor_drag_torque``
(the rotors' drag reaction torque, k = 0.016 m, switched off in the declared model; flights with a roll loop
and a differential-thrust dither, in their own Simulator), ``rolling_resistance`` (C_rr = 0.04) and
``back_emf_torque_limit`` (b = 0.0075 N*m*s/rad), both driving on the ground. The null log of the same
pipeline is tested in test_replay.py (it yields nothing). Same settings as test_replay.py: physics_dt 2.5e-3 s
for truth and replay, 4 flights x 1.6 s per case, the .tlog read back.

Also here: the asset/simulator side of the ground effect (an optional asset attribute written through the
editing API, measured on the ground plane and on a terrain mesh).
"""

from __future__ import annotations

import numpy as np
import pytest

from dbee.sim import FIVE_INCH_ASSET, GROUND_MESH, GROUND_PLANE, SimConfig, Simulator
from dbee.sysid.analysis import analyse_flight
from dbee.sysid.flight import read_flight
from dbee.sysid.replay import ReplayConfig, Replayer
from dbee.sysid.truth import (
    EFFECT_CASES,
    PROPELLER_RADIUS,
    TRUE_DRAG_COEFFICIENT,
    TRUE_ROLLING_RESISTANCE,
    TRUE_TIME_CONSTANT,
    TRUE_TORQUE_SPEED_SLOPE,
    TruthConfig,
    make_logs,
)

DT = 2.5e-3  # [s] CPU-fast physics step, the same for the truth and the replay (test_replay.py)
# These truths are the 5-inch robot's (assets/doublebee_5in, the default asset before ec2c975), and so is the asset
# every case here flies, replays and edits: the ground effect's R = 0.0635 m is its 5 in propeller, whose hubs fly
# 0.1-0.3 m up (the paper's robot carries its rotors 0.44 m above the axle, >= 4 R even for a 10 in propeller: a
# gain under 0.5 %, nothing to identify); the drag torque k = 0.016 m is a 5 in propeller's; the back-EMF slope is
# set against its 0.15 N*m wheel motors; the roll and pitch loops and the drive PWM are tuned on its 0.38 kg. On
# the paper's 3.22 kg inverted pendulum (measured): ground-effect gain 1.001 at the hubs, so nothing found; the
# rotor_lag truth 0.08 s sits near its declared 0.06 s (held-out gain 0.48 -> 0.33 N, test needs < 0.6x); and
# the drive flights slip (0.96 m/s, 2.2 m/s) under the 5-inch pitch loop. test_replay.py's cases (null, supply
# voltage, command delay) fly the paper's robot.
ASSET = FIVE_INCH_ASSET


@pytest.fixture(scope="module")
def analyses(tmp_path_factory):
    logs = make_logs(tmp_path_factory.mktemp("effects"), cases=EFFECT_CASES,
                     config=TruthConfig(flights=4, duration_s=1.6, physics_dt=DT, asset=ASSET))  # fmt: skip
    replayer = Replayer(ReplayConfig(asset=ASSET, physics_dt=DT, world_count=64, bootstrap=60, segment_s=0.8))
    out = {name: analyse_flight(read_flight(files["tlog"]), replayer) for name, files in logs.items()}
    out["_diagnostics"] = {name: files["diagnostics"] for name, files in logs.items()}
    return out


def _effects(analysis):
    return {(e["output"], e["name"]): e for e in analysis.summary()["effects"]}


def _multi_step_drops(analysis, factor: float) -> None:
    for metric in ("height_rmse", "vertical_speed_rmse"):
        multi = analysis.multi_step[metric]
        assert multi["after"] < factor * multi["before"], (metric, multi["before"], multi["after"])


def test_ground_effect_named_and_recovered(analyses):
    """Only the thrust output is affected (power at a fixed PWM is not), and the fitted effective radius is
    the propeller's. Measured: R = 0.0647 m [0.0625, 0.0669] vs 0.0635; held-out one-step thrust 0.049 ->
    0.039 N (the accelerometer noise floor, 0.1 m/s^2 x 0.38 kg); multi-step 3.3 -> 2.3 mm, 0.023 -> 0.013 m/s."""
    a = analyses["ground_effect"]
    found = _effects(a)
    assert list(found) == [("thrust", "ground_effect")]
    e = found[("thrust", "ground_effect")]
    lo, hi = e["intervals"]["radius"]
    assert lo <= PROPELLER_RADIUS <= hi
    assert e["error_after"] < 0.9 * e["error_before"]
    assert a.model == {"ground_effect_radius": pytest.approx(e["parameters"]["radius"])}
    _multi_step_drops(a, 0.85)


def test_rotor_lag_named_and_recovered(analyses):
    """A slower rotor than declared: rotor_lag on thrust (and on power), nothing else, its parameter the
    TOTAL time constant fitted through the rotor kernel's law (RotorTimeConstant: null = the declared 0.03 s),
    the truth's 0.08 s inside its interval. (A second lag in series with the declared one, RotorLag, only
    approximates one longer lag: it gave 0.03 + 0.057 s [0.053, 0.061], the truth outside.) Measured: thrust
    0.0799 s [0.0762, 0.0819], power 0.0789 s [0.0780, 0.0810]; one-step thrust 0.135 -> 0.039 N (the noise
    floor), power 3.7 -> 0.56 W; multi-step 11.1 -> 2.3 mm, 0.068 -> 0.014 m/s."""
    a = analyses["rotor_lag"]
    found = _effects(a)
    assert ("thrust", "rotor_lag") in found
    assert {name for _, name in found} == {"rotor_lag"}
    for e in found.values():
        assert e["error_after"] < 0.6 * e["error_before"]
        assert e["intervals"]["time_constant"][0] > a.nominal["rotor_time_constant"]  # the null is excluded
    e = found[("thrust", "rotor_lag")]
    lo, hi = e["intervals"]["time_constant"]
    assert lo <= TRUE_TIME_CONSTANT <= hi
    assert e["parameters"]["time_constant"] == pytest.approx(TRUE_TIME_CONSTANT, rel=0.05)
    assert a.model == {"time_constant": pytest.approx(e["parameters"]["time_constant"])}
    _multi_step_drops(a, 0.5)


def test_rotor_drag_torque_named_and_recovered(analyses):
    """The yaw output appears only where the rotors' thrusts differ (the drag-torque flights; the symmetric hops
    of the other cases have none), and there the drag reaction torque is named with the truth's k inside its
    interval. Its basis is the simulated sensitivity (a second replay with the term on): the analytic
    -k sum(s T) gave 0.0149 m [0.0144, 0.0153], the truth outside, because the tilt servos give under the yaw
    acceleration and the tilted thrusts push back. Measured: k = 0.0157 m [0.0152, 0.0162] vs 0.016; held-out
    one-step yaw torque 4.2e-3 -> 3.5e-3 N*m (gyro noise 0.01 rad/s differenced over 20 ms is 3.4e-3 N*m on
    the 4.8e-3 kg*m^2 yaw inertia); multi-step yaw rate 0.052 -> 0.012 rad/s; height and vertical speed
    unchanged (the term is a pure yaw torque)."""
    a = analyses["rotor_drag_torque"]
    found = _effects(a)
    assert list(found) == [("yaw_torque", "rotor_drag_torque")]
    e = found[("yaw_torque", "rotor_drag_torque")]
    lo, hi = e["intervals"]["drag_coefficient"]
    assert lo <= TRUE_DRAG_COEFFICIENT <= hi
    assert e["error_after"] < 0.9 * e["error_before"]
    assert a.model == {"drag_torque_coefficient": pytest.approx(e["parameters"]["drag_coefficient"])}
    yaw = a.multi_step["yaw_rate_rmse"]
    assert yaw["after"] < 0.4 * yaw["before"], yaw
    height = a.multi_step["height_rmse"]
    assert height["after"] == pytest.approx(height["before"], rel=0.02)
    for name in ("ground_effect", "rotor_lag"):
        assert "yaw_torque" not in analyses[name].data, name


def test_ground_effect_becomes_an_asset_edit(analyses, tmp_path):
    """The identified effective radius becomes dbee:rotor:groundEffectRadius on both arms (an optional
    attribute the shipped asset leaves unauthored: the override authors it), and the simulator loads it."""
    import json

    from dbee.asset import load_robot_params, open_stage
    from dbee.sysid.report import write_flight_report

    a = analyses["ground_effect"]
    radius = _effects(a)[("thrust", "ground_effect")]["parameters"]["radius"]
    written = write_flight_report(a, tmp_path / "ge", ASSET)
    edits = json.loads(written["asset_edits"].read_text())
    assert set(edits["edits"]) == {f"{arm}.dbee:rotor:groundEffectRadius" for arm in ("left_arm", "right_arm")}
    assert edits["missing_attributes"] == [] and edits["not_storable"] == []
    assert all(float(v) == pytest.approx(radius, rel=1e-5) for v in edits["edits"].values())
    robot = load_robot_params(open_stage(written["override"]))
    assert robot.ground_effect_radius == pytest.approx((radius, radius), rel=1e-5)


def test_rotor_drag_torque_becomes_an_asset_edit(analyses, tmp_path):
    """The identified k becomes dbee:rotor:dragTorqueCoefficient on both arms with dbee:rotor:dragTorqueEnabled
    switched on (the shipped asset declares k = 0.012 m but leaves the term off), and a replayer on the override
    applies it: its declared model is the corrected one, so the drag-torque log leaves no yaw effect to find."""
    import json

    from dbee.asset import load_robot_params, open_stage
    from dbee.sysid.report import write_flight_report

    a = analyses["rotor_drag_torque"]
    k = _effects(a)[("yaw_torque", "rotor_drag_torque")]["parameters"]["drag_coefficient"]
    written = write_flight_report(a, tmp_path / "drag", ASSET)
    edits = json.loads(written["asset_edits"].read_text())
    names = ("dbee:rotor:dragTorqueCoefficient", "dbee:rotor:dragTorqueEnabled")
    assert set(edits["edits"]) == {f"{arm}.{n}" for arm in ("left_arm", "right_arm") for n in names}
    assert edits["missing_attributes"] == [] and edits["not_storable"] == []
    robot = load_robot_params(open_stage(written["override"]))
    assert robot.drag_torque_enabled
    assert robot.drag_torque_coefficient == pytest.approx((k, k), rel=1e-5)
    replayer = Replayer(ReplayConfig(asset=written["override"], physics_dt=DT, world_count=8))
    assert replayer.nominal["drag_torque_coefficient"] == pytest.approx((k, k), rel=1e-5)


def test_ground_effect_asset_attribute_enters_the_simulation(tmp_path):
    """dbee:rotor:groundEffectRadius: unauthored in the shipped asset (off, R = 0), authored by an override
    edit; the thrust gain over R = 0 is 1/(1 - (R/4z)^2) with z the hub height over the z = 0 plane, or over a
    terrain's surface mesh (a flat tile's top is also z = 0, so both agree)."""
    from dbee.actuation import rotor_speed_for_pwm
    from dbee.asset import write_override
    from dbee.terrain import flat, write_usd

    base = Simulator(SimConfig(asset=ASSET, world_count=1, device="cpu", physics_dt=DT))
    assert base.robot.ground_effect_radius == (0.0, 0.0)
    assert np.all(base.params.ground_effect_radius.numpy() == 0.0)
    edits = {f"{s}_arm.dbee:rotor:groundEffectRadius": str(PROPELLER_RADIUS) for s in ("left", "right")}
    override = tmp_path / "ge.usda"
    write_override(ASSET, edits, override)
    terrain = tmp_path / "flat.usda"
    write_usd(flat(size=4.0), terrain)
    for config, mode in ((SimConfig(), GROUND_PLANE), (SimConfig(terrain=terrain), GROUND_MESH)):
        sim = Simulator(SimConfig(asset=override, world_count=2, device="cpu", physics_dt=DT,
                                  terrain=config.terrain))  # fmt: skip
        assert sim.robot.ground_effect_radius == pytest.approx((PROPELLER_RADIUS,) * 2)
        assert sim.ground_mode == mode
        radius = sim.params.ground_effect_radius.numpy()
        radius[1] = 0.0  # world 1: the declared model
        sim.params.ground_effect_radius.assign(radius)
        w = float(rotor_speed_for_pwm(sim.robot.hover_pwm() - 80.0, sim.robot))  # below hover: stays on its wheels
        sim.reset(command=np.array([w, -w, 0, 0, 0, 0]))
        sim.set_command(np.array([w, -w, 0, 0, 0, 0]))
        sim.step()
        body_q = sim.state.physics.body_q.numpy()
        arms = sim.index.arm_body.numpy()
        hub_z = np.array([body_q[arms[0, k], 2] + sim.robot.rotor_position[k][2] for k in range(2)])  # arms level
        thrust = sim.state.actuators.thrust.numpy()
        gain = 1.0 / (1.0 - (PROPELLER_RADIUS / (4.0 * hub_z)) ** 2)
        assert np.all(gain > 1.015)  # ~+2.1 % at the resting hub height: far above float32 rounding
        np.testing.assert_allclose(thrust[0] / thrust[1], gain, rtol=1e-4)


def test_rolling_resistance_named_and_recovered(analyses):
    """Ground driving on rotors below hover (43-79 % of the weight), the pitch held by the tilt servos: the
    wheel-force output (m a_x on ground rows) appears only for this log (the other cases stand still on the
    ground), and rolling resistance is named on it, nothing else anywhere, with the truth's C_rr inside its
    interval. The truth keeps the base box off the floor (lowest corner >= 5.3 mm up) and the wheels rolling
    (slip <= 0.02 m/s): no contact the replay does not know. Its basis is the simulated sensitivity (the analytic
    -N sign(v) is 2.3x larger: the wheel PI makes up most of the resistance within a period; fitted with it,
    C_rr came out at 0.017). The replays force the base onto a Rauch-Tung-Striebel smoother's horizontal state
    (logged position, velocity and accelerometer: flight.fused_state), so the wheel PI integrals the multi-step
    windows start with are the travelled distance's, not a random walk of the velocity noise; with the 5-row
    centred mean of the velocity used before, forward speed ROSE with the true effect on (0.0166 -> 0.0192 m/s).
    Measured: C_rr = 0.037 [0.030, 0.044] vs 0.04; held-out one-step wheel force 0.057 -> 0.048 N; multi-step
    forward speed 0.0204 -> 0.0088 m/s over 0.4 s windows (against the smoothed state). Height is unchanged (the
    term acts along the ground)."""
    a = analyses["rolling_resistance"]
    diagnostics = analyses["_diagnostics"]["rolling_resistance"]
    assert diagnostics["min_box_clearance"] > 2e-3, diagnostics
    assert diagnostics["max_slip"] < 0.05, diagnostics
    found = _effects(a)
    assert list(found) == [("wheel_force", "rolling_resistance")]
    e = found[("wheel_force", "rolling_resistance")]
    lo, hi = e["intervals"]["rolling_coefficient"]
    assert lo <= TRUE_ROLLING_RESISTANCE <= hi
    assert lo > 0.0  # the null is excluded
    assert e["error_after"] < 0.95 * e["error_before"]
    assert a.model == {"rolling_resistance": pytest.approx(e["parameters"]["rolling_coefficient"])}
    forward = a.multi_step["forward_speed_rmse"]
    assert forward["after"] < 0.7 * forward["before"], forward
    height = a.multi_step["height_rmse"]
    assert height["after"] == pytest.approx(height["before"], rel=0.02)
    for name in ("ground_effect", "rotor_lag", "rotor_drag_torque"):
        assert "wheel_force" not in analyses[name].data, name
        assert "forward_speed_rmse" not in analyses[name].multi_step, name


def test_rolling_resistance_becomes_an_asset_edit(analyses, tmp_path):
    """The identified C_rr becomes dbee:wheel:rollingResistance on both wheel joints (an optional attribute the
    shipped asset leaves unauthored), and the simulator and a replayer on the override load it."""
    import json

    from dbee.asset import load_robot_params, open_stage
    from dbee.sysid.report import write_flight_report

    a = analyses["rolling_resistance"]
    c_rr = _effects(a)[("wheel_force", "rolling_resistance")]["parameters"]["rolling_coefficient"]
    written = write_flight_report(a, tmp_path / "rr", ASSET)
    edits = json.loads(written["asset_edits"].read_text())
    assert set(edits["edits"]) == {f"{s}_wheel_joint.dbee:wheel:rollingResistance" for s in ("left", "right")}
    assert edits["missing_attributes"] == [] and edits["not_storable"] == []
    robot = load_robot_params(open_stage(written["override"]))
    assert robot.wheel_rolling_resistance == pytest.approx((c_rr, c_rr), rel=1e-5)
    replayer = Replayer(ReplayConfig(asset=written["override"], physics_dt=DT, world_count=8))
    assert replayer.nominal["wheel_rolling_resistance"] == pytest.approx((c_rr, c_rr), rel=1e-5)


def test_back_emf_torque_limit_named_and_recovered(analyses):
    """Wheel motors with a 20 rad/s free speed (b = 0.0075 N*m*s/rad on the 0.15 N*m stall torque), driven towards
    24-32 rad/s: the truth's speed stops at ~20 rad/s where the declared model's runs on to 25-32 rad/s. Only this
    log saturates its wheel loop (encoder speed short of the reference by > 3 rad/s on >= 10 rows; the rolling-
    resistance log falls short by 2.2 rad/s at most), so only it gets the candidate, fitted on two one-step
    response replays at 0.9 and 1.1 b_0 (b_0 = tau_s / the saturated rows' median speed) and the declared model.
    Measured: b = 0.00753 [0.00749, 0.00754] vs 0.0075; held-out one-step wheel force 0.643 -> 0.065 N; multi-step
    forward speed 0.089 -> 0.023 m/s; rolling resistance not named. A residual structure in the wheel speed remains
    (held-out R^2 0.3), reported as unexplained."""
    a = analyses["back_emf_torque_limit"]
    diagnostics = analyses["_diagnostics"]["back_emf_torque_limit"]
    assert diagnostics["max_slip"] < 0.05, diagnostics
    found = _effects(a)
    assert list(found) == [("wheel_force", "back_emf_torque_limit")]
    e = found[("wheel_force", "back_emf_torque_limit")]
    lo, hi = e["intervals"]["torque_speed_slope"]
    assert lo <= TRUE_TORQUE_SPEED_SLOPE <= hi
    assert lo > 0.0
    assert e["error_after"] < 0.3 * e["error_before"]
    assert a.model == {"torque_speed_slope": pytest.approx(e["parameters"]["torque_speed_slope"])}
    forward = a.multi_step["forward_speed_rmse"]
    assert forward["after"] < 0.5 * forward["before"], forward
    for name in ("rolling_resistance", "rotor_drag_torque", "ground_effect", "rotor_lag"):
        assert all(n != "back_emf_torque_limit" for _, n in _effects(analyses[name])), name


def test_back_emf_torque_limit_becomes_an_asset_edit(analyses, tmp_path):
    """The identified slope becomes dbee:wheel:torqueSpeedSlope on both wheel joints, and a replayer on the
    override declares it."""
    import json

    from dbee.sysid.report import write_flight_report

    a = analyses["back_emf_torque_limit"]
    b = _effects(a)[("wheel_force", "back_emf_torque_limit")]["parameters"]["torque_speed_slope"]
    written = write_flight_report(a, tmp_path / "bemf", ASSET)
    edits = json.loads(written["asset_edits"].read_text())
    assert set(edits["edits"]) == {f"{s}_wheel_joint.dbee:wheel:torqueSpeedSlope" for s in ("left", "right")}
    assert edits["missing_attributes"] == [] and edits["not_storable"] == []
    replayer = Replayer(ReplayConfig(asset=written["override"], physics_dt=DT, world_count=8))
    assert replayer.nominal["wheel_torque_speed_slope"] == pytest.approx((b, b), rel=1e-5)
