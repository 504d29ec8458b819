"""Truth cases for library effects beyond supply voltage and command delay (issue 7 §5), analysed blind.

``dbee.sysid.truth.EFFECT_CASES``: ``ground_effect`` (the rotor kernel's Cheeseman-Bennett term, R = 0.0635 m,
flights 0.03-0.2 m above resting height) and ``rotor_lag`` (rotor time constant 0.08 s against the declared
0.03 s, flown in its own Simulator: the time constant is per rotor, not per world). The null log of the same
pipeline is tested in test_replay.py (it yields nothing). Same settings as test_replay.py: physics_dt 2.5e-3 s
for truth and replay, 4 flights x 1.6 s per case, the .tlog read back.

Also here: the asset/simulator side of the ground effect (an optional asset attribute written through the
editing API, measured on the ground plane and on a terrain mesh).
"""

from __future__ import annotations

import numpy as np
import pytest

from dbee.sim import DEFAULT_ASSET, GROUND_MESH, GROUND_PLANE, SimConfig, Simulator
from dbee.sysid.replay import ReplayConfig, Replayer, analyse_flight, read_flight
from dbee.sysid.truth import EFFECT_CASES, PROPELLER_RADIUS, TRUE_TIME_CONSTANT, TruthConfig, make_logs

DT = 2.5e-3  # [s] CPU-fast physics step, the same for the truth and the replay (test_replay.py)


@pytest.fixture(scope="module")
def analyses(tmp_path_factory):
    logs = make_logs(tmp_path_factory.mktemp("effects"), cases=EFFECT_CASES,
                     config=TruthConfig(flights=4, duration_s=1.6, physics_dt=DT))  # fmt: skip
    replayer = Replayer(ReplayConfig(physics_dt=DT, world_count=64, bootstrap=60, segment_s=0.8))
    return {name: analyse_flight(read_flight(files["tlog"]), replayer) for name, files in logs.items()}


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


def test_ground_effect_becomes_an_asset_edit(analyses, tmp_path):
    """The identified effective radius becomes dbee:rotor:groundEffectRadius on both arms (an optional
    attribute the shipped asset leaves unauthored: the override authors it), and the simulator loads it."""
    import json

    from dbee.asset import load_robot_params, open_stage
    from dbee.sysid.report import write_flight_report

    a = analyses["ground_effect"]
    radius = _effects(a)[("thrust", "ground_effect")]["parameters"]["radius"]
    written = write_flight_report(a, tmp_path / "ge", DEFAULT_ASSET)
    edits = json.loads(written["asset_edits"].read_text())
    assert set(edits["edits"]) == {f"{arm}.dbee:rotor:groundEffectRadius" for arm in ("left_arm", "right_arm")}
    assert edits["missing_attributes"] == [] and edits["not_storable"] == []
    assert all(float(v) == pytest.approx(radius, rel=1e-5) for v in edits["edits"].values())
    robot = load_robot_params(open_stage(written["override"]))
    assert robot.ground_effect_radius == pytest.approx((radius, radius), rel=1e-5)


def test_ground_effect_asset_attribute_enters_the_simulation(tmp_path):
    """dbee:rotor:groundEffectRadius: unauthored in the shipped asset (off, R = 0), authored by an override
    edit; the thrust gain over R = 0 is 1/(1 - (R/4z)^2) with z the hub height over the z = 0 plane, or over a
    terrain's surface mesh (a flat tile's top is also z = 0, so both agree)."""
    from dbee.actuation import rotor_speed_for_pwm
    from dbee.asset import write_override
    from dbee.terrain import flat, write_usd

    base = Simulator(SimConfig(world_count=1, device="cpu", physics_dt=DT))
    assert base.robot.ground_effect_radius == (0.0, 0.0)
    assert np.all(base.params.ground_effect_radius.numpy() == 0.0)
    edits = {f"{s}_arm.dbee:rotor:groundEffectRadius": str(PROPELLER_RADIUS) for s in ("left", "right")}
    override = tmp_path / "ge.usda"
    write_override(DEFAULT_ASSET, edits, override)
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
