"""scripts/evaluate.py and dbee.evaluation: a tiny end-to-end evaluation writes the summary and its plot,
TorchScript checkpoints load, random actions are seeded, bad arguments fail with a message."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from dbee.tasks.stair import StairTaskConfig
from script_module import load_script

from dbee.actuation import ActionMapping
from dbee.asset import load_robot_params, open_stage
from dbee.evaluation import (
    FAILURE_MODES,
    AirborneWheelScale,
    ConstantController,
    EpisodeRecord,
    PolicyLoadError,
    RandomController,
    load_torchscript_policy,
    summarize,
)
from dbee.observation import ObservationLayout
from dbee.sim import DEFAULT_ASSET

REPO = Path(__file__).resolve().parents[2]

evaluate = load_script("scripts/evaluate.py")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def tiny(out: Path, *extra: str) -> evaluate.EvaluateArgs:
    """2 worlds, 3 episodes of 0.5 s (25 control steps): timeouts come quickly."""
    argv = ["--terrain", "single_stair", "--stair-height", "0.01", "--worlds", "2", "--episodes", "3"]
    argv += ["--episode-length", "0.5", "--device", "cpu", "--seed", "3", "--out", str(out), "--quiet", *extra]
    return evaluate.parse_args(argv)


class TinyPolicy(torch.nn.Module):
    """A fixed linear policy with a tanh: drives both wheels forward, rotors idle."""

    def __init__(self, size: int):
        super().__init__()
        self.linear = torch.nn.Linear(size, 6)
        torch.nn.init.zeros_(self.linear.weight)
        with torch.no_grad():
            self.linear.bias.copy_(torch.tensor([0.05, 0.05, 0.0, 0.0, 0.0, 0.0]))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.linear(observation))


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("policy") / "policy.pt"
    torch.jit.script(TinyPolicy(ObservationLayout().size)).save(str(path))
    return path


def test_decoupled_end_to_end_writes_summary_and_plot(tmp_path):
    out = tmp_path / "eval"
    assert evaluate.main(tiny(out, "--controller", "decoupled", "--decoupled-preset", "2")) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("success_rate", "energy_j_mean", "power_w_mean", "episodes", "failures", "per_difficulty",
                "time_to_goal_s_mean", "config"):  # fmt: skip
        assert key in summary, key
    assert summary["episodes"] == 3
    assert set(summary["failures"]) == set(FAILURE_MODES)
    assert sum(summary["failures"].values()) + round(summary["success_rate"] * 3) == 3
    assert summary["failures"]["timeout"] + summary["failures"]["asymmetric_contact"] == 3  # 0.5 s
    assert summary["asymmetric_contact_threshold_m"] == [pytest.approx(0.005)]  # half the 1 cm step
    records = summary["episode_records"]
    assert all(math.isclose(r["duration_s"], 0.5) for r in records)
    assert summary["energy_j_mean"] > 0.0
    power = sum(r["energy_j"] / r["duration_s"] for r in records) / 3
    assert math.isclose(summary["power_w_mean"], power, rel_tol=1e-6)
    (level,) = summary["per_difficulty"]
    assert level["step_height_m"] == pytest.approx(0.01) and level["episodes"] == 3
    assert {"success_rate", "energy_j_mean"} <= set(level)

    config = summary["config"]
    task = config["task"]
    assert set(task) == set(StairTaskConfig().to_dict())
    assert task["terrain"] == "single_stair" and task["goal_distance"] == 2.0 and task["episode_length_s"] == 0.5
    assert task["randomization"] == 0.2 and task["seed"] == 3
    assert config["controller"]["name"] == "decoupled" and config["controller"]["preset"] == 2
    assert config["seed"] == 3 and config["date"]
    # a commit, marked -dirty where tracked files differ from it ($DBEE_COMMIT on a tree without .git)
    assert re.fullmatch(r"[0-9a-f]{7,40}(-dirty)?|unknown", config["git_commit"]) or os.environ.get("DBEE_COMMIT")
    assert "--controller decoupled" in config["command_line"] and "--episode-length 0.5" in config["command_line"]
    assert (out / "summary.png").read_bytes()[:8] == PNG_MAGIC
    assert not list(out.glob("*.tmp"))


def test_torchscript_checkpoint_end_to_end(tmp_path, policy_file):
    out = tmp_path / "eval"
    args = tiny(out, "--controller", str(policy_file), "--randomization", "0.0")
    assert evaluate.main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["controller"]["name"] == "torchscript"
    assert len(summary["config"]["controller"]["sha256"]) == 64
    assert summary["config"]["task"]["randomization"] == 0.0
    assert (out / "summary.png").read_bytes()[:8] == PNG_MAGIC


def test_load_torchscript_policy_calls_the_scripted_module(policy_file):
    layout = ObservationLayout("paper23")
    with pytest.raises(PolicyLoadError, match="fails on an observation of 23 values"):
        load_torchscript_policy(policy_file, layout, "cpu")  # scripted for the 58-value layout
    controller = load_torchscript_policy(policy_file, ObservationLayout(), "cpu")
    action = controller(torch.zeros(5, 58))
    assert action.shape == (5, 6)
    torch.testing.assert_close(action[0], torch.tanh(torch.tensor([0.05, 0.05, 0, 0, 0, 0])))


def test_load_torchscript_policy_rejects_what_is_not_torchscript(tmp_path):
    layout = ObservationLayout()
    state_dict = tmp_path / "weights.pt"
    torch.save(TinyPolicy(layout.size).state_dict(), state_dict)
    text = tmp_path / "notes.txt"
    text.write_text("not a policy")
    for path in (state_dict, text):
        with pytest.raises(PolicyLoadError, match="not a TorchScript policy; export one with") as info:
            load_torchscript_policy(path, layout, "cpu")
        assert str(path) in str(info.value)
    with pytest.raises(PolicyLoadError, match="checkpoint not found"):
        load_torchscript_policy(tmp_path / "missing.pt", layout, "cpu")


def test_random_controller_is_seeded_and_in_range():
    first = RandomController(4, seed=7)(torch.zeros(4, 58))
    again = RandomController(4, seed=7)(torch.zeros(4, 58))
    assert first.shape == (4, 6) and first.abs().max() <= 1.0
    torch.testing.assert_close(first, again)
    assert not torch.equal(first, RandomController(4, seed=8)(torch.zeros(4, 58)))


def test_airborne_wheel_scale_touches_only_airborne_wheel_actions(tmp_path):
    """The ablation wrapper scales the wheel actions of worlds with both contact flags 0, nothing else; the
    command line records it and refuses a non-finite factor."""
    layout = ObservationLayout()
    contact = layout.slices()["wheel_contact"]
    obs = torch.zeros(3, layout.size)
    obs[1, contact] = torch.tensor([1.0, 0.0])  # one wheel down: not airborne
    obs[2, contact] = 1.0
    action = (0.8, -0.6, 0.3, 0.2, 0.5, 0.4)
    wrapped = AirborneWheelScale(ConstantController(action, 3), layout, 0.25)
    out = wrapped(obs)
    expected = torch.tensor([action] * 3)
    expected[0, 0:2] *= 0.25
    torch.testing.assert_close(out, expected)
    out_dir = tmp_path / "eval"
    assert evaluate.main(tiny(out_dir, "--controller", "constant:0.1,0.1,0,0,0,0", "--airborne-wheel-scale", "0")) == 0
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["config"]["controller"]["airborne_wheel_scale"] == 0.0
    assert "--airborne-wheel-scale 0.0" in summary["config"]["command_line"]
    assert evaluate.main(tiny(out_dir, "--airborne-wheel-scale", "nan")) == 2


def test_summarize_failure_modes_and_levels():
    records = [
        EpisodeRecord(0, 0, "goal", 100.0, 150, 3.0),
        EpisodeRecord(1, 1, "timeout", 400.0, 1000, 20.0),
        EpisodeRecord(2, 1, "asymmetric_contact", 300.0, 1000, 20.0),
        EpisodeRecord(3, 1, "non_finite", math.nan, 10, 0.2),
    ]
    summary = summarize(records, [0.01, 0.05, 0.10], 0.02)
    assert summary["success_rate"] == 0.25
    assert summary["failures"] == {
        "timeout": 1, "asymmetric_contact": 1, "collision": 0, "out_of_bounds": 0, "non_finite": 1,
    }  # fmt: skip
    assert summary["energy_j_mean"] == pytest.approx(800.0 / 3)  # the non-finite episode has no energy
    assert summary["power_w_mean"] == pytest.approx((100 / 3 + 20 + 15) / 3)
    assert summary["time_to_goal_s_mean"] == 3.0
    levels = summary["per_difficulty"]
    assert [row["episodes"] for row in levels] == [1, 3, 0]
    assert levels[1]["success_rate"] == 0.0 and levels[1]["energy_j_mean"] == pytest.approx(350.0)
    assert levels[2]["success_rate"] is None


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--controller", "no/such/policy.pt"], "no/such/policy.pt: no such checkpoint file"),
        (["--terrain", "moon"], "unknown terrain"),
        (["--terrain-layout", "grid"], "--terrain-layout grid: choose one of shared_grid, per_world"),
        (["--worlds", "0"], "--worlds 0: need at least one world"),
        (["--episodes", "0"], "--episodes 0: need at least one episode"),
        (["--decoupled-preset", "3"], "--decoupled-preset 3"),
        (["--controller", "constant:0,0,2"], "give six finite values in [-1, 1]"),
        (["--controller", "constant:a,b"], "write six numbers after 'constant:'"),
    ],
)
def test_bad_arguments_fail_with_a_message(tmp_path, capsys, extra, message):
    assert evaluate.main(tiny(tmp_path / "eval", *extra)) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "eval" / "summary.json").exists()


def test_a_constant_action_is_evaluated_like_any_controller(tmp_path):
    """``--controller constant:...`` (no file): standing still on the 1 cm stair never reaches the goal; every
    0.5 s episode times out (the upright spawn has not toppled yet), the rotors at their 1000 us idle draw and
    both wheels, held at a zero speed reference, charged P_rpm(0): the paper's robot draws 2 x 23.7 W + 2 x 72 W
    (PWM2TE.csv at 1000 us, RPM2POWER.csv's stall power), 191.5 W."""
    out = tmp_path / "eval"
    assert evaluate.main(tiny(out, "--controller", "constant:0,0,0,0,0,0")) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success_rate"] == 0.0 and summary["failures"]["timeout"] == summary["episodes"]
    params = load_robot_params(open_stage(DEFAULT_ASSET))
    rotors = sum(float(np.polyval(c, -1.0)) for c in params.power_polynomial)  # x = (1000 - 1500) / 500
    wheels = sum(float(np.polyval(c, 0.0)) for c in params.wheel_power_polynomial)
    assert rotors == pytest.approx(47.5, abs=0.1) and wheels == pytest.approx(144.0, abs=0.1)
    assert summary["power_w_mean"] == pytest.approx(rotors + wheels, rel=1e-4)
    assert summary["config"]["controller"] == {"name": "constant", "action": [0.0] * 6}


def test_wheel_energy_is_the_reference_power_over_the_episode(tmp_path):
    """A constant wheel action 0.05 (reference 25 rad/s, 239 1/min, on both wheels) draws P_rpm(60/(2 pi)·25)
    per wheel for every control step: the episode's wheel energy is that times its duration, a part of its total
    energy. 239 1/min lies inside RPM2POWER.csv (0-300 1/min): the fitted quadratic itself, not the power the asset
    holds beyond its dbee:wheel:powerSpeedLimit."""
    out = tmp_path / "eval"
    assert evaluate.main(tiny(out, "--controller", "constant:0.05,0.05,0,0,0,0")) == 0
    summary = json.loads((out / "summary.json").read_text())
    params = load_robot_params(open_stage(DEFAULT_ASSET))
    rpm = 60.0 / (2.0 * math.pi) * 0.05 * ActionMapping().wheel_scale
    assert rpm < min(params.wheel_power_speed_limit)
    per_wheel = [float(np.polyval(c, rpm)) for c in params.wheel_power_polynomial]
    assert per_wheel[0] == pytest.approx(21.7, abs=0.1)  # RPM2POWER.csv: 19.3 W at 250 1/min, 29.8 W at 200
    for record in summary["episode_records"]:
        expected = sum(per_wheel) * record["duration_s"]
        assert record["wheel_energy_j"] == pytest.approx(expected, rel=1e-4)
        assert 0.0 < record["wheel_energy_j"] < record["energy_j"]
    assert summary["wheel_energy_j_mean"] == pytest.approx(
        np.mean([r["wheel_energy_j"] for r in summary["episode_records"]])
    )


def test_non_torchscript_checkpoint_fails_with_a_message(tmp_path, capsys):
    bogus = tmp_path / "bogus.pt"
    bogus.write_bytes(b"\x00" * 64)
    assert evaluate.main(tiny(tmp_path / "eval", "--controller", str(bogus))) == 2
    assert f"{bogus}: not a TorchScript policy" in capsys.readouterr().err


def test_command_line_exit_status(tmp_path):
    result = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "evaluate.py"), "--terrain", "moon", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    assert "unknown terrain" in result.stderr


