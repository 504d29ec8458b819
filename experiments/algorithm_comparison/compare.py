"""Compare PPO, SHAC and gradient-assisted refinement on the same task and budget.

    python experiments/algorithm_comparison/compare.py --algos ppo shac refine --seeds 3 --device cuda \\
        --init runs/ppo_hybrid/policy.pt \\
        --budget 120 --out runs/compare

Every (algorithm, seed) trains with ``scripts/train.py`` (a subprocess) for ``--budget`` seconds of wall time on the
same terrain (default: the single 0.10 m stair, goal 2 m), then its final policy is evaluated by
``scripts/evaluate.py`` (a process each) on the MuJoCo stair task (the task PPO trains on; ±20 %
randomisation; the same evaluation seed for all). ``refine`` starts from ``--init`` (a converged PPO policy), which
is evaluated too (row ``init``). Writes OUT/compare.json (every run's config, training summary and evaluation; means
and standard deviations per algorithm; the commands) and OUT/compare.png (training-time success, energy and return
against wall time and env steps, each algorithm's own training statistics: PPO's on the MuJoCo task, SHAC's and
refinement's on the differentiable task). Runs whose ``summary.json`` exists are reused, so a comparison that
outlasts one session continues where it stopped; a run folder without one (interrupted) is renamed
``NAME.interrupted-K`` and trained again.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dbee.atomic import replaced_atomically, write_text_atomic
from dbee.evaluate_process import evaluate_argv, evaluate_script, run_evaluate
from dbee.learning.resume import read_rows

ALGOS = ("ppo", "shac", "refine")
SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


@dataclass(frozen=True)
class Args:
    algos: tuple[str, ...] = ALGOS
    seeds: int = 3
    device: str = "cuda"
    out: Path = Path("runs/compare")
    init: Path | None = None  # refine's starting policy (TorchScript); required with refine
    budget: float = 120.0  # [s] wall time per training run
    terrain: str = "single_stair"
    ppo_worlds: int = 4096
    diff_worlds: int = 256  # SHAC/refine worlds (the differentiable task is launch-bound, memory grows with them)
    horizon: int = 8  # [control steps] SHAC/refine window
    eval_worlds: int = 64
    eval_episodes: int = 128
    eval_seed: int = 100
    eval_episode_length: float = 6.0  # [s] the trained hybrid policy reaches the goal in ~1 s; a failure times out
    # per-algorithm extra train.py flags, e.g. {"refine": ["--energy-weight", "0.5"]}
    extra: dict = field(default_factory=dict)


def _run(cmd: list[str], log: Path) -> int:
    print("$ " + shlex.join(cmd), flush=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as f:
        f.write("$ " + shlex.join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    return proc.returncode


def train_command(args: Args, algo: str, seed: int, out: Path) -> list[str]:
    worlds = args.ppo_worlds if algo == "ppo" else args.diff_worlds
    cmd = [sys.executable, str(SCRIPTS / "train.py"), "--algo", algo, "--device", args.device, "--terrain",
           args.terrain, "--worlds", str(worlds), "--iterations", "100000", "--time-budget", str(args.budget),
           "--seed", str(seed), "--out", str(out), "--checkpoint-every", "25"]  # fmt: skip
    if algo != "ppo":
        cmd += ["--horizon", str(args.horizon)]
    if algo == "refine":
        cmd += ["--init", str(args.init)]
    return cmd + list(args.extra.get(algo, []))


def eval_settings(args: Args, policy: Path, out: Path) -> dict:
    """scripts/evaluate.py's settings for one policy."""
    return {"controller": policy, "terrain": args.terrain, "worlds": args.eval_worlds, "episodes": args.eval_episodes,
            "device": args.device, "seed": args.eval_seed, "episode_length": args.eval_episode_length, "out": out,
            "quiet": True}  # fmt: skip


