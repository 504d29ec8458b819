"""dbee.learning.resume: the kept previous checkpoint a damaged one falls back to, the log cut back to the
checkpoint's iteration (a torn last line tolerated), and a resumed run's configuration and arguments."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from dbee.learning.resume import (
    CHECKPOINT,
    PREVIOUS,
    CheckpointError,
    check_resumed_config,
    config_changes,
    load_checkpoint,
    read_rows,
    resumed_arguments,
    save_checkpoint,
    truncate_log,
)

KEYS = ("alg", "iteration")


def test_save_checkpoint_keeps_the_one_it_replaces(tmp_path):
    save_checkpoint({"alg": {}, "iteration": 1}, tmp_path)
    assert not (tmp_path / PREVIOUS).exists()
    save_checkpoint({"alg": {}, "iteration": 2}, tmp_path)
    assert torch.load(tmp_path / CHECKPOINT, weights_only=False)["iteration"] == 2
    assert torch.load(tmp_path / PREVIOUS, weights_only=False)["iteration"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT, PREVIOUS]  # no temporaries left


@pytest.mark.parametrize("damage", ["truncated", "random", "empty", "wrong"])
def test_a_damaged_checkpoint_falls_back_to_the_previous_one(tmp_path, damage, capsys):
    save_checkpoint({"alg": {}, "iteration": 1}, tmp_path)
    save_checkpoint({"alg": {}, "iteration": 2}, tmp_path)
    path = tmp_path / CHECKPOINT
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:100])
    elif damage == "random":
        path.write_bytes(bytes(range(256)) * 8)
    elif damage == "empty":
        path.write_bytes(b"")
    else:  # a readable torch file that is no checkpoint of this algorithm (a SHAC one under PPO)
        torch.save({"learner": {}}, path)
    saved, source = load_checkpoint(tmp_path, KEYS)
    assert saved["iteration"] == 1 and source == tmp_path / PREVIOUS
    note = capsys.readouterr().out
    assert str(path) in note and "resuming from" in note and "\n" not in note.strip()


def test_no_resumable_checkpoint_names_both_files(tmp_path):
    (tmp_path / CHECKPOINT).write_bytes(b"garbage")
    with pytest.raises(CheckpointError) as caught:
        load_checkpoint(tmp_path, KEYS)
    message = str(caught.value)
    assert f"{tmp_path / CHECKPOINT}: unreadable" in message and f"{tmp_path / PREVIOUS}: missing" in message
    assert "\n" not in message and "start a new --out" in message
    torch.save([1, 2], tmp_path / PREVIOUS)  # readable, but not a dict of a checkpoint's keys
    with pytest.raises(CheckpointError, match="lacks alg, iteration"):
        load_checkpoint(tmp_path, KEYS)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(tmp_path / "none", KEYS)


def rows_of(path: Path) -> list[int]:
    return [json.loads(line)["iteration"] for line in path.read_text().splitlines()]


def test_truncate_log_drops_the_replayed_rows_and_a_torn_line(tmp_path):
    log = tmp_path / "log.jsonl"
    log.write_text("".join(json.dumps({"iteration": i, "x": 0.5}) + "\n" for i in range(5)) + '{"iteration": 5, "x')
    rows, lines, torn = read_rows(log)
    assert [r["iteration"] for r in rows] == [0, 1, 2, 3, 4] and torn and len(lines) == 5
    assert truncate_log(log, 3) == 3  # rows 3 and 4 run again; the torn row 5 goes too
    assert rows_of(log) == [0, 1, 2] and log.read_text().endswith("\n")
    before = log.stat().st_mtime_ns
    assert truncate_log(log, 3) == 0 and log.stat().st_mtime_ns == before  # nothing to drop: untouched
    assert truncate_log(tmp_path / "none.jsonl", 3) == 0
    log.write_text('{"iteration": 0}\n{broken\n{"iteration": 1}\n')  # damage inside the log is no torn write
    with pytest.raises(ValueError, match=r"log.jsonl:2: not a JSON row"):
        truncate_log(log, 1)


def test_config_changes_name_the_setting():
    saved = {"iterations": 10, "ppo": {"gamma": 0.99, "hidden": (8, 8)}, "task": {"actuation": "wheels_only"}}
    new = {"iterations": 20, "ppo": {"gamma": 0.99, "hidden": [8, 8]}, "task": {"actuation": "hybrid", "new": 1}}
    # tuples and lists alike (a record read back from JSON); a setting only one side has is left out
    assert config_changes(saved, new, ("iterations",)) == [("task.actuation", "wheels_only", "hybrid")]
    assert config_changes(saved, new, ("iterations", "task")) == []
    with pytest.raises(ValueError, match=r"task.actuation = 'wheels_only', now 'hybrid'"):
        check_resumed_config(saved, new, Path("run/checkpoint.pt"), ("iterations",))
    check_resumed_config(None, new, Path("run/checkpoint.pt"), ())  # nothing recorded: nothing to check


@dataclass(frozen=True)
class Flags:
    iterations: int = 5
    actuation: str = "hybrid"
    out: Path = Path("runs/x")
    asset: Path | None = None
    bounds: tuple[float, float] | None = None
    given: tuple[str, ...] | None = None


def test_resumed_arguments_keep_the_run_and_refuse_a_given_change():
    recorded = {"iterations": 5, "actuation": "wheels_only", "out": "runs/x", "asset": "robot.usda",
                "bounds": [0.5, 2.0]}  # fmt: skip
    resumed, kept, conflicts = resumed_arguments(Flags(iterations=9, given=("iterations",)), recorded, ("iterations",))
    assert resumed == Flags(iterations=9, actuation="wheels_only", asset=Path("robot.usda"), bounds=(0.5, 2.0),
                            given=("iterations",))  # fmt: skip
    assert kept == {"actuation": "wheels_only", "asset": "robot.usda", "bounds": [0.5, 2.0]} and conflicts == []
    _, _, conflicts = resumed_arguments(Flags(actuation="hybrid", given=("actuation",)), recorded, ())
    assert conflicts == [("actuation", "hybrid", "wheels_only")]  # given explicitly, even at its default
    _, _, conflicts = resumed_arguments(Flags(actuation="propellers_only"), recorded, ())  # built in code
    assert conflicts == [("actuation", "propellers_only", "wheels_only")]
    assert resumed_arguments(Flags(), None, ()) == (Flags(), {}, [])  # a run that recorded no arguments
    # a changeable field left out keeps the run's value (its planned iterations); a fresh one keeps this call's
    resumed, kept, _ = resumed_arguments(Flags(out=Path("runs/y")), recorded, ("iterations",), fresh=("out",))
    assert resumed.iterations == 5 and resumed.out == Path("runs/y") and "out" not in kept
    recorded_nine = {**recorded, "iterations": 9}
    resumed, kept, _ = resumed_arguments(Flags(), recorded_nine, ("iterations",))
    assert resumed.iterations == 9 and kept["iterations"] == 9
