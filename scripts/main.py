"""The main job: the kept GPU-trained policy beside the decoupled baseline on two terrains, a short rendered clip, a
short warm-start training on the CPU, and a report (``OUT/report.md``), the page a newcomer reads first.

    python scripts/main.py                                   # CPU default: under 5 minutes on 2 cores
    python scripts/main.py --device cuda --worlds 4096 --iterations 400 --critic-warmup 10 --eval-worlds 256 \\
        --eval-episodes 1024 --eval-episode-length 20

What it does, in order (progress lines ``[main]`` as it goes):

1. evaluates the kept H100-trained hybrid policy of the paper's robot (``KEPT_POLICY``) and the decoupled baseline
   on the single stair and on one pyramid level (``--pyramid-level``), each evaluation ``scripts/evaluate.py`` in a
   process of its own (dbee.evaluate_process: a script imports no other script), and renders a short clip of the
   kept policy with ``scripts/render_clip.py`` (a process too), all started at once;
2. meanwhile trains a PPO warm start from the kept policy (``train.py --init``: the critic learns alone for
   ``--critic-warmup`` iterations, then the actor too) on ``--train-terrain`` (the pyramid curriculum by default);
3. evaluates the warm-started policy on the same two evaluation sets (same seed: the same terrains and robots),
   so the report compares before (the kept policy) and after (the warm start) on paired episodes;
4. writes ``OUT/report.md`` with a table, ``OUT/training.png`` and ``OUT/clip.gif``.

The CPU default is small (64 training worlds on the pyramid, 8 PPO iterations, 8 evaluation episodes of
6 s): it shows the pieces working and how a warm start moves, not the full result; the GPU command above is the
full-size job (docs/results.md: 758 s of PPO on an H100 reached 0.40 success on the pyramid).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import warp as wp
from dbee.tasks import train

from dbee.atomic import replaced_atomically, write_text_atomic
from dbee.evaluate_process import start_evaluate

REPO = Path(__file__).resolve().parents[1]
# The H100-trained hybrid policy of the paper's robot kept in the repository (docs/policies/manifest.md,
# docs/results.md, "Actuation ablation"): 758 s of PPO on one H100, trained without sensing noise under MuJoCo's
# friction; evaluated here under the task's defaults (the paper's friction product, sensing noise).
KEPT_POLICY = REPO / "docs" / "policies" / "h100_2026-12-25" / "ppo_hybrid_00300.pt"
RENDER_CLIP = REPO / "scripts" / "render_clip.py"
# the kept policy's own training (docs/policies/manifest.md: ppo_gpu, 758 s on an H100 in two legs), from scratch
GPU_TRAINING = "python scripts/train.py --recipe ppo_gpu --time-budget 760 --out runs/ppo_hybrid"
GPU_COMMAND = (
    "python scripts/main.py --device cuda --worlds 4096 --iterations 400 --critic-warmup 10 --eval-worlds 256 "
    "--eval-episodes 1024 --eval-episode-length 20"
)


@dataclass(frozen=True)
class Args:
    device: str = "cpu"
    worlds: int = 64  # training worlds
    iterations: int = 8  # PPO iterations of the warm start, the critic's warm-up among them
    # the pyramid curriculum, the kept policy's own; single_stair steps 2-3x faster on the CPU, but its 16-iteration
    # warm start fell from 0.50 to 0.19 mean evaluation success where the pyramid's 8 fell by one episode (2026-12-25)
    train_terrain: str = "pyramid"
    critic_warmup: int = 4  # [iterations] the critic alone, the actor frozen
    eval_worlds: int = 8
    eval_episodes: int = 8
    eval_episode_length: float = 6.0  # [s] short on the CPU; the task trains with 20 s
    pyramid_level: int = 1  # the pyramid level evaluated (0-7: 1.2 to 12.9 cm steps; 1: 2.8 cm)
    clip_steps: int = 200  # [control steps] of the rendered clip (50 Hz)
    seed: int = 0
    out: Path = Path("runs/main")


def say(message: str, started: float) -> None:
    print(f"[main {time.monotonic() - started:5.0f} s] {message}", flush=True)


def plot_training(log_path: Path, path: Path, critic_warmup: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in log_path.read_text().splitlines()]
    its = [r["iteration"] for r in rows]
    panels = [("mean return", "mean_return"), ("training success rate", "episode/success_rate"),
              ("energy [J]", "episode/energy_j"), ("curriculum level", "curriculum/level_mean")]  # fmt: skip
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3))
    for ax, (label, key) in zip(axes, panels, strict=True):
        ax.plot(its, [r.get(key, float("nan")) for r in rows], "o-", lw=1.2, ms=3)
        ax.axvline(critic_warmup - 0.5, color="grey", ls="--", lw=0.8)
        ax.set_xlabel("PPO iteration (dashed: actor starts)")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    fig.suptitle("warm start from the kept H100 policy (CPU)", fontsize=10)
    fig.tight_layout()
    with replaced_atomically(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def start_clip(args: Args, path: Path) -> subprocess.Popen:
    """scripts/render_clip.py in a process of its own: the kept policy on the single stair."""
    argv = [str(KEPT_POLICY), "--terrain", "single_stair", "--max-steps", str(args.clip_steps),
            "--device", args.device, "--seed", str(args.seed), "--out", str(path), "--title",
            "kept H100 policy on the single stair (10 cm), half speed"]  # fmt: skip
    return subprocess.Popen([sys.executable, str(RENDER_CLIP), *argv], stdout=subprocess.DEVNULL)


def start_evaluations(args: Args, out: Path, controllers: dict[str, str]) -> dict:
    """evaluate.py for each controller on each terrain, all at once: {(key, terrain): (process, folder)}."""
    terrains = {"single_stair": {}, "pyramid": {"level": args.pyramid_level}}
    started = {}
    for key, controller in controllers.items():
        for terrain, extra in terrains.items():
            folder = out / f"eval_{key}_{terrain}"
            settings = {"controller": controller, "terrain": terrain, "worlds": args.eval_worlds,
                        "episodes": args.eval_episodes, "device": args.device, "seed": args.seed,
                        "episode_length": args.eval_episode_length, "out": folder, "quiet": True, **extra}  # fmt: skip
            started[key, terrain] = (start_evaluate(settings, stdout=subprocess.DEVNULL), folder)
    return started


def collect(started: dict) -> dict | int:
    codes = {name: process.wait() for name, (process, _) in started.items()}
    if any(codes.values()):
        return next(code for code in codes.values() if code)
    return {name: json.loads((folder / "summary.json").read_text()) for name, (_, folder) in started.items()}


def row(label: str, terrain: str, r: dict) -> str:
    failures = ", ".join(f"{k} {v}" for k, v in r["failures"].items() if v)
    energy, power = r["energy_j_mean"], r["power_w_mean"]
    return (f"| {label} | {terrain} | {r['success_rate']:.2f} | {energy if energy is not None else float('nan'):.0f} | "
            f"{power if power is not None else float('nan'):.0f} | {failures or '-'} |")  # fmt: skip


def return_words(warmup: list[float], after: float) -> str:
    """The training return of the last iterations against the critic's warm-up (the kept policy, actor frozen)."""
    lo, hi = min(warmup), max(warmup)
    if after > hi:
        return f"rose above every warm-up iteration ({lo:.1f} to {hi:.1f})"
    if after < lo:
        return f"fell below every warm-up iteration ({lo:.1f} to {hi:.1f})"
    return f"held, within the warm-up iterations' spread ({lo:.1f} to {hi:.1f}): no rise this run can show"