def evaluate_policy(args: Args, policy: Path, out: Path, log: Path) -> dict | None:
    """scripts/evaluate.py on ``policy`` in a process of its own (its output appended to ``log``).

    Until 2026-12-25 it ran in this process, importing the script: a process pays the imports (10.4 s) and the first
    evaluation (9.5 s) for every policy, where a second evaluation in one process took 2.1 s (2026-12-21, CPU); a
    script imports no other script now (dbee.evaluate_process). Training stays in subprocesses."""
    summary = out / "summary.json"
    if not summary.is_file():
        settings = eval_settings(args, policy, out)
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("a") as f:
            f.write("$ " + shlex.join([sys.executable, str(evaluate_script()), *evaluate_argv(settings)]) + "\n")
            f.flush()
            code = run_evaluate(settings, stdout=f, stderr=subprocess.STDOUT)
        if not summary.is_file():
            print(f"evaluation of {policy} ended ({code}) without a summary; see {log}", flush=True)
            return None
    data = json.loads(summary.read_text())
    keep = ("episodes", "success_rate", "energy_j_mean", "success_energy_j_mean", "power_w_mean",
            "time_to_goal_s_mean", "failures")  # fmt: skip
    return {k: data.get(k) for k in keep}


def set_aside(run: Path) -> Path | None:
    """Rename a run that stopped before its summary (a call's time limit, a crash) to ``NAME.interrupted-K``, so
    its retraining starts clean instead of appending to its log; returns the new path (None: nothing there)."""
    if not run.exists():
        return None
    k = 0
    while (target := run.with_name(f"{run.name}.interrupted-{k}")).exists():
        k += 1
    run.rename(target)
    print(f"{run} has no summary.json (interrupted): kept as {target.name}, training again", flush=True)
    return target


def read_log(path: Path) -> list[dict]:
    """A run's log rows; none where it has no log, a torn last line (an interrupted write) left out."""
    if not path.is_file():
        return []
    return read_rows(path)[0]


def aggregate(rows: list[dict]) -> dict:
    """Mean and standard deviation per algorithm of the evaluation and training figures."""
    out: dict = {}
    for algo in sorted({r["algo"] for r in rows}):
        mine = [r for r in rows if r["algo"] == algo and r.get("evaluation")]
        stats = {}
        for key in ("success_rate", "success_energy_j_mean", "energy_j_mean"):
            values = [r["evaluation"][key] for r in mine if r["evaluation"].get(key) is not None]
            stats[key] = {"mean": float(np.mean(values)) if values else None,
                          "std": float(np.std(values)) if values else None, "n": len(values)}  # fmt: skip
        for key in ("wall_s", "env_steps"):
            values = [r["training"][key] for r in mine if r.get("training")]
            stats[key] = float(np.mean(values)) if values else None
        out[algo] = stats
    return out


