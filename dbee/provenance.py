"""Where a result came from: the commit, the device, the package versions; shared by scripts and reports."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path

import warp as wp

REPO = Path(__file__).resolve().parents[1]


def git_commit() -> str:
    """Short commit of the working tree, with ``-dirty`` appended where tracked files differ from it (the result
    came from code no commit holds); ``$DBEE_COMMIT`` where the tree has no .git (the GPU machine's copy)."""
    if os.environ.get("DBEE_COMMIT"):
        return os.environ["DBEE_COMMIT"]
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=REPO)
        commit = out.stdout.strip()
        if not commit:
            return "unknown"
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                text=True, cwd=REPO)  # fmt: skip
        return commit + ("-dirty" if status.stdout.strip() else "")
    except OSError:
        return "unknown"


def device_name(device) -> str:
    """The card's name (e.g. ``NVIDIA H100 80GB HBM3``) or ``CPU (<n> cores)``."""
    device = wp.get_device(device)
    return device.name if device.is_cuda else f"CPU ({os.cpu_count()} cores, {platform.machine()})"


def gpu_memory_mib(device) -> float | None:
    """GPU memory [MiB] held from Warp's pool now; None on the CPU. Warp cannot reset its high-water mark,
    so callers report what a case holds (after minus before), not a peak."""
    device = wp.get_device(device)
    if not (device.is_cuda and wp.is_mempool_enabled(device)):
        return None
    return wp.get_mempool_used_mem_current(device) / 2**20


def record(device) -> dict:
    """Date, commit, device and versions, for the head of every results file."""
    import torch

    return {
        "date": datetime.date.today().isoformat(),
        "commit": git_commit(),
        "device": device_name(device),
        "warp": wp.__version__,
        "torch": torch.__version__,
    }