class _ClockworkTask:
    """A stand-in with the StairTask surface evaluate() reads: world 0 collides every step, world 1 reaches
    the goal every 5 steps (host arrays; no physics: this tests the episode bookkeeping only)."""

    def __init__(self):
        import numpy as np
        from dbee.kernels.reward import END_REASONS

        self.np, self.world_count, self.level_count, self.control_dt = np, 2, 1, 0.02
        self.cfg = StairTaskConfig(terrain_curriculum=False)
        self.layout = ObservationLayout()
        self.level_step_height = [0.1]
        self.level = _Host(np.zeros(2, np.int32))
        self.last_reason = _Host(np.array([END_REASONS.index("collision"), END_REASONS.index("goal")]))
        self.last_energy = _Host(np.array([10.0, 50.0]))
        self.last_length = _Host(np.array([1, 5]))
        self.last_asymmetric = _Host(np.zeros(2, np.int32))
        self.level_asymmetry_height = _Host(np.array([0.05], np.float32))
        self.steps = 0
        # wheels: world 0 draws 2 W, world 1 draws 4 W, every step
        self.sim = SimpleNamespace(views=SimpleNamespace(wheel_power=torch.tensor([[1.0, 1.0], [2.0, 2.0]])))
        # each world's k-th episode gets a robot of mass factor 1 + k/100, drawn when it starts (auto-reset)
        self.started = np.zeros(2)
        self.randomizer = SimpleNamespace(world_factors=lambda: {"mass_factor": 1.0 + 0.01 * self.started})

    def reset(self):
        return torch.zeros(2, self.layout.size), {}

    def step(self, action):
        self.steps += 1
        done = torch.tensor([True, self.steps % 5 == 0])
        self.started += done.numpy()
        return torch.zeros(2, self.layout.size), None, done, torch.zeros(2, dtype=torch.bool), {}