def success_words(before: float, after: float, episodes: int) -> str:
    change = round((after - before) * episodes)
    if change == 0:
        return "held"
    return f"{'rose' if change > 0 else 'fell'} by {abs(change)} of {episodes} episodes per terrain on average"


def main(args: Args) -> int:
    started_at = time.monotonic()
    out = Path(args.out)
    run = out / "train"
    say(f"evaluating the kept H100 policy and the decoupled baseline on the single stair and pyramid level "
        f"{args.pyramid_level} ({args.eval_episodes} episodes each), rendering a clip", started_at)  # fmt: skip
    first = start_evaluations(args, out, {"kept": str(KEPT_POLICY), "decoupled": "decoupled"})
    clip = start_clip(args, out / "clip.gif")
    say(f"training: PPO warm start from the kept policy, {args.iterations} iterations on {args.worlds} worlds "
        f"(the first {args.critic_warmup}: the critic alone)", started_at)  # fmt: skip
    code = train.main(train.parse(["--device", args.device, "--worlds", str(args.worlds), "--iterations",
                                   str(args.iterations), "--terrain", args.train_terrain, "--seed", str(args.seed),
                                   "--init", str(KEPT_POLICY),
                                   "--critic-warmup", str(args.critic_warmup), "--out", str(run)]))  # fmt: skip
    if code != 0:
        return code
    plot_training(run / "log.jsonl", out / "training.png", args.critic_warmup)
    say("evaluating the warm-started policy on the same two evaluation sets", started_at)
    second = start_evaluations(args, out, {"warm": str(run / "policy.pt")})
    results = collect(first)
    if isinstance(results, int):
        return results
    say("kept policy and baseline evaluated", started_at)
    after = collect(second)
    if isinstance(after, int):
        return after
    results.update(after)
    if clip.wait() != 0:
        return clip.returncode
    say(f"clip written: {out / 'clip.gif'}", started_at)
    summary = json.loads((run / "summary.json").read_text())
    rows = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    trained = [r for r in rows if not r.get("critic_warmup") and "mean_return" in r]
    warm = [r for r in rows if r.get("critic_warmup") and "mean_return" in r]
    warmup_returns = [r["mean_return"] for r in warm] or [float("nan")]
    ret_before = sum(warmup_returns) / len(warmup_returns)
    ret_after = sum(r["mean_return"] for r in trained[-2:]) / len(trained[-2:]) if trained else float("nan")
    level = f"pyramid level {args.pyramid_level}"
    terrain_label = {"single_stair": "single stair (10 cm)", "pyramid": level}
    labels = {"kept": "kept H100 policy (before)", "warm": "warm start, CPU (after)", "decoupled": "decoupled"}
    table = ["| controller | terrain | success | energy [J] | power [W] | failures |", "|---|---|---|---|---|---|"]
    for key in ("kept", "warm", "decoupled"):
        for terrain in ("single_stair", "pyramid"):
            table.append(row(labels[key], terrain_label[terrain], results[key, terrain]))
    s_before = sum(results["kept", t]["success_rate"] for t in ("single_stair", "pyramid")) / 2
    s_after = sum(results["warm", t]["success_rate"] for t in ("single_stair", "pyramid")) / 2
    wall = time.monotonic() - started_at
    small = abs(s_after - s_before) * args.eval_episodes <= 1.0 + 1e-9  # one episode a terrain or less
    noise = f": at {args.eval_episodes} episodes a terrain, within noise" if small else ""
    lines = [
        "# dbee main job: the kept policy, the baseline, a warm start",
        "",
        f"{summary['date']}, {summary['device']}, commit {summary['commit']}; this job took {wall:.0f} s "
        f"(its training {summary['wall_s']:.0f} s).",
        "",
        f"Evaluation: {args.eval_episodes} episodes on {args.eval_worlds} worlds, {args.eval_episode_length:g} s "
        "timeout, goal 2 m (stair) or 4 m (pyramid), domain randomisation, sensing noise and the paper's friction "
        "product; the same seed for every controller (paired episodes).",
        "",
        *table,
        "",
        "![clip](clip.gif)",
        "",
        "![training](training.png)",
        "",
        f"The kept policy (`{KEPT_POLICY.relative_to(REPO)}`) is 758 s of PPO on one H100 (docs/results.md); it "
        "trained without sensing noise, under MuJoCo's friction rule, and is judged here under both. "
        f"The warm start ran {summary['iterations_done']} PPO iterations ({summary['env_steps']} environment steps) "
        f"on {args.worlds} worlds of `{args.train_terrain}`, the critic alone for the first {args.critic_warmup}. "
        f"Measured before vs after: the training return {return_words(warmup_returns, ret_after)}: "
        f"{ret_before:.1f} on average over the critic's warm-up (the kept policy, its actor frozen) vs "
        f"{ret_after:.1f} over the last two iterations "
        "(a finished episode's return: the first iterations see the early failures first). "
        f"The evaluation success {success_words(s_before, s_after, args.eval_episodes)} ({s_before:.2f} before, "
        f"{s_after:.2f} after, the mean of the two terrains){noise}. "
        "The decoupled baseline climbs slowly: a timeout here counts as a failure. "
        "A CPU run of this size cannot train the task from scratch (15 PPO iterations from scratch let the return "
        f"fall, 2026-12-25) nor tell small changes from noise. The full result needs a GPU: `{GPU_TRAINING}` "
        "trains the kept policy's recipe from scratch (0.40 pyramid success after 758 s on an H100), and "
        f"`{GPU_COMMAND}` runs this job at full size (its warm start 400 iterations).",
    ]
    write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
    say(f"report: {out / 'report.md'}", started_at)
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
