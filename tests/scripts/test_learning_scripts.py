"""Smoke runs of the learning entry points: train, plot_rollout and bench_task on tiny CPU budgets."""

from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "scripts"))

import bench_task  # noqa: E402
import plot_rollout  # noqa: E402
import train  # noqa: E402


def test_train_then_plot_the_policy(tmp_path):
    out = tmp_path / "run"
    args = train.parse(["--device", "cpu", "--worlds", "4", "--iterations", "1", "--steps-per-env", "4",
                        "--terrain", "flat", "--out", str(out), "--no-tensorboard"])  # fmt: skip
    assert train.main(args) == 0
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"
    plot_out = tmp_path / "rollout"
    args = plot_rollout.parse([str(out / "policy.pt"), "--terrain", "flat", "--worlds", "2", "--max-steps", "10",
                               "--out", str(plot_out)])  # fmt: skip
    assert plot_rollout.main(args) == 0
    report = json.loads((plot_out / "rollout.json").read_text())
    assert 0.0 <= report["thrust_over_weight_fraction"] <= 1.0 and report["weight_n"] > 3.0
    assert (plot_out / "rollout.png").stat().st_size > 10_000


def test_bad_arguments_exit_non_zero(tmp_path, capsys):
    assert train.main(train.parse(["--algo", "ppo", "--resume", "--out", str(tmp_path / "none"), "--worlds", "2",
                                   "--device", "cpu", "--terrain", "flat"])) == 2  # fmt: skip
    assert "no checkpoint" in capsys.readouterr().err
    assert plot_rollout.main(plot_rollout.parse(["nothing.pt", "--out", str(tmp_path / "p"), "--worlds", "1",
                                                 "--terrain", "flat"])) == 2  # fmt: skip


def test_bench_task_tiny(tmp_path):
    out = tmp_path / "bench.json"
    rows = bench_task.main(bench_task.parse(["--device", "cpu", "--worlds", "2", "--control-steps", "2",
                                             "--terrain", "flat", "--json", str(out)]))  # fmt: skip
    assert [r["case"] for r in rows] == ["task", "task (no action check)", "bare simulator"]
    assert all(r["world_control_steps_per_s"] > 0 for r in rows)
    assert json.loads(out.read_text())["rows"][2]["vs_bare"] == 1.0
