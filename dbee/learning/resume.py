"""Resuming an interrupted training run (``scripts/train.py --resume``; PPO and SHAC alike) without losing it.

A run killed mid-iteration (SIGINT, SIGTERM, a GPU call's time limit) leaves ``OUT/checkpoint.pt`` at its last
checkpoint and ``OUT/log.jsonl`` some iterations further on, its last line possibly torn. Resuming then:

* loads the newest readable checkpoint: ``checkpoint.pt``, else ``checkpoint_previous.pt``, the one it replaced
  (:func:`save_checkpoint` keeps it), so a damaged ``checkpoint.pt`` costs ``checkpoint_every`` iterations, not
  the run; a file that is no checkpoint of this algorithm is refused by name (:class:`CheckpointError`);
* refuses a configuration that differs from the run's (:func:`check_resumed_config`): a changed observation or
  actuation would otherwise crash on the networks' shapes or silently rewrite the run's record;
* cuts ``log.jsonl`` back to the checkpoint's iteration (:func:`truncate_log`), so the replayed iterations are
  not logged twice and a torn last line does not make the log unreadable.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import MISSING, asdict, fields, replace
from pathlib import Path

from dbee.atomic import replaced_atomically, write_text_atomic

CHECKPOINT = "checkpoint.pt"
PREVIOUS = "checkpoint_previous.pt"  # the checkpoint that checkpoint.pt replaced: the fallback


class CheckpointError(ValueError):
    """No checkpoint of the run can be resumed; the message names the files and what to do."""


def save_checkpoint(state: dict, out: Path) -> Path:
    """``state`` written to ``out/checkpoint.pt`` atomically; the checkpoint it replaces is kept as
    ``out/checkpoint_previous.pt`` (:func:`load_checkpoint` falls back to it). Returns the checkpoint's path."""
    import torch

    path = Path(out) / CHECKPOINT
    with replaced_atomically(path) as tmp:
        torch.save(state, tmp)
        # Only once the new one is complete: a kill between the two renames leaves the previous one to resume.
        if path.is_file():
            os.replace(path, path.with_name(PREVIOUS))
    return path


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    detail = text[0] if text else ""
    detail = detail if len(detail) <= 120 else detail[:117] + "..."
    return f"{type(error).__name__}: {detail}" if detail else type(error).__name__


def load_checkpoint(out: Path, required: Iterable[str], announce: bool = True) -> tuple[dict, Path]:
    """The newest resumable checkpoint of the run in ``out`` and its path: ``checkpoint.pt``, or where that is
    missing, unreadable or not a checkpoint with the ``required`` keys, ``checkpoint_previous.pt`` (a line says
    so when ``announce``). Loaded onto the CPU (module and optimizer states copy themselves to their device).

    Raises FileNotFoundError where neither file exists and :class:`CheckpointError` naming both files' faults
    where neither can be resumed."""
    import torch

    out = Path(out)
    candidates = [out / CHECKPOINT, out / PREVIOUS]
    if not any(p.is_file() for p in candidates):
        raise FileNotFoundError(f"--resume: no checkpoint at {out / CHECKPOINT}; start without --resume")
    required = tuple(required)
    faults = []
    for path in candidates:
        if not path.is_file():
            faults.append(f"{path}: missing")
            continue
        try:
            saved = torch.load(path, weights_only=False, map_location="cpu")
        # A damaged file fails in whichever layer reads it first (zip reader: RuntimeError; pickle:
        # UnpicklingError, EOFError, KeyError, ...): every one of them means "not resumable", named below.
        except Exception as error:  # noqa: BLE001
            faults.append(f"{path}: unreadable, truncated or corrupted ({_first_line(error)})")
            continue
        missing = [key for key in required if not isinstance(saved, dict) or key not in saved]
        if missing:
            faults.append(f"{path}: not a checkpoint of this algorithm (it lacks {', '.join(missing)})")
            continue
        if faults and announce:
            print(f"resume: {faults[0]}; resuming from {path}, the checkpoint before it", flush=True)
        return saved, path
    raise CheckpointError(f"--resume: {'; '.join(faults)}: nothing here to resume; start a new --out")


def _plain(value: object) -> object:
    """JSON's view of ``value`` (tuples as lists, paths as strings): what a recorded configuration holds."""
    return json.loads(json.dumps(value, default=str))


def config_changes(saved: dict, new: dict, changeable: Iterable[str] = ()) -> list[tuple[str, object, object]]:
    """The settings (dotted paths, e.g. ``task.actuation``) whose values differ between a run's recorded
    configuration ``saved`` and ``new``, as ``(path, saved value, new value)``; paths in ``changeable`` (and
    everything under them) are left out, and so are settings only one of them has."""
    skip = set(changeable)
    changes: list[tuple[str, object, object]] = []

    def walk(a: object, b: object, prefix: str) -> None:
        if prefix in skip:
            return
        if isinstance(a, dict) and isinstance(b, dict):
            # A setting only one side knows is one the code added or removed since the run was recorded.
            for key in sorted(set(a) & set(b), key=str):
                walk(a[key], b[key], f"{prefix}.{key}" if prefix else str(key))
        elif a != b:
            changes.append((prefix, a, b))

    walk(_plain(saved), _plain(new), "")
    return changes


