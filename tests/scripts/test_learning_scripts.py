"""Smoke runs of the learning entry points: train, plot_rollout and bench_task on tiny CPU budgets."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from dbee.kernels.reward import TARGET_PROGRESS
from dbee.tasks import train
from dbee.tasks.stair import build_terrain
from script_module import load_script

from dbee.runs import inspect_policy, pick_checkpoint, reward_terms

REPO = Path(__file__).resolve().parents[2]

bench_task = load_script("benchmarks/bench_task.py")
compare = load_script("experiments/algorithm_comparison/compare.py")
plot_rollout = load_script("scripts/plot_rollout.py")
replay_gap = load_script("experiments/model_gap/replay_gap.py")


def test_train_then_plot_the_policy(tmp_path):
    out = tmp_path / "run"
    args = train.parse(["--device", "cpu", "--worlds", "4", "--iterations", "1", "--steps-per-env", "4",
                        "--terrain", "flat", "--out", str(out), "--no-tensorboard"])  # fmt: skip
    assert train.main(args) == 0
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"
    assert json.loads((out / "config.json").read_text())["config"]["arguments"]["recipe"] == "default"
    plot_out = tmp_path / "rollout"
    args = plot_rollout.parse([str(out / "policy.pt"), "--terrain", "flat", "--worlds", "2", "--max-steps", "10",
                               "--out", str(plot_out)])  # fmt: skip
    assert plot_rollout.main(args) == 0
    report = json.loads((plot_out / "rollout.json").read_text())
    assert 0.0 <= report["thrust_over_weight_fraction"] <= 1.0 and report["weight_n"] > 3.0
    assert (plot_out / "rollout.png").stat().st_size > 10_000
    # the run kept its one checkpoint's policy, and runs.py pick-checkpoint names it (a 1-iteration window)
    picked = pick_checkpoint.main(pick_checkpoint.parse([str(out), "--metric", "steps_per_s", "--window", "1",
                                                         "--json", str(tmp_path / "pick.json")]))  # fmt: skip
    assert picked == 0
    assert json.loads((tmp_path / "pick.json").read_text())["policy"] == str(out / "checkpoints" / "policy_00001.pt")
    assert pick_checkpoint.main(pick_checkpoint.parse([str(out), "--metric", "no/such"])) == 2


def test_reward_terms_of_a_run(tmp_path, capsys):
    """runs.py reward-terms on a run directory: one row per run with every term per control step (0.02 s, the
    default asset's 50 Hz); a directory without a log exits 2 and says so."""
    run = tmp_path / "run"
    run.mkdir()
    row = {"reward/target": 30.0, "reward/tilt": -3.0, "episode/length_s": 2.0}  # 100 steps
    (run / "log.jsonl").write_text(json.dumps(row) + "\n")
    assert reward_terms.main(reward_terms.parse([str(run), "--json", str(tmp_path / "terms.json")])) == 0
    terms = json.loads((tmp_path / "terms.json").read_text())["per_step"][str(run)]
    assert terms["target"] == pytest.approx(0.3) and terms["tilt"] == pytest.approx(-0.03)
    assert str(run) in capsys.readouterr().out
    assert reward_terms.main(reward_terms.parse([str(tmp_path / "none")])) == 2
    assert "no training log" in capsys.readouterr().err


def test_standing_still_draws_the_idle_power(tmp_path):
    """``constant:0,...`` on flat ground: the robot stands on its wheels (no episode ends in 1 s) and draws the
    rotors' P_poly at 1000 us and the wheels' P_rpm(0) (the asset's idle powers), split in the report."""
    import numpy as np

    from dbee.asset import load_robot_params, open_stage
    from dbee.sim import DEFAULT_ASSET

    params = load_robot_params(open_stage(DEFAULT_ASSET))
    rotor_idle = sum(float(np.polyval(c, -1.0)) for c in params.power_polynomial)  # x = -1 at 1000 us
    wheel_idle = sum(c[-1] for c in params.wheel_power_polynomial)
    out = tmp_path / "still"
    args = plot_rollout.parse(["constant:0,0,0,0,0,0", "--terrain", "flat", "--worlds", "2", "--max-steps", "50",
                               "--out", str(out)])  # fmt: skip
    assert plot_rollout.main(args) == 0
    report = json.loads((out / "rollout.json").read_text())
    assert report["end_reasons"] == {"running": 2} and report["thrust_over_weight_fraction"] == 0.0
    # every one of the 50 samples is a step's own power (none is the reset state's 0 W)
    assert report["rotor_power_w_mean"] == pytest.approx(rotor_idle, rel=1e-3)
    assert report["wheel_power_w_mean"] == pytest.approx(wheel_idle, rel=1e-3)
    assert report["power_w_mean"] == pytest.approx(rotor_idle + wheel_idle, rel=1e-3)
    # standing still, each world ends its recording as far from its goal as it started (SPEC: goals >= 0.5 m)
    assert all(d >= 0.45 for d in report["final_goal_distance_m"]) and len(report["final_goal_distance_m"]) == 2
    spin = report["wheel_speed"]  # standing on its wheels (it settles onto them first), braked at a zero reference
    assert spin["limit_rad_s"] == 500.0 and spin["all"]["wheel_steps"] == 2 * 2 * 50
    assert spin["in_contact"]["wheel_steps"] + spin["off_ground"]["wheel_steps"] == 200
    assert spin["in_contact"]["wheel_steps"] > 150
    assert spin["all"]["fraction_above_limit"] == 0.0 and spin["all"]["quantiles_rad_s"][-1] < 20.0
    wheels = tmp_path / "wheels"  # wheels-only: the rotor and tilt actions map to their neutral
    args = plot_rollout.parse(["constant:0,0,1,1,1,1", "--actuation", "wheels_only", "--terrain", "flat", "--worlds",
                               "2", "--max-steps", "20", "--out", str(wheels)])  # fmt: skip
    assert plot_rollout.main(args) == 0
    report = json.loads((wheels / "rollout.json").read_text())
    assert report["thrust_over_weight_fraction"] == 0.0 and report["task"]["actuation"] == "wheels_only"
    assert report["rotor_power_w_mean"] == pytest.approx(rotor_idle, rel=1e-3)
    bad = plot_rollout.parse(["constant:0,0,2", "--terrain", "flat", "--worlds", "1", "--out", str(tmp_path / "b")])
    assert plot_rollout.main(bad) == 2


def test_bad_arguments_exit_non_zero(tmp_path, capsys):
    assert train.main(train.parse(["--algo", "ppo", "--resume", "--out", str(tmp_path / "none"), "--worlds", "2",
                                   "--device", "cpu", "--terrain", "flat"])) == 2  # fmt: skip
    assert "no checkpoint" in capsys.readouterr().err
    assert plot_rollout.main(plot_rollout.parse(["nothing.pt", "--out", str(tmp_path / "p"), "--worlds", "1",
                                                 "--terrain", "flat"])) == 2  # fmt: skip


def test_train_refuses_what_would_train_nothing(tmp_path, capsys):
    """--iterations 0 exited 0 having done nothing, --steps-per-env 0 and --device cuda without a GPU ended in
    tracebacks: each is one line naming the flag, exit 2, before anything is built or written."""
    import torch

    out = tmp_path / "run"
    base = ["--device", "cpu", "--worlds", "2", "--terrain", "flat", "--no-tensorboard", "--out", str(out)]
    cases = [(["--iterations", "0"], "--iterations 0: give at least 1"),
             (["--steps-per-env", "0"], "--steps-per-env 0: give at least 1"),
             (["--checkpoint-every", "0"], "--checkpoint-every 0"),
             (["--algo", "shac", "--horizon", "1", "--iterations", "0"], "--iterations 0: give at")]  # fmt: skip
    if not torch.cuda.is_available():
        cases.append((["--device", "cuda"], "--device cuda: no CUDA GPU here"))
    for extra, message in cases:
        assert train.main(train.parse([*base, *extra])) == 2, extra
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert not (out / "summary.json").exists()


def test_train_parse_records_the_given_flags():
    assert train.parse(["--worlds", "4", "--no-tensorboard", "--out", "x"]).given == ("out", "tensorboard", "worlds")
    assert train.parse([]).given == () and train.parse([]).worlds == train.Args().worlds


def test_train_resume_keeps_the_runs_flags_and_refuses_a_change(tmp_path, capsys):
    """A resume takes every flag it leaves out from the run (it needs only --resume, --out and a budget) and
    refuses, by name, a flag given with another value: --observation crashed on a tensor size, --actuation
    rewrote the run's config.json."""
    out = tmp_path / "run"
    first = ["--device", "cpu", "--worlds", "2", "--steps-per-env", "2", "--terrain", "flat", "--actuation",
             "wheels_only", "--no-tensorboard", "--iterations", "1", "--out", str(out)]  # fmt: skip
    assert train.main(train.parse(first)) == 0
    record = (out / "config.json").read_text()
    capsys.readouterr()
    changed = ["--resume", "--out", str(out), "--iterations", "2", "--actuation", "hybrid", "--observation", "paper23"]
    assert train.main(train.parse(changed)) == 2
    err = capsys.readouterr().err
    assert "--actuation hybrid (the run's: wheels_only)" in err and "--observation paper23 (the run's: scan6x6)" in err
    assert err.count("\n") == 1 and (out / "config.json").read_text() == record
    again = ["--resume", "--out", str(out), "--iterations", "2", "--device", "cpu", "--no-tensorboard"]
    assert train.main(train.parse(again)) == 0
    assert "the run's own --worlds 2, --actuation wheels_only" in capsys.readouterr().out
    config = json.loads((out / "config.json").read_text())["config"]
    assert config["task"]["actuation"] == "wheels_only" and config["task"]["world_count"] == 2
    assert config["iterations"] == 2 and config["arguments"]["iterations"] == 2
    assert [json.loads(line)["iteration"] for line in (out / "log.jsonl").read_text().splitlines()] == [0, 1]


def test_compare_reads_a_log_with_a_torn_last_line(tmp_path):
    """A run killed mid-write leaves half a row: compare.py's curves read the rows before it (a crash before)."""
    log = tmp_path / "log.jsonl"
    log.write_text('{"iteration": 0}\n{"iteration": 1}\n{"itera')
    assert compare.read_log(log) == [{"iteration": 0}, {"iteration": 1}]
    assert compare.read_log(tmp_path / "none.jsonl") == []


def test_ppo_warm_start_flags(tmp_path):
    """``--init`` on PPO: a warm start with its own defaults (std 0.4, 10 critic-only iterations), recorded in
    the run's configuration; with ``--resume`` it is refused."""
    _, cfg = train.config(train.parse(["--init", str(tmp_path), "--energy-weight", "0.5", "--out", str(tmp_path)]))
    assert cfg.init == tmp_path / "policy.pt" and cfg.critic_warmup == 10 and cfg.ppo.init_std == 0.4
    _, scratch = train.config(train.parse(["--out", str(tmp_path)]))
    assert scratch.init is None and scratch.critic_warmup == 0 and scratch.ppo.init_std == 1.0
    args = train.parse(["--init", str(tmp_path), "--resume", "--out", str(tmp_path), "--device", "cpu"])
    assert train.main(args) == 2


def test_reward_study_flags(tmp_path):
    """``--target-term``, ``--progress-speed`` and ``--gamma`` reach the task and PPO configs, the first two the
    gradient path's surrogate as well; bad values are refused with the field named."""
    task, cfg = train.config(train.parse(["--target-term", "progress", "--gamma", "0.995", "--energy-weight", "1",
                                          "--progress-speed", "1.0", "--out", str(tmp_path)]))  # fmt: skip
    assert (task.target_term, cfg.ppo.gamma, task.weights.energy, task.progress_speed) == ("progress", 0.995, 1.0, 1.0)
    default_task, default = train.config(train.parse(["--out", str(tmp_path)]))
    assert (default_task.target_term, default.ppo.gamma, default_task.progress_speed) == ("level", 0.99, 2.0)
    with pytest.raises(ValueError, match="gamma"):
        train.config(train.parse(["--gamma", "1.0", "--out", str(tmp_path)]))
    with pytest.raises(ValueError, match="progress_speed"):
        train.config(train.parse(["--target-term", "progress", "--progress-speed", "0", "--out", str(tmp_path)]))
    with pytest.raises(ValueError, match="add --target-term progress"):  # it would be ignored under "level"
        train.config(train.parse(["--progress-speed", "1.0", "--out", str(tmp_path)]))
    # the gradient path has the progress form too, at the given pace (4 cm per step at 2 m/s and 50 Hz)
    diff, _ = train.shac_config(train.parse(["--algo", "refine", "--init", str(tmp_path), "--target-term", "progress",
                                             "--progress-speed", "1.0", "--out", str(tmp_path)]))  # fmt: skip
    assert (diff.task.target_term, diff.task.progress_speed) == ("progress", 1.0)
    surrogate = diff.surrogate(0.02)
    assert surrogate.target_form == TARGET_PROGRESS and surrogate.progress_step == pytest.approx(0.02)


def test_randomization_and_differentiable_task_flags(tmp_path):
    """``--randomization`` reaches both tasks; the differentiable task's spawn, yaw and friction flags reach its
    config and are refused for PPO, which has no use for them."""
    task, _ = train.config(train.parse(["--randomization", "0.1", "--out", str(tmp_path)]))
    assert task.randomization == 0.1
    diff, _ = train.shac_config(train.parse(["--algo", "refine", "--init", str(tmp_path), "--randomization", "0",
                                             "--spawn-jitter", "0.05", "--yaw-jitter", "0.1", "--friction-scale", "2",
                                             "--episode-length", "20", "--out", str(tmp_path)]))  # fmt: skip
    assert (diff.task.randomization, diff.spawn_jitter, diff.yaw_jitter, diff.friction_scale) == (0.0, 0.05, 0.1, 2.0)
    assert diff.episode_length_s == 20.0
    default, _ = train.shac_config(train.parse(["--algo", "refine", "--init", str(tmp_path), "--out", str(tmp_path)]))
    assert (default.task.randomization, default.spawn_jitter, default.friction_scale) == (0.2, 0.0, 1.0)
    assert default.episode_length_s == 4.0
    with pytest.raises(ValueError, match="--friction-scale: settings of the differentiable task"):
        train.config(train.parse(["--friction-scale", "2", "--out", str(tmp_path)]))
    with pytest.raises(ValueError, match="--episode-length: settings of the differentiable task"):
        train.config(train.parse(["--episode-length", "20", "--out", str(tmp_path)]))
    with pytest.raises(ValueError, match="friction_scale"):
        train.shac_config(train.parse(["--algo", "refine", "--init", str(tmp_path), "--friction-scale", "0",
                                       "--out", str(tmp_path)]))  # fmt: skip


def test_stair_height_flag(tmp_path):
    """``--stair-height`` reaches both tasks on the single stair and the terrain the differentiable task builds;
    it is refused where it would be ignored (the pyramid) and for a height that is not positive."""
    task, _ = train.config(
        train.parse(["--terrain", "single_stair", "--stair-height", "0.129", "--out", str(tmp_path)])
    )
    assert task.stair_height == 0.129
    diff, _ = train.shac_config(train.parse(["--algo", "refine", "--init", str(tmp_path), "--stair-height", "0.129",
                                             "--out", str(tmp_path)]))  # fmt: skip
    assert diff.task.stair_height == 0.129
    terrain, _, heights = build_terrain(diff.task)
    tops = terrain.centers[:, 2] + terrain.half_extents[:, 2]  # [m] the boxes' top faces
    assert heights == pytest.approx([0.129]) and tops.max() >= 0.129 - 1e-6
    with pytest.raises(ValueError, match="add --terrain single_stair"):
        train.config(train.parse(["--stair-height", "0.129", "--out", str(tmp_path)]))  # ppo's default: the pyramid
    with pytest.raises(ValueError, match="stair_height"):
        train.shac_config(train.parse(["--algo", "refine", "--init", str(tmp_path), "--stair-height", "0",
                                       "--out", str(tmp_path)]))  # fmt: skip


def test_warm_start_from_another_actuation(tmp_path):
    """``--init`` of a wheels-only run with ``--actuation hybrid``: the rotor and tilt actions start at 0 (read
    from the policy's config.json); the same actuation, or a policy without its run's config, gives none."""
    source = tmp_path / "wheels"
    source.mkdir()
    (source / "policy.pt").write_bytes(b"")
    (source / "config.json").write_text(json.dumps({"config": {"task": {"actuation": "wheels_only"}}}))
    _, cfg = train.config(train.parse(["--init", str(source), "--out", str(tmp_path / "run")]))
    assert (cfg.init, cfg.init_neutral_actions) == (source / "policy.pt", (2, 3, 4, 5))
    _, cfg = train.config(train.parse(["--init", str(source), "--actuation", "wheels_only", "--out", str(tmp_path)]))
    assert cfg.init_neutral_actions == ()
    refine = train.parse(["--algo", "refine", "--init", str(source), "--out", str(tmp_path / "refine")])
    assert train.shac_config(refine)[1].init_neutral_actions == (2, 3, 4, 5)  # refinement too
    (source / "config.json").write_text("{broken")
    with pytest.raises(ValueError, match="not valid JSON"):
        train.config(train.parse(["--init", str(source), "--out", str(tmp_path)]))
    (source / "config.json").unlink()
    assert train.config(train.parse(["--init", str(source), "--out", str(tmp_path)]))[1].init_neutral_actions == ()


def test_asset_flag(tmp_path):
    """``--asset`` (an override layer, e.g. the wheel-power cap) reaches the PPO task's config; a missing file
    and the differentiable task, which simulates the shipped asset, are refused."""
    from dbee.sim import DEFAULT_ASSET

    task, _ = train.config(train.parse(["--asset", str(DEFAULT_ASSET), "--out", str(tmp_path)]))
    assert task.asset == DEFAULT_ASSET and task.to_dict()["asset"] == str(DEFAULT_ASSET)
    with pytest.raises(FileNotFoundError, match="no such USD file"):
        train.config(train.parse(["--asset", str(tmp_path / "none.usda"), "--out", str(tmp_path)]))
    with pytest.raises(ValueError, match="--asset is a PPO setting"):
        train.shac_config(train.parse(["--algo", "shac", "--asset", str(DEFAULT_ASSET), "--out", str(tmp_path)]))


def test_bench_task_tiny(tmp_path):
    out = tmp_path / "bench.json"
    rows = bench_task.main(bench_task.parse(["--device", "cpu", "--worlds", "2", "--control-steps", "2",
                                             "--terrain", "flat", "--json", str(out)]))  # fmt: skip
    assert [r["case"] for r in rows] == ["task", "task (no action check)", "bare simulator"]
    assert all(r["world_control_steps_per_s"] > 0 for r in rows)
    assert json.loads(out.read_text())["rows"][2]["vs_bare"] == 1.0


def test_bench_task_layout_rows(tmp_path):
    """Issue 38's rows: the task per layout (the shared grid at 1x), the bare simulator on flat ground, each naming its
    boxes and MuJoCo-Warp pairs per world; the flat row is the reference of vs_bare. Layout flags need --layouts."""
    rows = bench_task.main(bench_task.parse(["--device", "cpu", "--worlds", "2", "--control-steps", "1", "--layouts",
                                             "shared_grid", "per_world", "per_world_grid", "--flat-bare"]))  # fmt: skip
    assert [r["case"] for r in rows] == [
        "task shared_grid x1 nxn", "task shared_grid x1 nxn (no action check)", "task per_world nxn",
        "task per_world nxn (no action check)", "task per_world_grid x1 nxn",
        "task per_world_grid x1 nxn (no action check)", "bare simulator, flat ground",
    ]  # fmt: skip
    # 5 robot geoms x 400 boxes, x 29 (17 + 8 bumps + 4 skirt) per world, x 5 for the flat ground plane
    assert [r["pairs_per_world"] for r in rows] == [2000, 2000, 145, 145, 145, 145, 5]
    assert rows[-1]["vs_bare"] == 1.0 and all(r["world_control_steps_per_s"] > 0 for r in rows)
    with pytest.raises(SystemExit):
        bench_task.parse(["--worlds", "2", "--flat-bare"])


def test_terrain_layout_flag(tmp_path):
    """``--terrain-layout per_world`` reaches the PPO task's config; the differentiable task refuses it."""
    task, _ = train.config(train.parse(["--terrain-layout", "per_world", "--out", str(tmp_path)]))
    assert task.terrain_layout == "per_world"
    with pytest.raises(ValueError, match="--terrain-layout per_world"):
        train.shac_config(train.parse(["--algo", "shac", "--terrain-layout", "per_world", "--out", str(tmp_path)]))


def test_gradient_actions_flag(tmp_path):
    """``--gradient-actions`` names action groups; they reach ShacConfig as indices; an unknown group is refused."""
    _, cfg = train.shac_config(train.parse(["--algo", "shac", "--gradient-actions", "wheels", "--out", str(tmp_path)]))
    assert cfg.shac.gradient_actions == (0, 1)
    _, cfg = train.shac_config(train.parse(["--algo", "shac", "--gradient-actions", "rotors", "wheels",
                                            "--out", str(tmp_path)]))  # fmt: skip
    assert cfg.shac.gradient_actions == (0, 1, 4, 5)
    _, cfg = train.shac_config(train.parse(["--algo", "shac", "--out", str(tmp_path)]))
    assert cfg.shac.gradient_actions is None
    with pytest.raises(ValueError, match="--gradient-actions propellers"):
        train.shac_config(train.parse(["--algo", "shac", "--gradient-actions", "propellers", "--out", str(tmp_path)]))


def test_gain_bounds_flag(tmp_path):
    """``--gain-bounds LOW HIGH`` reaches ShacConfig as a tuple; PPO refuses it (it has no gains to bound)."""
    start = str(REPO / "docs" / "policies" / "h100_2026-12-23" / "ppo_hybrid_00200.pt")
    flags = ["--algo", "refine", "--init", start, "--refine-parameters", "paired_gains", "--gain-bounds", "0.5", "2"]
    _, cfg = train.shac_config(train.parse([*flags, "--out", str(tmp_path)]))
    assert cfg.shac.gain_bounds == (0.5, 2.0)
    with pytest.raises(ValueError, match="--gain-bounds"):
        train.config(train.parse(["--algo", "ppo", "--gain-bounds", "0.5", "2", "--out", str(tmp_path)]))


def test_shac_refine_and_compare(tmp_path):
    """train.py --algo shac, then refine from its policy and resume it, then compare.py over both (the shac run
    reused from its summary, refine trained in a subprocess, every policy evaluated on the MuJoCo task)."""
    out = tmp_path / "cmp"
    tiny = ["--device", "cpu", "--worlds", "1", "--horizon", "1", "--terrain", "single_stair"]
    first = ["--algo", "shac", "--iterations", "2", "--out", str(out / "shac_seed0")]
    assert train.main(train.parse([*first, *tiny])) == 0
    shac = json.loads((out / "shac_seed0" / "summary.json").read_text())
    assert shac["status"] == "completed" and shac["env_steps"] == 2 and shac["config"]["algo"] == "shac"
    rows = [json.loads(line) for line in (out / "shac_seed0" / "log.jsonl").read_text().splitlines()]
    assert {"grad/norm_before_clip", "grad/norm_after_clip", "grad/nonfinite_fraction"} <= set(rows[-1])
    assert rows[-1]["time/graph_setup_s"] >= rows[0]["time/graph_setup_s"] > 0.0  # first calls and captures
    policy = out / "shac_seed0" / "policy.pt"
    refine = tmp_path / "refine"
    args = ["--algo", "refine", "--init", str(policy), "--critic-warmup", "1", "--out", str(refine), *tiny]
    assert train.main(train.parse([*args, "--iterations", "1"])) == 0
    assert train.main(train.parse([*args, "--iterations", "2", "--resume"])) == 0
    resumed = json.loads((refine / "summary.json").read_text())
    assert resumed["iterations_done"] == 2 and resumed["config"]["algo"] == "refine"
    kept = sorted(p.name for p in (refine / "checkpoints").iterdir())  # one policy per checkpoint, resume too
    assert kept == ["policy_00001.pt", "policy_00002.pt"]
    assert train.main(train.parse(["--algo", "refine", "--out", str(tmp_path / "x"), *tiny])) == 2  # no --init
    assert train.main(train.parse([*args, "--iterations", "1"])) == 2  # OUT holds a run: --resume or a new --out
    interrupted = out / "refine_seed0"  # as a call's time limit leaves it: a log, no summary
    interrupted.mkdir(parents=True)
    (interrupted / "log.jsonl").write_text('{"iteration": 0}\n')
    args = compare.parse(["--algos", "shac", "refine", "--seeds", "1", "--device", "cpu", "--init", str(policy),
                          "--budget", "3", "--diff-worlds", "1", "--horizon", "1", "--eval-worlds", "1",
                          "--eval-episodes", "1", "--eval-episode-length", "0.1", "--out", str(out)])  # fmt: skip
    assert compare.main(args) == 0
    result = json.loads((out / "compare.json").read_text())
    assert [(r["algo"], r["seed"]) for r in result["runs"]] == [("shac", 0), ("refine", 0)]
    assert (out / "refine_seed0.interrupted-0" / "log.jsonl").is_file()  # set aside, then trained afresh
    assert "wall_s" in json.loads((out / "refine_seed0" / "log.jsonl").read_text().splitlines()[0])  # not the stub
    assert all(r["evaluation"]["episodes"] == 1 and r["training"]["env_steps"] >= 1 for r in result["runs"])
    assert result["init_evaluation"]["episodes"] == 1 and set(result["summary"]) == {"shac", "refine"}
    assert (out / "compare.png").stat().st_size > 10_000
    # An evaluation that fails (here: --init is no policy) is reported and the comparison still completes.
    again = tmp_path / "again"
    shutil.copytree(out / "shac_seed0", again / "shac_seed0")  # trained and evaluated: reused
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a TorchScript file")
    args = compare.parse(["--algos", "shac", "--seeds", "1", "--device", "cpu", "--init", str(garbage),
                          "--out", str(again)])  # fmt: skip
    assert compare.main(args) == 0
    result = json.loads((again / "compare.json").read_text())
    assert result["init_evaluation"] is None and result["runs"][0]["evaluation"]["episodes"] == 1
    assert "evaluate.py: error" in (again / "compare.log").read_text()


def test_plot_ablation_from_training_logs(tmp_path):
    from dbee.runs import plot_ablation

    runs = []
    for mode, energy in (("hybrid", 100.0), ("propellers_only", 450.0)):
        run = tmp_path / mode
        run.mkdir()
        (run / "config.json").write_text(json.dumps({"config": {"task": {"actuation": mode}}}))
        rows = [{"iteration": i, "env_steps": 1000 * (i + 1), "wall_s": float(i), "episode/success_rate": i / 10,
                 "episode/energy_j": energy} for i in range(10)]  # fmt: skip
        (run / "log.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
        runs.append(str(run))
    baseline = tmp_path / "baseline.json"
    baseline.write_text(json.dumps({"success_rate": 0.1, "energy_j_mean": 50.0, "episodes": 8}))
    out = tmp_path / "fig" / "ablation.png"
    assert plot_ablation.main(plot_ablation.parse(["--runs", *runs, "--baseline", str(baseline), "--out", str(out),
                                                   "--tail", "2"])) == 0  # fmt: skip
    table = json.loads((out.parent / "ablation.json").read_text())
    assert table["modes"]["propellers_only"]["energy_ratio_to_hybrid"] == 4.5
    assert abs(table["modes"]["hybrid"]["success_rate"] - 0.85) < 1e-9  # mean of the last two iterations
    assert out.stat().st_size > 10_000
    assert plot_ablation.main(plot_ablation.parse(["--runs", str(tmp_path / "none"), "--out", str(out)])) == 2


def test_inspect_policy_reports_the_normaliser_per_term(tmp_path, capsys):
    """An outlier-inflated angular-velocity std shows beside its sensor range; a policy without a normaliser
    and a missing file get clear errors."""
    import torch

    class Normalizer(torch.nn.Module):
        def __init__(self):
            super().__init__()
            std = torch.ones(1, 58)
            std[0, 5:8] = 1000.0  # base angular velocity, as after a contact blow-up
            self.register_buffer("_mean", torch.zeros(1, 58))
            self.register_buffer("_std", std)
            self.register_buffer("count", torch.tensor(5.0))

        def forward(self, x):
            return (x - self._mean) / self._std

    class Policy(torch.nn.Module):
        def __init__(self, normalizer: bool):
            super().__init__()
            self.obs_normalizer = Normalizer() if normalizer else torch.nn.Identity()

        def forward(self, x):
            return self.obs_normalizer(x)[:, :6]

    good, bare = tmp_path / "policy.pt", tmp_path / "bare.pt"
    torch.jit.script(Policy(True)).save(str(good))
    torch.jit.script(Policy(False)).save(str(bare))
    report = tmp_path / "report.json"
    assert inspect_policy.main(inspect_policy.parse([str(good), "--json", str(report)])) == 0
    out = capsys.readouterr().out
    assert "base_angular_velocity" in out and "sensor range +-34.9" in out
    terms = json.loads(report.read_text())["policies"][0]["terms"]
    assert terms["base_angular_velocity"]["std"] == [1000.0] * 3 and terms["wheel_speed"]["limit"] == 600.0
    from dbee.learning.shac import MlpActor

    shac = tmp_path / "shac.pt"  # SHAC's own normaliser layout (mean, var)
    actor = MlpActor(58, 6, (8,))
    actor.normalizer.var[5:8] = 1.0e6
    torch.jit.script(actor).save(str(shac))
    assert inspect_policy.main(inspect_policy.parse([str(shac)])) == 0
    std = inspect_policy.describe(shac)["terms"]["base_angular_velocity"]["std"]
    assert std == [pytest.approx(1000.0, rel=1e-6)] * 3
    capsys.readouterr()
    assert inspect_policy.main(inspect_policy.parse([str(bare)])) == 2
    assert "no observation normaliser" in capsys.readouterr().err
    assert inspect_policy.main(inspect_policy.parse([str(tmp_path / "none.pt")])) == 2


def test_train_observation_limits_flag_reaches_the_task_config():
    on, _ = train.config(train.parse(["--device", "cpu", "--worlds", "2"]))
    off, _ = train.config(train.parse(["--device", "cpu", "--worlds", "2", "--no-observation-limits"]))
    assert on.saturate_observation and not off.saturate_observation
    assert off.to_dict()["saturate_observation"] is False  # recorded with the run


def test_replay_gap_tiny(tmp_path):
    """Three control steps of a constant action on MuJoCo, replayed on both differentiable solvers (SemiImplicit at
    two friction scales): the report holds every row, and in the first step (the spawn drop, before any contact) the
    models agree."""
    out = tmp_path / "replay"
    argv = ["constant:0.3,0.3,0.2,0.2,0,0", "--steps", "3", "--friction-scales", "1", "2", "--out", str(out)]
    assert replay_gap.main(replay_gap.parse(argv)) == 0
    report = json.loads((out / "replay_gap.json").read_text())
    names = ["fused friction x1.0", "fused friction x2.0", "semi_implicit friction x1.0", "semi_implicit friction x2.0"]
    assert len(report["mujoco"]) == 3 and sorted(report["replays"]) == names
    for name in names[::2]:
        first = report["mujoco"][0], report["replays"][name][0]
        assert abs(first[0]["z_m"] - first[1]["z_m"]) < 1e-3 and abs(first[0]["pitch_deg"] - first[1]["pitch_deg"]) < 1
        assert first[0]["rotor_speed_rad_s"] == pytest.approx(first[1]["rotor_speed_rad_s"], rel=1e-3)
    assert replay_gap.main(replay_gap.parse(["--friction-scales", "0", "--out", str(out)])) == 2


def test_paired_change_hand_example(tmp_path, capsys):
    """Two evaluations of the same three episodes: the refined one succeeds in two of them with 10 % and 30 %
    less energy; the pair it failed is left out, so the change is -20 %, lowered in both pairs."""
    import math

    from dbee.runs import paired_change

    def write(name, rows):
        folder = tmp_path / name
        folder.mkdir()
        # each episode's robot as evaluate.py records it: world 1's is heavy (mass 1.2, thrust 0.9 and 0.9)
        robot = {
            0: {"mass_factor": 1.0, "thrust_scale": [1.1, 0.9]},
            1: {"mass_factor": 1.2, "thrust_scale": [0.9, 0.9]},
        }
        records = [{"world": w, "reason": r, "energy_j": e, "robot": robot.get(w, {})} for w, r, e in rows]
        (folder / "summary.json").write_text(json.dumps({"episode_records": records, "success_rate": 1.0,
                                                         "success_energy_j_mean": 1.0}))  # fmt: skip
        return folder

    base = write("base", [(0, "goal", 100.0), (1, "goal", 100.0), (2, "goal", 100.0)])
    other = write("other", [(0, "goal", 90.0), (1, "goal", 70.0), (2, "collision", 5.0)])
    _, a = paired_change.episodes(base)
    _, b = paired_change.episodes(other)
    result = paired_change.paired_change(a, b)
    assert result["pairs"] == 2 and result["lower"] == 2 and result["change"] == pytest.approx(-0.2)
    # per-pair changes -10 % and -30 %: their median; with two pairs the "5 costliest" are both, the whole change
    assert result["median"] == pytest.approx(-0.2) and result["tail_share"] == pytest.approx(-0.2)
    assert paired_change.paired_change(a, b, tail=1)["tail_share"] == pytest.approx(-0.1 / 2)
    assert -0.3 - 1e-9 <= result["ci95"][0] <= result["ci95"][1] <= -0.1 + 1e-9
    assert result["tail_keys"] == [(0, 0), (1, 0)]  # -10 % costs more than -30 %
    assert paired_change.thrust_to_weight(a[(1, 0)]) == pytest.approx(0.75)
    assert math.isnan(paired_change.thrust_to_weight(a[(2, 0)]))  # not recorded
    assert paired_change.main(paired_change.parse([str(base), str(other)])) == 0
    out = capsys.readouterr().out
    assert "-20.0 %" in out and "world 1 episode 0: 100.0 -> 70.0 J; its robot's thrust/weight 0.750" in out
    assert paired_change.main(paired_change.parse([str(base), str(tmp_path / "missing")])) == 2


def _sweep(base_success: float, rows: list[tuple[int, float, float]], episodes: int = 4) -> list[dict]:
    """An eval-checkpoints table: its base row, then (iteration, success rate, change) of run "r"."""
    table = [{"run": "base", "iteration": None, "policy": "start.pt", "episodes": episodes,
              "success_rate": base_success, "change": 0.0}]  # fmt: skip
    table += [{"run": "r", "iteration": i, "policy": f"r/policy_{i:05d}.pt", "episodes": episodes,
               "success_rate": s, "change": c} for i, s, c in rows]  # fmt: skip
    return table


def test_select_validated_hand_example(tmp_path, capsys):
    """Two validation sets of 4 episodes. Set A: the start fails none; set B: it fails one. Iteration 10 keeps
    the start's success on both (mean change -7.5 %); 20 fails one more on A (mean -35 %), 30 one more on B
    (mean -25 %). Without slack only 10 is eligible; with one episode of slack 20 wins; a tie goes to the later
    iteration; a NaN change is not eligible."""
    import math

    from dbee.paired import select_validated as select
    from dbee.runs import select_validated

    a = _sweep(1.0, [(10, 1.0, -0.10), (20, 0.75, -0.30), (30, 1.0, -0.20)])
    b = _sweep(0.75, [(10, 1.0, -0.05), (20, 0.75, -0.40), (30, 0.5, -0.30)])
    choice, candidates = select([a, b])
    assert choice["iteration"] == 10 and choice["score"] == pytest.approx(-0.075)
    assert [c["failures"] for c in candidates] == [[0, 0], [1, 1], [0, 2]]
    assert [c["eligible"] for c in candidates] == [True, False, False]
    assert select([a, b], slack=1)[0]["policy"] == "r/policy_00020.pt"
    tie = _sweep(1.0, [(10, 1.0, -0.2), (20, 1.0, -0.2), (30, 1.0, math.nan)])
    assert select([tie])[0]["iteration"] == 20
    assert select([_sweep(1.0, [(10, 0.5, -0.5)])])[0] is None
    with pytest.raises(ValueError, match="base row"):
        select([a[1:]])
    for name, table in (("a", a), ("b", b)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "checkpoints.json").write_text(json.dumps({"rows": table}))
    argv = [str(tmp_path / "a"), str(tmp_path / "b"), "--json", str(tmp_path / "pick.json")]
    assert select_validated.main(select_validated.parse(argv)) == 0
    out = capsys.readouterr()
    assert out.out.strip() == "r/policy_00010.pt" and "failures [1, 1]" in out.err
    assert json.loads((tmp_path / "pick.json").read_text())["choice"]["iteration"] == 10
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "checkpoints.json").write_text(json.dumps({"rows": _sweep(1.0, [(10, 0.5, -0.5)])}))
    assert select_validated.main(select_validated.parse([str(tmp_path / "c")])) == 1
    assert capsys.readouterr().out == ""
    assert select_validated.main(select_validated.parse([str(tmp_path / "missing")])) == 2
    assert select_validated.main(select_validated.parse([str(tmp_path / "a"), "--slack", "-1"])) == 2


def test_set_gains_writes_an_ablated_copy(tmp_path, capsys):
    """The committed paired-gain policy with its airborne tilt and rotor gains set to 1: the copy's airborne row is
    (kept wheel gain, 1, 1), its contact row untouched, and on an airborne observation its tilt and rotor actions
    are the refined ones divided by their refined gains; bad input names the flag or the file."""
    set_gains = load_script("experiments/gain_ablation/set_gains.py")
    import torch

    from dbee.observation import ObservationLayout

    source = REPO / "docs" / "policies" / "h100_2026-12-23" / "refine_paired_s0.pt"
    out = tmp_path / "air.pt"
    argv = [str(source), "--airborne", "keep", "1", "1", "--out", str(out)]
    assert set_gains.main(set_gains.parse(argv)) == 0
    before, after = torch.jit.load(str(source)), torch.jit.load(str(out))
    g0, g1 = before.gains.detach(), after.gains.detach()
    assert torch.equal(g1[0], g0[0]) and g1[1, 0] == g0[1, 0] and torch.equal(g1[1, 1:], torch.ones(2))
    layout = ObservationLayout("scan6x6")
    obs = torch.randn(8, layout.size)
    obs[:, layout.slices()["wheel_contact"]] = 0.0  # both wheels off the ground: the airborne row applies
    with torch.no_grad():
        a0, a1 = before(obs), after(obs)
    assert torch.allclose(a1[:, :2], a0[:, :2])  # the wheels' kept gain
    assert torch.allclose(a1[:, 2:4], a0[:, 2:4] / g0[1, 1], atol=1e-6)
    assert torch.allclose(a1[:, 4:], a0[:, 4:] / g0[1, 2], atol=1e-6)
    assert "wrote" in capsys.readouterr().out
    assert set_gains.main(set_gains.parse([str(source), "--contact", "1", "--out", str(out)])) == 2
    assert "--contact: give 3 values" in capsys.readouterr().err
    assert set_gains.main(set_gains.parse([str(source), "--airborne", "1", "x", "1", "--out", str(out)])) == 2
    assert "--airborne: 'x' is neither a number nor keep" in capsys.readouterr().err
    plain = REPO / "docs" / "policies" / "h100_2026-12-23" / "ppo_hybrid_00200.pt"
    assert set_gains.main(set_gains.parse([str(plain), "--airborne", "1", "1", "1", "--out", str(out)])) == 2
    assert "no (2, columns) 'gains'" in capsys.readouterr().err


def test_paired_change_by_thrust_to_weight_quartile():
    """Eight pairs with robots of thrust/weight 0.8 ... 1.5: the weakest two cost 50 % more, the rest 20 % less,
    so the first quartile shows +50 % and the other three -20 %, two pairs each; no robots recorded: no rows."""
    from dbee.paired import change_by_quartile

    def rec(ratio, energy):
        return {"reason": "goal", "energy_j": energy, "robot": {"mass_factor": 1.0, "thrust_scale": [ratio, ratio]}}

    ratios = [0.8 + 0.1 * i for i in range(8)]
    base = {(i, 0): rec(r, 100.0) for i, r in enumerate(ratios)}
    other = {(i, 0): rec(r, 150.0 if i < 2 else 80.0) for i, r in enumerate(ratios)}
    rows = change_by_quartile(base, other)
    assert [row["pairs"] for row in rows] == [2, 2, 2, 2]
    assert [round(row["change"], 9) for row in rows] == [0.5, -0.2, -0.2, -0.2]
    assert rows[0]["low"] == pytest.approx(0.8) and rows[-1]["high"] == pytest.approx(1.5)
    bare = {k: {"reason": "goal", "energy_j": 1.0} for k in base}
    assert change_by_quartile(bare, bare) == []
