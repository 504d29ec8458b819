"""scripts/sysid_loop.py and the task's model switches: the pack voltage reaches the simulator (the corrected
model's thrust and power at a fixed PWM scale as (V/V_ref)^a and ^b, the nominal model's do not), the
corrected model at V_ref is the nominal one, bad voltages and sysid folders are refused, and a tiny run
writes loop.json with both rows."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from dbee.tasks.stair import StairTask, StairTaskConfig
from script_module import load_script

from dbee.actuation import rotor_speed_for_pwm
from dbee.asset import load_robot_params, open_stage, write_override
from dbee.sim import DEFAULT_ASSET

REPO = Path(__file__).resolve().parents[2]

evaluate = load_script("scripts/evaluate.py")
sysid_loop = load_script("scripts/sysid_loop.py")

THRUST_EXPONENT, POWER_EXPONENT = 1.603, 2.275  # [-] the bench fit of scripts/sysid.py
# [V] a loaded pack (3.6 V a cell) of the shipped asset's cell count, below its V_ref: 21.6 V of the paper's robot's
# 6S pack, whose rotor fit (PWM2TE.csv) holds at 22.2 V
V_REF = load_robot_params(open_stage(DEFAULT_ASSET)).reference_voltage[0]
PACK = 3.6 * round(V_REF / 3.7)


@pytest.fixture(scope="module")
def sysid_dir(tmp_path_factory) -> Path:
    """What scripts/sysid.py --asset leaves behind: asset_edits.json and its override layer (written here
    with dbee.asset.write_override directly, so the test needs no bench data)."""
    folder = tmp_path_factory.mktemp("sysid")
    edits = {}
    for arm in ("left_arm", "right_arm"):
        edits[f"{arm}.dbee:rotor:thrustVoltageExponent"] = str(THRUST_EXPONENT)
        edits[f"{arm}.dbee:rotor:powerVoltageExponent"] = str(POWER_EXPONENT)
    override = folder / "doublebee_sysid.usda"
    write_override(DEFAULT_ASSET, edits, override)
    record = {"base": str(DEFAULT_ASSET), "edits": edits, "missing_attributes": [], "written_override": str(override)}
    (folder / "asset_edits.json").write_text(json.dumps(record))
    return folder


@pytest.fixture(scope="module")
def corrected_asset(sysid_dir) -> Path:
    override, base = sysid_loop.corrected_model(sysid_dir)
    assert base == DEFAULT_ASSET.resolve()
    return override


def small_task(tmp_path: Path, asset: Path | None) -> StairTask:
    cfg = StairTaskConfig(
        world_count=2, device="cpu", terrain="flat", micro_geometry=False, randomization=0.0, episode_length_s=1.0,
        terrain_dir=tmp_path, asset=asset, supply_voltage=PACK,
    )  # fmt: skip
    return StairTask(cfg)


def thrust_and_power_at_hover(task: StairTask, reference: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World 0 at the configured pack voltage, world 1 put back to ``reference`` [V]; both rotors commanded
    to the hover PWM for three control steps (the rotor delay and lag leave them short of it). Returns PWM [µs],
    thrust [N] and rotor power [W], (2, 2)."""
    np.testing.assert_allclose(task.sim.params.supply_voltage.numpy(), PACK, rtol=1e-6)  # the config reached it
    task.sim.params.supply_voltage.assign(np.array([PACK, reference], np.float32))
    task.reset()
    speed = float(rotor_speed_for_pwm(task.sim.robot.hover_pwm(), task.sim.robot))
    action = torch.zeros(2, 6)
    action[:, 4:6] = speed / task.mapping.rotor_scale
    for _ in range(3):
        task.step(action)
    act = task.sim.state.actuators
    return act.pwm.numpy(), act.thrust.numpy(), act.rotor_power.numpy()


def test_pack_voltage_scales_thrust_and_power_only_in_the_corrected_model(tmp_path, corrected_asset):
    nominal = small_task(tmp_path / "nominal", None)
    corrected = small_task(tmp_path / "corrected", corrected_asset)
    reference = corrected.sim.robot.reference_voltage[0]
    assert nominal.sim.robot.thrust_voltage_exponent == (0.0, 0.0)
    assert corrected.sim.robot.thrust_voltage_exponent == (THRUST_EXPONENT,) * 2
    # The override layer keeps the robot where the shipped asset has it (upright, in metres).
    assert corrected.rest_height == pytest.approx(nominal.rest_height, abs=1e-6)

    pwm_n, thrust_n, power_n = thrust_and_power_at_hover(nominal, reference)
    pwm_c, thrust_c, power_c = thrust_and_power_at_hover(corrected, reference)
    # Rising to hover through the command delay d and the first-order lag tau: after 3 control steps (60 ms) the
    # speed is (1 - exp(-(60 ms - d) / tau)) of its command, 1281.5 us of 1578.5 on the paper's robot (d 20 ms,
    # tau 60 ms).
    robot = corrected.sim.robot
    hover = robot.hover_pwm()
    risen = 1.0 - math.exp(-(3 * corrected.control_dt - robot.rotor_delay[0]) / robot.rotor_time_constant[0])
    np.testing.assert_allclose(pwm_c, robot.pwm_offset + (hover - robot.pwm_offset) * risen, atol=1.0)
    assert np.all((pwm_c > robot.pwm_offset) & (pwm_c < hover))
    np.testing.assert_allclose(pwm_c, pwm_n, rtol=1e-6)
    np.testing.assert_allclose(thrust_n[0], thrust_n[1], rtol=1e-6)  # nominal: the voltage changes nothing
    np.testing.assert_allclose(power_n[0], power_n[1], rtol=1e-6)
    np.testing.assert_allclose(thrust_c[1], thrust_n[1], rtol=1e-5)  # corrected at V_ref = nominal
    np.testing.assert_allclose(power_c[1], power_n[1], rtol=1e-5)
    ratio = PACK / reference
    np.testing.assert_allclose(thrust_c[0] / thrust_c[1], ratio**THRUST_EXPONENT, rtol=1e-5)  # 0.957: 4.3 % less
    np.testing.assert_allclose(power_c[0] / power_c[1], ratio**POWER_EXPONENT, rtol=1e-5)


