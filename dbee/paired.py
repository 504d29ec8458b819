"""Paired comparison of two evaluations of the same episodes (``scripts/evaluate.py --out`` folders): evaluations
with the same seed, world count and episode count draw the same robots and starts, so episodes pair by (world,
k-th episode of that world) and a change of energy can be judged on the pairs rather than on two noisy means."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def episodes(folder: Path) -> tuple[dict, dict]:
    """The summary and its episodes keyed by (world, k-th episode of that world)."""
    path = Path(folder) / "summary.json"
    if not path.is_file():
        raise FileNotFoundError(f"{folder}: no summary.json (give an evaluate.py --out folder)")
    summary = json.loads(path.read_text())
    keyed, seen = {}, {}
    for r in summary["episode_records"]:
        k = seen.get(r["world"], 0)
        seen[r["world"]] = k + 1
        keyed[(r["world"], k)] = r
    return summary, keyed


def both_succeeded(base: dict, other: dict) -> list:
    """The episode keys (world, k) that reached the goal in both evaluations."""
    return [k for k in base if k in other and base[k]["reason"] == "goal" and other[k]["reason"] == "goal"]


def paired_change(base: dict, other: dict, resamples: int = 4000, tail: int = 5) -> dict:
    """Paired relative change [-] of energy over episodes both succeeded in, its 95 % interval and counts.

    ``change`` is the mean of (E_other - E_base) / mean(E_base), the change of the mean energy per success. Also
    ``median``, the median of the per-pair changes (E_other - E_base) / E_base, and ``tail_share``, what the
    ``tail`` pairs with the largest increase add to ``change``, and ``tail_keys``, those pairs, costliest
    first. A mean carried by a few slow episodes shows as a median below the mean and a large tail share
    (docs/notebook/2026-12-24.md, 2026-12-24)."""
    keys = both_succeeded(base, other)
    if not keys:
        raise ValueError("no episode succeeded in both evaluations: were they run with the same seed and counts?")
    e0 = np.array([base[k]["energy_j"] for k in keys])
    e1 = np.array([other[k]["energy_j"] for k in keys])
    d = (e1 - e0) / e0.mean()
    rng = np.random.default_rng(0)
    means = [rng.choice(d, d.size).mean() for _ in range(resamples)]
    low, high = np.percentile(means, [2.5, 97.5])
    costliest = np.argsort(d)[::-1][:tail]
    return {"pairs": len(keys), "change": float(d.mean()), "ci95": (float(low), float(high)),
            "lower": int((d < 0).sum()), "median": float(np.median((e1 - e0) / e0)),
            "tail_share": float(d[costliest].sum() / d.size),
            "tail_keys": [keys[i] for i in costliest]}  # fmt: skip


def thrust_to_weight(record: dict) -> float:
    """The episode's robot's mean rotor thrust scale over its mass factor [-] (1: the nominal robot), from the
    ``robot`` an evaluation records per episode; NaN where it was not recorded."""
    robot = record.get("robot") or {}
    if "thrust_scale" not in robot or "mass_factor" not in robot:
        return float("nan")
    return float(np.mean(robot["thrust_scale"]) / robot["mass_factor"])


def change_by_quartile(base: dict, other: dict) -> list[dict]:
    """The paired change split by the quartiles of the robot's thrust-to-weight factor (:func:`thrust_to_weight`)
    over the pairs both succeeded in: per quartile its range [-], pair count, ``change`` [-] of the summed energy
    and ``median`` per-pair change [-]. Empty where the evaluations did not record the robots."""
    keys = both_succeeded(base, other)
    ratio = np.array([thrust_to_weight(base[k]) for k in keys])
    if not keys or not np.isfinite(ratio).all():
        return []
    e0 = np.array([base[k]["energy_j"] for k in keys])
    e1 = np.array([other[k]["energy_j"] for k in keys])
    edges = np.quantile(ratio, [0.0, 0.25, 0.5, 0.75, 1.0])
    which = np.clip(np.searchsorted(edges, ratio, side="right") - 1, 0, 3)
    rows = []
    for q in range(4):
        mine = which == q
        if not mine.any():
            continue
        rows.append({"low": float(edges[q]), "high": float(edges[q + 1]), "pairs": int(mine.sum()),
                     "change": float(e1[mine].sum() / e0[mine].sum() - 1.0),
                     "median": float(np.median(e1[mine] / e0[mine] - 1.0))})  # fmt: skip
    return rows


def failures(row: dict) -> int:
    """Episodes that did not reach the goal in one row of ``scripts/runs.py eval-checkpoints``'s table."""
    return round((1.0 - row["success_rate"]) * row["episodes"])


def select_validated(sweeps: list[list[dict]], slack: int = 0) -> tuple[dict | None, list[dict]]:
    """The kept policy a validation picks, from ``eval_checkpoints.py`` tables of the same runs on different
    episode sets (``sweeps``, each a list of rows with its ``base`` row): among the policies with at most the base's
    failures plus ``slack`` on every set, the lowest mean paired change of energy per success over the sets; a tie
    goes to the later iteration. Returns ``(choice or None, candidates)``, each candidate with its ``policy``,
    ``run``, ``iteration``, per-set ``changes`` and ``failures``, ``eligible`` and ``score`` (the mean change).

    A rule fixed before the held-out sets are seen, so that their verdict is not a selection on the test set
    (docs/notebook/2026-12-24.md, 2026-12-24: a pick by the refinement's own return did not carry over)."""
    if not sweeps:
        raise ValueError("no validation table given")
    tables = []
    for rows in sweeps:
        base = [r for r in rows if r["run"] == "base"]
        if len(base) != 1:
            raise ValueError("a validation table without its one base row: give eval_checkpoints.py's checkpoints.json")
        missing = [r for r in rows if r["run"] != "base" and ("policy" not in r or "episodes" not in r)]
        if missing:
            raise ValueError("a validation row without policy/episodes: rerun eval_checkpoints.py (since 2026-12-24)")
        tables.append((failures(base[0]), {(r["run"], r["iteration"]): r for r in rows if r["run"] != "base"}))
    keys = [k for k in tables[0][1] if all(k in t for _, t in tables[1:])]
    candidates = []
    for run, iteration in keys:
        rows = [t[(run, iteration)] for _, t in tables]
        fails = [failures(r) for r in rows]
        changes = [r["change"] for r in rows]
        ok = all(f <= bf + slack for f, (bf, _) in zip(fails, tables, strict=True)) and all(np.isfinite(changes))
        candidates.append({"policy": rows[0]["policy"], "run": run, "iteration": iteration, "changes": changes,
                           "failures": fails, "eligible": bool(ok), "score": float(np.mean(changes))})  # fmt: skip
    eligible = [c for c in candidates if c["eligible"]]
    choice = min(eligible, key=lambda c: (c["score"], -c["iteration"])) if eligible else None
    return choice, candidates
