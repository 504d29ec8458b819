"""The main job: train a PPO policy on the stair task, evaluate it beside the decoupled baseline, write a report.

    python scripts/main.py                                   # CPU default: minutes, a small run (see below)
    python scripts/main.py --device cuda --worlds 4096 --iterations 400 --eval-worlds 256 --eval-episodes 1024

The embedded default is sized for a laptop CPU: 64 worlds and 15 PPO iterations (about 23 k environment
steps, a few minutes). That is far too little to learn the task; the report says so with its numbers. The
GPU command is the full-size run. On the paper's robot (the shipped asset since 2026-12-25) an H100 run of
426 iterations (41.9 M environment steps, 758 s) reached 0.48 training success and 0.40 in the pyramid
evaluation (docs/results.md, "Actuation ablation"); the 5-inch robot's runs reached 100 % in 429 s
(docs/notebook/2026-12-24.md).

Writes ``OUT/report.md``, ``OUT/training.png``, ``OUT/train/`` (the run: config, log, checkpoint, policy)
and ``OUT/eval_<controller>/summary.{json,png}``.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import warp as wp
from dbee.tasks import train

from dbee.atomic import replaced_atomically, write_text_atomic
from dbee.evaluate_process import start_evaluate

REPO = Path(__file__).resolve().parents[1]
# The H100-trained hybrid policy of the paper's robot kept in the repository (docs/results.md, "Actuation ablation"):
# evaluated beside this run's policy and the baseline, so the report shows what a full-size training reaches.
KEPT_POLICY = REPO / "docs" / "policies" / "h100_2026-12-25" / "ppo_hybrid_00300.pt"


@dataclass(frozen=True)
class Args:
    device: str = "cpu"
    worlds: int = 64
    iterations: int = 15
    eval_worlds: int = 8
    eval_episodes: int = 8
    eval_terrain: str = "single_stair"
    eval_episode_length: float = 6.0  # [s] short on the CPU; the task trains with 20 s
    seed: int = 0
    out: Path = Path("runs/main")


def plot_training(log_path: Path, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in log_path.read_text().splitlines()]
    steps = [r["env_steps"] for r in rows]
    panels = [("mean return", "mean_return"), ("success rate", "episode/success_rate"),
              ("energy per episode [J]", "episode/energy_j"), ("terrain level", "curriculum/level_mean")]  # fmt: skip
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3))
    for ax, (label, key) in zip(axes, panels, strict=True):
        ax.plot(steps, [r.get(key, float("nan")) for r in rows], lw=1.2)
        ax.set_xlabel("environment steps")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    with replaced_atomically(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def main(args: Args) -> int:
    out = Path(args.out)
    run = out / "train"
    code = train.main(train.parse(["--device", args.device, "--worlds", str(args.worlds), "--iterations",
                                   str(args.iterations), "--seed", str(args.seed), "--out", str(run)]))  # fmt: skip
    if code != 0:
        return code
    plot_training(run / "log.jsonl", out / "training.png")
    results = {}
    # (output folder, report label, controller)
    controllers = (("policy", "policy (this run)", str(run / "policy.pt")),
                   ("kept", "kept H100 policy", str(KEPT_POLICY)), ("decoupled", "decoupled", "decoupled"))  # fmt: skip
    # scripts/evaluate.py, a process each (a script imports no other script), the three at once: a process pays its
    # imports and set-up, which in one process the second evaluation did not (dbee.evaluate_process)
    started = {}
    for key, name, controller in controllers:
        settings = {"controller": controller, "terrain": args.eval_terrain, "worlds": args.eval_worlds,
                    "episodes": args.eval_episodes, "device": args.device, "seed": args.seed,
                    "episode_length": args.eval_episode_length, "out": out / f"eval_{key}", "quiet": True}  # fmt: skip
        started[name] = (start_evaluate(settings), out / f"eval_{key}")
    codes = {name: process.wait() for name, (process, _) in started.items()}
    if any(codes.values()):
        return next(code for code in codes.values() if code)
    for name, (_, eval_out) in started.items():
        results[name] = json.loads((eval_out / "summary.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    last = summary["last"]
    lines = [
        "# dbee main job: PPO on the stair task",
        "",
        f"{summary['date']}, {summary['device']}, commit {summary['commit']}.",
        "",
        f"Training: {summary['iterations_done']} PPO iterations, {summary['env_steps']} environment steps, "
        f"{summary['wall_s']:.0f} s, {args.worlds} worlds on the pyramid grid (curricula on). Last iteration: "
        f"mean return {last.get('mean_return', float('nan')):.2f}, training-time success "
        f"{last.get('episode/success_rate', float('nan')):.3f}.",
        "",
        "![training](training.png)",
        "",
        f"Evaluation on `{args.eval_terrain}` ({args.eval_episodes} episodes, {args.eval_worlds} worlds, "
        f"{args.eval_episode_length:g} s timeout):",
        "",
        "| controller | success | energy [J] | power [W] | failures |",
        "|---|---|---|---|---|",
    ]
    for name, r in results.items():
        failures = ", ".join(f"{k} {v}" for k, v in r["failures"].items() if v)
        lines.append(f"| {name} | {r['success_rate']:.2f} | {r['energy_j_mean'] or float('nan'):.1f} | "
                     f"{r['power_w_mean'] or float('nan'):.1f} | {failures or '-'} |")  # fmt: skip
    lines += [
        "",
        f"The kept H100 policy is `{KEPT_POLICY.relative_to(REPO)}`: 758 s of PPO on one H100 (docs/results.md).",
        "",
        "A CPU run of this size learns little: on the paper's robot an H100 run (docs/results.md) reached 0.48 "
        "training-time success after 300 iterations (30 M environment steps) and was still rising. For the full "
        "result run "
        "`python scripts/main.py --device cuda --worlds 4096 --iterations 400 --eval-worlds 256 "
        "--eval-episodes 1024`.",
    ]
    write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
    print(f"report: {out / 'report.md'}")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name, value in vars(d).items():
        kind = type(value) if not isinstance(value, Path) else Path
        p.add_argument(f"--{name.replace('_', '-')}", type=kind, default=value)
    return Args(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