def test_loop_writes_both_rows(tmp_path, sysid_dir):
    out = tmp_path / "loop"
    argv = ["--sysid-dir", str(sysid_dir), "--out", str(out), "--supply-voltage", "full", "--terrain",
            "single_stair", "--stair-height", "0.01", "--worlds", "1", "--episodes", "1", "--episode-length", "0.1",
            "--quiet"]  # fmt: skip
    assert sysid_loop.main(sysid_loop.parse_args(argv)) == 0
    loop = json.loads((out / "loop.json").read_text())
    assert set(loop["rows"]) == {"nominal", "corrected"}
    # "full" on the paper's robot: its rotors' 22.2 V reference is a 6S pack, 6 x 4.2 V (3S, 12.6 V, on the 5-inch).
    full = 6 * 4.2
    assert loop["supply_voltage_v"] == pytest.approx(full) and "6S LiPo at 4.2 V/cell" in loop["supply_voltage_reason"]
    nominal, corrected = loop["rows"]["nominal"], loop["rows"]["corrected"]
    for row in (nominal, corrected):
        assert row["episodes"] == 1 and row["success_rate"] == 0.0  # 0.1 s: a timeout
        assert row["energy_j_mean"] > 0.0 and row["power_w_mean"] > 0.0
        assert row["model"]["supply_voltage_v"] == pytest.approx(full)
    assert nominal["model"]["thrust_factor"] == [1.0, 1.0]
    factor = (full / nominal["model"]["reference_voltage_v"][0]) ** POWER_EXPONENT
    assert loop["effect"]["power_factor"] == pytest.approx(factor)  # 1.33 on a full 6S pack
    assert loop["difference"]["energy_j_mean"] == pytest.approx(corrected["energy_j_mean"] - nominal["energy_j_mean"])
    assert loop["difference"]["time_to_goal_s_mean"] is None  # no successes
    assert (out / "nominal" / "summary.json").is_file() and (out / "corrected" / "summary.json").is_file()
    text = (out / "loop.md").read_text()
    assert "| success rate |" in text and "25.20 V" in text


def test_bad_sysid_folder_and_voltage_are_refused(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    args = sysid_loop.parse_args(["--sysid-dir", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert sysid_loop.main(args) == 2
    assert "no asset_edits.json; run scripts/sysid.py" in capsys.readouterr().err
    args = sysid_loop.parse_args(["--sysid-dir", str(tmp_path), "--out", str(tmp_path / "o"), "--supply-voltage", "-1"])
    assert sysid_loop.main(args) == 2
    assert "--supply-voltage -1.0: must be a positive" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        sysid_loop.parse_args(["--sysid-dir", ".", "--out", ".", "--supply-voltage", "flat"])
    assert "give a voltage in V or one of loaded" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["0", "-3", "nan", "inf"])
def test_evaluate_refuses_a_bad_supply_voltage(tmp_path, capsys, value):
    args = evaluate.parse_args(["--supply-voltage", value, "--out", str(tmp_path)])
    assert evaluate.main(args) == 2
    assert "--supply-voltage" in capsys.readouterr().err


def test_evaluate_refuses_a_layer_without_stage_metadata(tmp_path, capsys):
    """A hand-made layer over the asset without upAxis/metersPerUnit opens Y-up in centimetres; evaluating it
    would turn the robot (write_override's layers carry the base's metadata, checked in tests/dbee)."""
    from pxr import Sdf, Usd, UsdGeom

    from dbee.sim import DEFAULT_ASSET

    bare = tmp_path / "bare_override.usda"
    layer = Sdf.Layer.CreateNew(str(bare))
    layer.subLayerPaths.append(str(DEFAULT_ASSET))
    layer.Save()
    assert UsdGeom.GetStageUpAxis(Usd.Stage.Open(str(bare))) == "Y"
    args = evaluate.parse_args(["--asset", str(bare), "--out", str(tmp_path / "out")])
    assert evaluate.main(args) == 2
    assert "opens Y-up" in capsys.readouterr().err


def test_sysid_demo_tiny_run(tmp_path):
    """experiments/sysid_blind/sysid_demo.py end to end on the null case only (2 short flights, CPU-fast step, no
    bench): the log pair is written, analysed blind, reported, and nothing is proposed."""
    sysid_demo = load_script("experiments/sysid_blind/sysid_demo.py")

    out = tmp_path / "demo"
    argv = ["--out", str(out), "--cases", "null", "--flights", "2", "--duration", "0.8", "--physics-dt", "2.5e-3",
            "--bootstrap", "20", "--skip-bench"]  # fmt: skip
    assert sysid_demo.main(argv) == 0
    demo = json.loads((out / "demo.json").read_text())
    assert list(demo["simulated"]) == ["null"] and "bench" not in demo
    assert demo["simulated"]["null"]["identified"] == []
    assert {(out / "logs" / f"null.{ext}").is_file() for ext in ("tlog", "bin")} == {True}
    assert (out / "null" / "report.md").is_file() and (out / "null" / "summary.json").is_file()
