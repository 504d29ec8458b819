"""End to end over UDP loopback, lock-step, on the 8 cm gap in Newton: the decoupled controller's two
presets and an exported (untrained) ONNX policy through the same runtime and simulated vehicle.

Checks the pipeline, not a trained policy's success: commands arrive at the outputs, telemetry flows
without failsafes, both tlogs and the CSV are written, the paper's metrics and the four-panel figure are
computed from the logs, and the decoupled presets behave as designed (Decouple-1 leans back towards its
reference and drives forward; Decouple-2 stays nearer level; both within their PWM range).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from dbee.tasks.stair import StairTaskConfig

from dbee.baseline import PRESETS, load_default_robot
from dbee.deploy import metrics
from dbee.deploy.contract import PolicyContract
from dbee.deploy.hil import TrialConfig, run_trial
from dbee.deploy.policy import DecoupledPolicy, OnnxPolicy
from dbee.deploy.terrain_map import TerrainSpec
from dbee.export import export_policy, random_observations
from dbee.learning.ppo import PPOConfig, TrainConfig

TERRAIN = TerrainSpec("gap8", stair_distance=0.45)
TRIAL = TrialConfig(terrain=TERRAIN, duration_s=2.6, physics_dt=2.0e-3)  # ~1 s until armed, then 1.6 s active


def untrained_checkpoint(path):
    """A checkpoint in dbee.learning.ppo's format around a freshly initialised actor (no training: the
    export test trains one; here only the pipeline matters)."""
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    ppo = PPOConfig(actor_hidden=(16, 16), critic_hidden=(16, 16))
    cfg = TrainConfig(ppo=ppo, iterations=0)
    task = StairTaskConfig(world_count=4, device="cpu", terrain="gap8")
    torch.manual_seed(0)
    actor = MLPModel(
        TensorDict({"policy": torch.zeros(1, 58)}, batch_size=[1]),
        {"actor": ["policy"]},
        "actor",
        6,
        hidden_dims=[16, 16],
        activation="elu",
        obs_normalization=True,
        distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0},
    )
    torch.save(
        {
            "alg": {"actor_state_dict": actor.state_dict()},
            "iteration": 0,
            "env_steps": 0,
            "wall_s": 0.0,
            "config": {**cfg.to_dict(), "task": task.to_dict()},
        },
        path,
    )
    return actor


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    root = tmp_path_factory.mktemp("hil")
    actor = untrained_checkpoint(root / "checkpoint.pt")
    recorded = random_observations(actor, 200, seed=1)  # the export test records in the task; this one needn't
    export_policy(root / "checkpoint.pt", root / "deploy", recorded=recorded, progress=False)
    contract = PolicyContract.load(root / "deploy" / "policy.onnx")
    out = {}
    for name, controller in (("decouple_1", DecoupledPolicy(1, contract.layout)),
                             ("decouple_2", DecoupledPolicy(2, contract.layout)),
                             ("rl", OnnxPolicy(root / "deploy" / "policy.onnx", contract))):  # fmt: skip
        trial = run_trial(controller, contract, TRIAL, root / name, progress=False)
        series = metrics.trial_series(trial["vehicle_tlog"], trial["runtime_tlog"])
        out[name] = (trial, series, metrics.trial_metrics(series, TERRAIN))
    return root, out


def test_commands_telemetry_and_logs_flow(trials):
    root, out = trials
    for name, (trial, series, m) in out.items():
        assert not trial["crashed"], name
        assert trial["failsafe"] in ("", "action_out_of_range"), (name, trial["failsafe"])
        assert trial["active_cycles"] > 50 or trial["failsafe"], name
        for key in ("vehicle_tlog", "runtime_tlog", "runtime_csv"):
            assert (root / name / key.replace("_tlog", ".tlog").replace("_csv", ".csv")).stat().st_size > 1000
        assert trial["counts"].get("malformed", 0) == 0 and trial["counts"]["accepted"] > 500
        # Power below what the robot can draw at all: both rotors at 2000 µs and both wheels at stall.
        robot = load_default_robot()
        ceiling = sum(max(np.polyval(robot.power_polynomial[k], 1.0), 0.0) for k in range(2))  # x = 1: 2000 µs
        ceiling += sum(np.polyval(robot.wheel_power_polynomial[k], 0.0) for k in range(2))
        assert m["window_s"] > 1.0 and 0.0 < m["energy_j"] and 0.0 < m["power_w_mean"] < ceiling
        # ∫V·I dt of the logged BATTERY_STATUS (mV, cA at 50 Hz) over the whole trial matches the simulator's
        # own energy integral (1 ms steps): the logs carry the power model faithfully.
        logged = float(np.sum(0.5 * (series.power_w[1:] + series.power_w[:-1]) * np.diff(series.t_power)))
        assert logged == pytest.approx(trial["energy_j_simulator"], rel=0.03), name
    csv = (root / "rl" / "runtime.csv").read_text().splitlines()
    assert csv[0].startswith("cycle,t_s,period_ms") and len(csv) > 100


def test_decoupled_presets_behave_as_designed(trials):
    _, out = trials
    d1, d2 = out["decouple_1"][2], out["decouple_2"][2]
    print(metrics.comparison_table({name: m for name, (_, _, m) in out.items()}))
    # Decouple-1 leans back towards -80 deg on its 0.7 rad/s reference ramp: over the 1.6 s active here the
    # reference reaches -64 deg, its mean over the window about -32 deg.
    ramp_end = math.degrees(-PRESETS[1].reference_rate * (TRIAL.duration_s - 1.0))
    assert d1["pitch_deg_mean"] < 0.25 * ramp_end and d1["pitch_deg_peak"] < 0.5 * ramp_end, d1
    # Stands nearer level; the wheels' reaction torque tips it back a little (the paper's mean: -6.9 deg).
    assert abs(d2["pitch_deg_mean"]) < 10.0 and d2["pitch_deg_mean"] > d1["pitch_deg_mean"] + 3.0, d2
    assert d1["speed_mean"] > 0.05 and d1["distance_m"] > 0.1  # drives towards the step
    for m, preset in ((d1, PRESETS[1]), (d2, PRESETS[2])):
        assert preset.pwm_min <= m["pwm_min"] <= m["pwm_mean"] <= m["pwm_max"] <= preset.pwm_max  # its PWM range


def test_metrics_table_and_figure(trials):
    root, out = trials
    results = {name: m for name, (_, _, m) in out.items()}
    table = metrics.comparison_table(results)
    assert "energy_j" in table and "average power of rl vs decouple_1" in table
    png = metrics.plot_comparison({n: s for n, (_, s, _) in out.items()}, results, root / "comparison.png")
    assert png.stat().st_size > 10_000
    for m in results.values():
        assert math.isfinite(m["pitch_deg_std"]) and m["phases"]["window_end_s"] == pytest.approx(m["window_s"])
    assert np.all(np.diff(out["decouple_1"][1].energy_j) >= -1e-9)  # accumulated energy never decreases
