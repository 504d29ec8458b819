"""``scripts/evaluate.py`` run as a process of its own, for the commands that evaluate a controller among other
work (``scripts/main.py``, ``scripts/sysid_loop.py``, ``runs.py eval-checkpoints``, the algorithm comparison):
a script imports no other script, and evaluate.py is the one place an evaluation's summary is assembled.

A process costs its imports and its first evaluation's set-up each time (on 2 CPU cores a fresh 8-world
evaluation of the decoupled controller took 22 s wall in all, 2026-12-25; compare.py measured 10.4 s of imports
and 9.5 s of first evaluation against 2.1 s for a second evaluation in one process, 2026-12-21)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def evaluate_script() -> Path:
    """``scripts/evaluate.py`` of this tree: beside the package, or under the working directory (the GPU machine's
    layout, tools/gpu/gpu_env.sh, copies the package elsewhere)."""
    for root in (Path(__file__).resolve().parents[1], Path.cwd()):
        if (root / "scripts" / "evaluate.py").is_file():
            return root / "scripts" / "evaluate.py"
    raise FileNotFoundError("scripts/evaluate.py: not found beside the dbee package nor under the working directory")


def evaluate_argv(settings: dict) -> list[str]:
    """evaluate.py's flags for ``settings`` (its field names: ``episode_length`` is ``--episode-length``); a None
    value is left out (evaluate.py's default), True gives the bare flag, False none."""
    argv = []
    for name, value in settings.items():
        flag = f"--{name.replace('_', '-')}"
        if value is None or value is False:
            continue
        argv += [flag] if value is True else [flag, str(value)]
    return argv


def start_evaluate(settings: dict, **popen) -> subprocess.Popen:
    """evaluate.py on ``settings`` (``out`` among them), started in a process of its own; ``popen``:
    subprocess.Popen's keywords (e.g. ``stdout``)."""
    return subprocess.Popen([sys.executable, str(evaluate_script()), *evaluate_argv(settings)], **popen)


def run_evaluate(settings: dict, **popen) -> int:
    """:func:`start_evaluate`, waited for: its exit status."""
    return start_evaluate(settings, **popen).wait()