def check_resumed_config(saved: dict | None, new: dict, source: Path, changeable: Iterable[str]) -> None:
    """Refuse to resume the run whose checkpoint ``source`` recorded the configuration ``saved`` under the
    differing configuration ``new`` (:func:`config_changes`), naming every changed setting. A checkpoint
    without a recorded configuration (None) is not checked."""
    if saved is None:
        return
    changes = config_changes(saved, new, changeable)
    if changes:
        listed = "; ".join(f"{path} = {old!r}, now {value!r}" for path, old, value in changes)
        raise ValueError(f"--resume: this configuration differs from the run's ({source}): {listed}; a "
                         "resumed run keeps its configuration: give the run's settings (config.json) or a new "
                         "--out")  # fmt: skip


def read_rows(path: Path) -> tuple[list[dict], list[str], bool]:
    """The rows of a JSON-lines log, their lines, and whether a torn last line (a write cut off by a kill) was
    left out. A damaged line anywhere else raises ValueError naming the file and line."""
    path = Path(path)
    lines = path.read_text().splitlines()
    rows, kept, torn = [], [], False
    for number, line in enumerate(lines, start=1):
        try:
            row = json.loads(line)
            if not isinstance(row, dict):
                raise json.JSONDecodeError("not a JSON object", line, 0)
        except json.JSONDecodeError as error:
            if number == len(lines):
                torn = True
                break
            raise ValueError(f"{path}:{number}: not a JSON row ({error.msg}); the log is damaged") from error
        rows.append(row)
        kept.append(line)
    return rows, kept, torn


def truncate_log(path: Path, iteration: int) -> int:
    """Cut the training log ``path`` back to the rows of iterations before ``iteration`` (a resumed run's
    first), dropping a torn last line too; rewritten atomically, untouched where nothing goes. Returns the
    number of lines dropped (0 where the file does not exist)."""
    path = Path(path)
    if not path.is_file():
        return 0
    rows, lines, torn = read_rows(path)
    keep = [line for row, line in zip(rows, lines, strict=True) if row.get("iteration", -1) < iteration]
    dropped = len(lines) - len(keep) + int(torn)
    if dropped:
        write_text_atomic(path, "".join(line + "\n" for line in keep))
    return dropped


# --------------------------------------------------------------------------------------------------------
# an entry point's arguments across a resume (scripts/train.py's Args)


def plain_arguments(args: object) -> dict:
    """An entry point's arguments (a dataclass) as plain data for the run's record, without ``given``."""
    return {k: v for k, v in _plain(asdict(args)).items() if k != "given"}


def given_fields(args: object) -> set[str]:
    """The fields of ``args`` the user set: its ``given`` (the flags on the command line, as the entry point's
    parser records them), or where that is None (built in code) those that differ from their defaults."""
    given = getattr(args, "given", None)
    if given is not None:
        return set(given)
    return {f.name for f in fields(args) if f.default is not MISSING and getattr(args, f.name) != f.default}


def _restore(kind: str, value: object) -> object:
    """A recorded (JSON) value back in the type an argument field declares (a path, a tuple)."""
    if value is None:
        return None
    if "Path" in kind:
        return Path(value)
    if "tuple" in kind and isinstance(value, list):
        return tuple(value)
    return value


def resumed_arguments(
    args: object, recorded: dict | None, changeable: Iterable[str], fresh: Iterable[str] = ()
) -> tuple[object, dict[str, object], list[tuple[str, object, object]]]:
    """``args`` for resuming the run whose arguments ``recorded`` holds (:func:`plain_arguments`): every field the
    user did not set (:func:`given_fields`) takes the run's value, except those of ``fresh`` (this invocation's own:
    its time budget, its output folder); a field outside ``changeable`` that the user set to another value is a
    conflict. Returns the new arguments (their ``given`` set), the fields taken from the run where they differ from
    ``args``, and the conflicts ``(name, value, run's value)``: those to refuse. Before 2026-12-25's second
    session a changeable field left out took the entry point's default, so a resumed run's 3000 planned iterations
    became 1500 and its checkpoints every 25 every 50. Without a record (None: a run recorded before arguments
    were) ``args`` comes back unchanged."""
    given = given_fields(args)
    if recorded is None:
        return args, {}, []
    changeable = set(changeable)
    skip = set(fresh) | {"given"}
    values: dict[str, object] = {}
    kept: dict[str, object] = {}
    conflicts: list[tuple[str, object, object]] = []
    for f in fields(args):
        if f.name in skip or f.name not in recorded:
            continue
        mine, theirs = getattr(args, f.name), recorded[f.name]
        if _plain(mine) == _plain(theirs):
            continue
        if f.name in given:
            if f.name not in changeable:
                conflicts.append((f.name, mine, theirs))
        else:
            values[f.name] = _restore(str(f.type), theirs)
            kept[f.name] = theirs
    if hasattr(args, "given"):
        values["given"] = tuple(sorted(given))
    return replace(args, **values), kept, conflicts
