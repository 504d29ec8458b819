"""Reward terms per control step from a training log, against a hand computation."""

from __future__ import annotations

import json

import pytest

from dbee.learning.runlog import best_checkpoint, kept_policies, per_step_terms, read_log, success_drop

ROWS = [
    {"iteration": 0},  # no episode finished in this iteration: skipped
    {"reward/target": 10.0, "reward/tilt": -6.0, "reward/terminal": 10.0, "episode/length_s": 1.0},
    {"reward/target": 20.0, "reward/tilt": -2.0, "reward/terminal": -10.0, "episode/length_s": 3.0},
]


def test_per_step_terms_match_the_hand_computation():
    # means over the two rows: target 15, tilt -4, terminal 0, length 2 s = 100 steps of 0.02 s
    terms = per_step_terms(ROWS, control_dt=0.02)
    assert terms["steps"] == pytest.approx(100.0) and terms["rows"] == 2
    assert terms["target"] == pytest.approx(0.15) and terms["tilt"] == pytest.approx(-0.04)
    assert terms["terminal"] == pytest.approx(0.0) and terms["total"] == pytest.approx(0.11)  # terminal left out
    last = per_step_terms(ROWS, control_dt=0.02, last=1)  # 3 s = 150 steps
    assert last["target"] == pytest.approx(20.0 / 150) and last["terminal"] == pytest.approx(-10.0 / 150)
    with pytest.raises(ValueError, match="no row"):
        per_step_terms(ROWS[:1], control_dt=0.02)
    with pytest.raises(ValueError, match="control_dt"):
        per_step_terms(ROWS, control_dt=0.0)


def test_read_log_names_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="no training log"):
        read_log(tmp_path)
    (tmp_path / "log.jsonl").write_text(json.dumps(ROWS[1]) + "\n{broken\n" + json.dumps(ROWS[2]) + "\n")
    with pytest.raises(ValueError, match=r"log.jsonl:2: not a JSON row"):
        read_log(tmp_path)


def test_read_log_tolerates_a_torn_last_line(tmp_path, capsys):
    """A run killed mid-write leaves its last row cut off: the rows before it are read, and a note says so."""
    (tmp_path / "log.jsonl").write_text(json.dumps(ROWS[1]) + "\n" + json.dumps(ROWS[2])[:25])
    assert read_log(tmp_path) == [ROWS[1]]
    assert "last line is torn" in capsys.readouterr().err


def test_best_checkpoint_is_the_peak_before_a_collapse(tmp_path):
    """Success rises to 1.0 by iteration 40 and collapses after 60 (the loitering run's shape): of the policies
    kept every 20 iterations the one at 60 scores best over the 10 iterations before it; ties go later."""
    success = [min(i / 40, 1.0) if i < 60 else 0.4 for i in range(100)]
    rows = [{"iteration": i, "episode/success_rate": v} for i, v in enumerate(success)]
    rows[55].pop("episode/success_rate")  # an iteration in which no episode ended
    rows[56]["episode/success_rate"] = float("nan")
    (tmp_path / "checkpoints").mkdir()
    for n in (20, 40, 60, 80, 100):
        (tmp_path / "checkpoints" / f"policy_{n:05d}.pt").write_bytes(b"")
    (tmp_path / "checkpoints" / "policy_x.pt").write_bytes(b"")  # not a kept policy's name: ignored
    path, iteration, score = best_checkpoint(tmp_path, rows, window=10)
    assert (iteration, score) == (60, 1.0) and path == tmp_path / "checkpoints" / "policy_00060.pt"
    path, iteration, score = best_checkpoint(tmp_path, rows, window=30)  # 60: rows 30-59 less the 2 skipped
    assert iteration == 60 and score == pytest.approx((sum(success[30:40]) + 18) / 28)
    with pytest.raises(ValueError, match="no row of the log has 'episode/energy_j'"):
        best_checkpoint(tmp_path, rows, metric="episode/energy_j")
    with pytest.raises(ValueError, match="window 0"):
        best_checkpoint(tmp_path, rows, window=0)
    with pytest.raises(FileNotFoundError, match="no kept policies"):
        best_checkpoint(tmp_path / "none", rows)


def test_success_drop_compares_the_last_window_with_the_best_earlier_one():
    # success 1.0 in iterations 0-3, then 0.5 in 4-7; a row without episodes (NaN) in between is left out
    rows = [{"iteration": i, "episode/success_rate": 1.0 if i < 4 else 0.5} for i in range(8)]
    rows.insert(4, {"iteration": 99, "episode/success_rate": float("nan")})
    warning = success_drop(rows, window=4, drop=0.2)
    assert warning is not None and "from 1.00 (iterations 0-3) to 0.50 over the last 4" in warning
    assert success_drop(rows, window=4, drop=0.6) is None  # a fall of 0.5 is within 0.6
    assert success_drop(rows[:6], window=4) is None  # fewer than two windows of finished episodes
    rising = [{"iteration": i, "episode/success_rate": i / 10} for i in range(10)]
    assert success_drop(rising, window=3) is None
    with pytest.raises(ValueError, match="window"):
        success_drop(rows, window=0)


def test_kept_policies_are_in_iteration_order_and_skip_other_files(tmp_path):
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    for name in ("policy_00100.pt", "policy_00025.pt", "policy_latest.pt", "critic_00025.pt", "policy_00200.pt"):
        (folder / name).write_bytes(b"")
    kept = kept_policies(tmp_path)
    assert list(kept) == [25, 100, 200] and kept[100].name == "policy_00100.pt"
    with pytest.raises(FileNotFoundError, match="no kept policies"):
        kept_policies(tmp_path / "elsewhere")
