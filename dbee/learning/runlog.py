"""Reading a training run's ``log.jsonl``: the reward terms per control step, the figure that says what a
policy pays each step to stay alive (e.g. SPEC's tilt term) against what it earns; and which of the run's
kept policies (``checkpoints/policy_N.pt``) scored best, since a run's last policy can be worse than an
earlier one (docs/notebook/2026-12-24.md, "A PPO hybrid run that learned to loiter")."""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

from dbee.learning.resume import read_rows


def read_log(run: Path) -> list[dict]:
    """The rows of ``run/log.jsonl`` (one per iteration); a clear error for a missing file or a damaged line.
    A torn last line (a run killed mid-write) is left out, with a note on stderr: the rows before it stand."""
    path = Path(run) / "log.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no training log; give a run directory that scripts/train.py wrote")
    rows, _, torn = read_rows(path)
    if torn:
        print(f"{path}: its last line is torn (the run was interrupted mid-write); read without it", file=sys.stderr)
    return rows


def per_step_terms(rows: list[dict], control_dt: float, last: int = 50) -> dict[str, float]:
    """Each weighted reward term per control step [-] over the last ``last`` rows with finished episodes.

    A row holds the mean per-episode sum of each term (``reward/<term>``) and the mean episode length
    (``episode/length_s``) over the episodes that ended in its iteration; the per-step figure is the ratio
    of their means over the rows, ``mean(reward/term) / (mean(length_s) / control_dt)``. ``steps`` is that
    mean length in control steps, ``total`` the sum of the dense terms (terminal excluded) per step. The
    terms are those the last row names (``dbee.tasks.stair.TERM_NAMES``)."""
    if control_dt <= 0 or last < 1:
        raise ValueError(f"control_dt {control_dt} s and last {last}: both must be positive")
    finished = [r for r in rows if r.get("episode/length_s")]
    if not finished:
        raise ValueError("no row of the log has finished episodes (episode/length_s); train longer")
    window = finished[-last:]
    steps = sum(r["episode/length_s"] for r in window) / len(window) / control_dt
    names = [key.removeprefix("reward/") for key in window[-1] if key.startswith("reward/")]
    out = {"rows": float(len(window)), "steps": steps}
    for name in names:
        out[name] = sum(r.get(f"reward/{name}", 0.0) for r in window) / len(window) / steps
    out["total"] = sum(out[name] for name in names if name != "terminal")
    return out


def kept_policies(run: Path) -> dict[int, Path]:
    """A run's kept policies ``run/checkpoints/policy_N.pt`` by iteration N, in order; a clear error for none."""
    folder = Path(run) / "checkpoints"
    kept = {int(m.group(1)): p for p in folder.glob("policy_*.pt") if (m := re.fullmatch(r"policy_(\d+)\.pt", p.name))}
    if not kept:
        raise FileNotFoundError(f"{folder}: no kept policies (policy_N.pt); runs of dbee since 2026-12-21 keep them")
    return dict(sorted(kept.items()))


def window_mean(rows: list[dict], key: str, iteration: int, window: int) -> float:
    """Mean of ``key`` over the log rows of iterations ``iteration - window`` to ``iteration - 1`` with a finite
    value: the iterations that trained the policy kept at ``iteration``. NaN where none has one."""
    values = [r[key] for r in rows if iteration - window <= r.get("iteration", -1) < iteration
              and isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]  # fmt: skip
    return sum(values) / len(values) if values else math.nan


def best_checkpoint(
    run: Path, rows: list[dict], metric: str = "episode/success_rate", window: int = 10
) -> tuple[Path, int, float]:
    """The kept policy ``run/checkpoints/policy_N.pt`` whose ``window`` log rows before it (iterations
    N - window ... N - 1, the ones that trained it) have the highest mean ``metric``; ``(path, N, score)``.
    Rows without a finite value of it (no episode ended in that iteration) are skipped; a tie goes to the later
    checkpoint (more training at the same score)."""
    if window < 1:
        raise ValueError(f"window {window}: give at least 1 iteration")
    kept = kept_policies(run)
    if not any(isinstance(r.get(metric), (int, float)) and math.isfinite(r[metric]) for r in rows):
        names = sorted({k for r in rows for k in r})
        raise ValueError(f"no row of the log has {metric!r}; choose one of {names}")
    best = None
    for n, path in kept.items():
        score = window_mean(rows, metric, n, window)
        if math.isfinite(score) and (best is None or score >= best[2]):
            best = (path, n, score)
    if best is None:
        raise ValueError(f"none of the {len(kept)} kept policies has {metric!r} in the {window} rows before it")
    return best


def success_drop(rows: list[dict], window: int = 25, drop: float = 0.2) -> str | None:
    """A warning when the last ``window`` rows' mean ``episode/success_rate`` lies more than ``drop`` below the
    best mean of any ``window`` consecutive rows before them, else None. Rows without a finite success (no
    episode ended) are left out. A refinement can peak on its own model and then collapse past it
    (docs/notebook/2026-12-24.md, 2026-12-23); the policy it writes is the last one."""
    if window < 1 or not 0.0 < drop < 1.0:
        raise ValueError(f"window {window}, drop {drop}: give window >= 1 and 0 < drop < 1")
    found = [(r.get("iteration", i), r["episode/success_rate"]) for i, r in enumerate(rows)
             if math.isfinite(r.get("episode/success_rate", math.nan))]  # fmt: skip
    if len(found) < 2 * window:
        return None
    means = [sum(s for _, s in found[i : i + window]) / window for i in range(len(found) - window + 1)]
    last = means[-1]
    best_at = max(range(len(means) - window), key=means.__getitem__, default=None)
    if best_at is None or means[best_at] - last <= drop:
        return None
    first, final = found[best_at][0], found[best_at + window - 1][0]
    return (
        f"training-time success fell from {means[best_at]:.2f} (iterations {first}-{final}) to {last:.2f} over "
        f"the last {window}; the written policy is the last: pick a kept one with scripts/runs.py pick-checkpoint"
    )