def plot(runs: dict[str, list[list[dict]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [("episode/success_rate", "success (training episodes)"), ("episode/energy_j", "energy / episode [J]"),
               (None, "return (PPO: task, SHAC/refine: window surrogate)")]  # fmt: skip
    colors = {"ppo": "tab:blue", "shac": "tab:red", "refine": "tab:green"}
    fig, axes = plt.subplots(3, 2, figsize=(11, 10), sharex="col")
    for algo, logs in runs.items():
        for k, log in enumerate(logs):
            for row_i, (key, _) in enumerate(metrics):
                name = key or ("mean_return" if algo == "ppo" else "window_return")
                pts = [(r["wall_s"], r["env_steps"], r[name]) for r in log if r.get(name) is not None
                       and math.isfinite(r[name])]  # fmt: skip
                if not pts:
                    continue
                wall, steps, value = map(np.asarray, zip(*pts, strict=True))
                label = algo if k == 0 else None
                axes[row_i, 0].plot(wall, value, color=colors.get(algo), alpha=0.7, label=label)
                axes[row_i, 1].plot(steps, value, color=colors.get(algo), alpha=0.7, label=label)
    for row_i, (_, title) in enumerate(metrics):
        axes[row_i, 0].set_ylabel(title)
    axes[-1, 0].set_xlabel("wall time [s]")
    axes[-1, 1].set_xlabel("environment steps")
    for ax in axes[:, 0]:
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
    fig.suptitle("PPO vs SHAC vs refinement (one line per seed)")
    fig.tight_layout()
    with replaced_atomically(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main(args: Args) -> int:
    bad = [a for a in args.algos if a not in ALGOS]
    if bad:
        print(f"error: --algos {bad}: choose from {ALGOS}", file=sys.stderr)
        return 2
    if "refine" in args.algos and (args.init is None or not Path(args.init).is_file()):
        print("error: --algos refine needs --init POLICY.pt, a trained TorchScript policy (e.g. PPO's)",
              file=sys.stderr)  # fmt: skip
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "compare.log"
    rows, curves = [], {}
    init_eval = None
    if args.init is not None:
        init_eval = evaluate_policy(args, Path(args.init), out / "init_eval", log)
    for algo in args.algos:
        curves[algo] = []
        for seed in range(args.seeds):
            run = out / f"{algo}_seed{seed}"
            cmd = train_command(args, algo, seed, run)
            if not (run / "summary.json").is_file():
                set_aside(run)
                code = _run(cmd, log)
                if code != 0:
                    print(f"{algo} seed {seed}: training exited {code}; see {log}", flush=True)
            row = {"algo": algo, "seed": seed, "command": shlex.join(cmd)}
            if (run / "summary.json").is_file():
                s = json.loads((run / "summary.json").read_text())
                row["training"] = {k: s.get(k) for k in ("status", "iterations_done", "env_steps", "wall_s")}
                row["config"] = s.get("config")
                row["evaluation"] = evaluate_policy(args, run / "policy.pt", run / "eval", log)
            curves[algo].append(read_log(run / "log.jsonl"))
            rows.append(row)
            print(f"{algo} seed {seed}: {row.get('training')} -> {row.get('evaluation')}", flush=True)
    result = {"args": {**asdict(args), "out": str(out), "init": None if args.init is None else str(args.init)},
              "init_evaluation": init_eval, "runs": rows, "summary": aggregate(rows)}  # fmt: skip
    write_text_atomic(out / "compare.json", json.dumps(result, indent=2, default=str))
    try:
        plot(curves, out / "compare.png")
    except ImportError as error:  # a bare GPU machine may lack matplotlib: plot later with --algos reused
        print(f"no figure ({error}); rerun compare.py with the same --out where matplotlib is installed")
    for algo, stats in result["summary"].items():
        print(f"{algo:7s} success {stats['success_rate']} energy/success {stats['success_energy_j_mean']}")
    if init_eval:
        print(f"init    success {init_eval['success_rate']} energy/success {init_eval['success_energy_j_mean']}")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", nargs="+", default=list(d.algos))
    p.add_argument("--seeds", type=int, default=d.seeds)
    p.add_argument("--device", default=d.device)
    p.add_argument("--out", type=Path, default=d.out)
    p.add_argument("--init", type=Path, default=d.init)
    p.add_argument("--budget", type=float, default=d.budget, help="[s] wall time per training run")
    p.add_argument("--terrain", default=d.terrain, choices=["single_stair", "gap8", "flat"])
    p.add_argument("--ppo-worlds", type=int, default=d.ppo_worlds)
    p.add_argument("--diff-worlds", type=int, default=d.diff_worlds)
    p.add_argument("--horizon", type=int, default=d.horizon)
    p.add_argument("--eval-worlds", type=int, default=d.eval_worlds)
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    p.add_argument("--eval-seed", type=int, default=d.eval_seed)
    p.add_argument("--eval-episode-length", type=float, default=d.eval_episode_length, help="[s]")
    p.add_argument("--extra", type=json.loads, default={}, help='JSON: {"refine": ["--energy-weight", "0.5"]}')
    a = vars(p.parse_args(argv))
    a["algos"] = tuple(a["algos"])
    return Args(**a)


if __name__ == "__main__":
    sys.exit(main(parse()))
