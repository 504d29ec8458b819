"""The actuation-mode ablation (the paper's Fig. sim_result): success rate and energy per episode over training
for hybrid, wheels-only and propellers-only PPO runs, with the evaluated decoupled baseline beside them.

    python scripts/runs.py plot-ablation --runs runs/ppo_hybrid runs/ppo_propellers_only runs/ppo_wheels_only \\
        --baseline runs/eval/decouple1_pyramid/summary.json --out docs/ablation.png

Each run directory holds ``log.jsonl`` (scripts/train.py); its mode is read from ``config.json``. Writes the
PNG and, beside it, ``ablation.json`` (per mode: final training-time success and energy, averaged over the
last ``--tail`` iterations, and the energy ratio to hybrid).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbee.atomic import replaced_atomically, write_text_atomic
from dbee.runs import prog

PROG = prog(__name__)

COLORS = {"hybrid": "tab:green", "propellers_only": "tab:red", "wheels_only": "tab:blue"}


@dataclass(frozen=True)
class Args:
    runs: tuple[Path, ...]
    out: Path
    baseline: Path | None = None  # an evaluate.py summary.json of the decoupled controller
    tail: int = 20  # [iterations] averaged for the final figures


def load_run(run: Path) -> tuple[str, list[dict]]:
    """The run's actuation mode and its log rows; a clear error if either file is missing."""
    config, log = run / "config.json", run / "log.jsonl"
    for path in (config, log):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: missing; give directories written by scripts/train.py")
    mode = json.loads(config.read_text())["config"]["task"]["actuation"]
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    return mode, rows


def series(rows: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    pts = [(r["env_steps"], r[key]) for r in rows if r.get(key) is not None and np.isfinite(r[key])]
    if not pts:
        return np.zeros(0), np.zeros(0)
    steps, values = zip(*pts, strict=True)
    return np.asarray(steps), np.asarray(values)


def summarize(runs: dict[str, list[dict]], tail: int) -> dict:
    out = {}
    for mode, rows in runs.items():
        last = rows[-tail:]
        success = [r["episode/success_rate"] for r in last if r.get("episode/success_rate") is not None]
        energy = [r["episode/energy_j"] for r in last if r.get("episode/energy_j") is not None]
        out[mode] = {"iterations": len(rows), "env_steps": rows[-1]["env_steps"] if rows else 0,
                     "wall_s": rows[-1]["wall_s"] if rows else 0.0,
                     "success_rate": float(np.mean(success)) if success else None,
                     "energy_j": float(np.mean(energy)) if energy else None}  # fmt: skip
    hybrid = out.get("hybrid", {}).get("energy_j")
    for stats in out.values():
        stats["energy_ratio_to_hybrid"] = stats["energy_j"] / hybrid if hybrid and stats["energy_j"] else None
    return out


def main(args: Args) -> int:
    try:
        runs = dict(load_run(Path(r)) for r in args.runs)
    except (FileNotFoundError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    baseline = json.loads(Path(args.baseline).read_text()) if args.baseline else None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_s, ax_e) = plt.subplots(1, 2, figsize=(11, 4))
    for mode, rows in runs.items():
        for ax, key in ((ax_s, "episode/success_rate"), (ax_e, "episode/energy_j")):
            x, y = series(rows, key)
            ax.plot(x / 1e6, y, color=COLORS.get(mode), label=mode)
    if baseline:
        ax_s.axhline(baseline["success_rate"], color="k", ls="--", label="decoupled (evaluated)")
        if baseline.get("energy_j_mean") is not None:
            ax_e.axhline(baseline["energy_j_mean"], color="k", ls="--", label="decoupled (evaluated)")
    ax_s.set(xlabel="environment steps [M]", ylabel="success rate (training episodes)", ylim=(-0.02, 1.02))
    ax_e.set(xlabel="environment steps [M]", ylabel="electrical energy per episode [J]")
    ax_s.legend()
    fig.suptitle("Actuation ablation on the inverted pyramid (PPO)")
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with replaced_atomically(out) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    table = {"runs": [str(r) for r in args.runs], "tail_iterations": args.tail, "modes": summarize(runs, args.tail),
             "baseline": None if baseline is None else {k: baseline.get(k) for k in
                                                        ("success_rate", "energy_j_mean", "episodes")}}  # fmt: skip
    write_text_atomic(out.with_name("ablation.json"), json.dumps(table, indent=2))
    for mode, stats in table["modes"].items():
        ratio = stats["energy_ratio_to_hybrid"]
        print(f"{mode:16s} success {stats['success_rate']} energy {stats['energy_j']} ratio {ratio}")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args(runs=(), out=Path())
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=Path, nargs="+", required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--baseline", type=Path, default=d.baseline)
    p.add_argument("--tail", type=int, default=d.tail)
    a = vars(p.parse_args(argv))
    a["runs"] = tuple(a["runs"])
    return Args(**a)