class _Host:
    def __init__(self, array):
        self.array = array

    def numpy(self):
        return self.array

    def assign(self, values):
        self.array[:] = values


def test_evaluate_takes_each_worlds_first_episodes():
    """Episodes are counted per world up to an even quota: with 2 worlds and 4 episodes, the first two of each,
    so the slow world's successes are not crowded out by the fast world's failures (counting episodes as
    they end would return 4 collisions from world 0 before world 1 finishes its first)."""
    from dbee.evaluation import evaluate

    summary = evaluate(_ClockworkTask(), RandomController(world_count=2, seed=0), episodes=4, progress=False)
    assert summary["episodes"] == 4
    assert sorted(r["world"] for r in summary["episode_records"]) == [0, 0, 1, 1]
    assert summary["success_rate"] == 0.5
    assert summary["steps"] == 10  # world 1's second goal
    # each episode's wheel energy counts its own steps only: 1 step at 2 W, 5 steps at 4 W (0.02 s each)
    wheel = sorted((r["world"], round(r["wheel_energy_j"], 9)) for r in summary["episode_records"])
    assert wheel == [(0, 0.04), (0, 0.04), (1, 0.4), (1, 0.4)]
    # each record carries the robot its episode ran with, not the one drawn at its end for the next episode
    robots = sorted((r["world"], r["robot"]["mass_factor"]) for r in summary["episode_records"])
    assert robots == [(0, 1.0), (0, 1.01), (1, 1.0), (1, 1.01)]


