"""runs.py eval-checkpoints (dbee.runs.eval_checkpoints): a run's kept policies evaluated on the base policy's
episodes. The same policy as the base pairs to a change of exactly zero; the training log's window means match a
hand computation; a second sweep reuses the evaluations it finds, unless the policy file changed."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from dbee.learning.runlog import window_mean
from dbee.runs import eval_checkpoints

REPO = Path(__file__).resolve().parents[2]

KEPT = REPO / "docs" / "policies" / "h100_2026-12-23"
# The kept policies were trained on the 5-inch robot (their _config.json says so): evaluated on it.
FIVE_INCH = REPO / "assets" / "doublebee_5in" / "doublebee_5in.usda"


def make_run(root: Path) -> Path:
    """A run with two kept policies, the start itself (iteration 10) and its refinement (iteration 20), and a
    log whose success is 0.5 before iteration 10 and 1.0 from it."""
    run = root / "refine_run"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copy(KEPT / "ppo_hybrid_00200.pt", run / "checkpoints" / "policy_00010.pt")
    shutil.copy(KEPT / "refine_paired_s0.pt", run / "checkpoints" / "policy_00020.pt")
    rows = [{"iteration": i, "episode/success_rate": 0.5 if i < 10 else 1.0, "episode/energy_j": float(i)}
            for i in range(20)]  # fmt: skip
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return run


def test_window_mean_is_the_rows_before_the_policy():
    rows = [{"iteration": i, "x": float(i)} for i in range(10)] + [{"iteration": 10, "x": math.nan}]
    assert window_mean(rows, "x", 10, 4) == pytest.approx((6 + 7 + 8 + 9) / 4)
    assert window_mean(rows, "x", 11, 1) != window_mean(rows, "x", 11, 1)  # NaN


def test_sweep_pairs_against_the_base_and_resumes(tmp_path, capsys):
    run = make_run(tmp_path)
    argv = [str(KEPT / "ppo_hybrid_00200.pt"), str(run), "--worlds", "2", "--episodes", "2", "--window", "5",
            "--asset", str(FIVE_INCH), "--friction-combination", "solver", "--no-sensing-noise",
            "--out", str(tmp_path / "sweep")]  # fmt: skip  # the conditions the 5-inch policies trained under
    assert eval_checkpoints.main(eval_checkpoints.parse(argv)) == 0
    table = json.loads((tmp_path / "sweep" / "checkpoints.json").read_text())
    base, same, refined = table["rows"]
    assert base["run"] == "base" and same["iteration"] == 10 and refined["iteration"] == 20
    assert refined["policy"] == str(run / "checkpoints" / "policy_00020.pt") and base["episodes"] == 2
    # the start evaluated again on the same episodes: the same energies, a change of exactly zero
    assert same["success_energy_j"] == pytest.approx(base["success_energy_j"])
    assert same["pairs"] == 2, (
        "the start reaches the goal in both episodes (1.00 on this stair, docs/notebook/2026-12-24.md)"
    )
    assert same["change"] == pytest.approx(0.0, abs=1e-12) and same["ci95"] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert same["train_success_rate"] == pytest.approx(0.5) and refined["train_success_rate"] == pytest.approx(1.0)
    assert refined["train_energy_j"] == pytest.approx((15 + 16 + 17 + 18 + 19) / 5)
    assert table["arguments"]["runs"] == [str(run)] and table["arguments"]["worlds"] == 2
    assert table["arguments"]["asset"] == str(FIVE_INCH)
    summary = json.loads((tmp_path / "sweep" / "base" / "summary.json").read_text())
    assert summary["config"]["arguments"]["asset"] == str(FIVE_INCH)
    capsys.readouterr()
    assert eval_checkpoints.main(eval_checkpoints.parse(argv)) == 0
    assert capsys.readouterr().out.count(": reused") == 3
    # a kept policy replaced by another file under the same name is evaluated again, not reused
    shutil.copy(KEPT / "refine_paired_s0.pt", run / "checkpoints" / "policy_00010.pt")
    assert eval_checkpoints.main(eval_checkpoints.parse(argv)) == 0
    assert capsys.readouterr().out.count(": reused") == 2
    rows = json.loads((tmp_path / "sweep" / "checkpoints.json").read_text())["rows"]
    assert rows[1]["success_energy_j"] == pytest.approx(rows[2]["success_energy_j"])  # now the refined policy twice
    # an evaluation on another robot is not reused either: the base alone, on the shipped asset
    on_shipped = [a for a in argv if a not in ("--asset", str(FIVE_INCH))]  # reuse needs the same robot too
    assert eval_checkpoints.main(eval_checkpoints.parse(on_shipped)) == 0
    assert capsys.readouterr().out.count(": reused") == 0


def test_bad_arguments_fail_with_a_message(tmp_path, capsys):
    assert eval_checkpoints.main(eval_checkpoints.parse([str(KEPT / "ppo_hybrid_00200.pt"), str(tmp_path)])) == 2
    assert "no kept policies" in capsys.readouterr().err
    run = make_run(tmp_path)
    assert (
        eval_checkpoints.main(eval_checkpoints.parse([str(KEPT / "ppo_hybrid_00200.pt"), str(run), "--every", "0"]))
        == 2
    )
    assert "--every 0" in capsys.readouterr().err