class _NanAt:
    """A controller that returns NaN for one world on one call (counted from 0), zeros otherwise."""

    def __init__(self, call: int, world: int):
        self.call, self.world, self.calls = call, world, 0

    def reset(self, mask=None):
        pass

    def __call__(self, observation):
        action = torch.zeros(observation.shape[0], 6)
        if self.calls == self.call:
            action[self.world, 4] = float("nan")
        self.calls += 1
        return action


def test_a_non_finite_action_names_the_world_and_its_episode():
    """World 1's episodes end every 5 steps: its NaN on the 8th call falls in its 2nd episode, after 2 steps of
    it; world 0 (one episode a step) has finished 7 by then. The task is never stepped with the NaN."""
    from dbee.evaluation import NonFiniteActionError, evaluate

    task = _ClockworkTask()
    with pytest.raises(NonFiniteActionError) as caught:
        evaluate(task, _NanAt(call=7, world=1), episodes=20, progress=False)
    message = str(caught.value)
    assert "world 1's episode 2 (level 0, after 2 control steps of it) for a finite observation" in message
    assert "stopped after 8 of 20 episodes, no summary written" in message and task.steps == 7


def test_a_policy_that_outputs_nan_stops_with_one_line(tmp_path, capsys):
    """evaluate.py on a NaN policy: exit 3 and one line naming the policy file and the episode (a traceback
    from the task's step before); no summary is written."""

    class NanPolicy(torch.nn.Module):
        def forward(self, observation: torch.Tensor) -> torch.Tensor:
            return torch.full((observation.shape[0], 6), float("nan"))

    path = tmp_path / "nan.pt"
    torch.jit.script(NanPolicy()).save(str(path))
    out = tmp_path / "eval"
    assert evaluate.main(tiny(out, "--controller", str(path))) == 3
    err = capsys.readouterr().err
    assert f"evaluate.py: error: {path}: the controller returned a non-finite action" in err
    assert "world 0's episode 1" in err and err.count("\n") == 1
    assert not (out / "summary.json").exists()


def test_an_earlier_summary_in_out_is_kept(tmp_path, capsys):
    """A second evaluation into the same --out overwrote the first's summary silently; now the earlier one
    moves to summary.1.json (and its plot to summary.1.png), a third's to summary.2.json."""
    out = tmp_path / "eval"
    for action in ("0,0,0,0,0,0", "0.1,0.1,0,0,0,0", "0.2,0.2,0,0,0,0"):
        assert evaluate.main(tiny(out, "--controller", f"constant:{action}", "--episodes", "2")) == 0
    assert "held an earlier evaluation: kept as summary.2.json" in capsys.readouterr().out
    actions = {name: json.loads((out / name).read_text())["config"]["controller"]["action"]
               for name in ("summary.1.json", "summary.2.json", "summary.json")}  # fmt: skip
    assert actions == {"summary.1.json": [0.0] * 6, "summary.2.json": [0.1, 0.1, 0, 0, 0, 0],
                       "summary.json": [0.2, 0.2, 0, 0, 0, 0]}  # fmt: skip
    assert (out / "summary.1.png").read_bytes()[:8] == PNG_MAGIC and (out / "summary.2.png").is_file()
