"""Evaluate a run's kept policies on the same episodes as a base policy: where, along a refinement (or any
training run), the MuJoCo task's energy and success go, beside the run's own training-time numbers.

    python scripts/runs.py eval-checkpoints docs/policies/h100_2026-12-23/ppo_hybrid_00200.pt runs/refine_paired_s0 \\
        --terrain single_stair --worlds 64 --episodes 64 --seed 7 --asset assets/doublebee_5in/doublebee_5in.usda \\
        --out runs/eval_checkpoints/stair_s7

Every policy is evaluated by ``scripts/evaluate.py`` (a process each) into ``OUT/base`` and
``OUT/<run name>/policy_N``. A folder whose summary.json already holds the same evaluation is reused, so a
stopped sweep resumes where it stopped. ``OUT/checkpoints.json`` holds the table and the arguments. Each row
has: the iteration, the policy's path, the episode count, the success rate, energy per successful episode [J]
and its wheel share [J], and the paired change of energy against the base with its 95 % interval
(``dbee.paired``). It also has the run's training-time success and episode energy over the ``--window``
iterations before the policy (from log.jsonl). ``runs.py select-validated`` picks from such tables.
``--asset`` is evaluate.py's: the robot every policy runs on (the policies in docs/policies/ were trained on the
5-inch robot, ``assets/doublebee_5in/doublebee_5in.usda``; the default is the shipped robot).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from dbee.evaluate_process import run_evaluate
from dbee.evaluation import file_sha256, write_json_atomic
from dbee.learning.runlog import kept_policies, read_log, window_mean
from dbee.paired import episodes, paired_change
from dbee.runs import prog

PROG = prog(__name__)


@dataclass(frozen=True)
class Args:
    base: Path = Path("docs/policies/h100_2026-12-23/ppo_hybrid_00200.pt")  # the policy the runs started from
    runs: tuple[Path, ...] = ()  # run directories of scripts/train.py (checkpoints/, log.jsonl)
    terrain: str = "single_stair"
    worlds: int = 64
    episodes: int = 64
    seed: int = 7
    device: str = "cpu"
    every: int = 1  # evaluate every k-th kept policy of a run (its last always)
    window: int = 25  # [iterations] of the training log before each policy
    asset: Path | None = None  # the robot USD (evaluate.py's --asset); None: the shipped one
    # the conditions the policies trained under (evaluate.py's flags): the paper's friction product and sensing noise
    # by default; "solver" and True for the runs before 2026-12-25's second session
    friction_combination: str = "product"
    no_sensing_noise: bool = False
    out: Path = Path("runs/eval_checkpoints")


SAME = (
    "controller",
    "terrain",
    "worlds",
    "episodes",
    "seed",
    "device",
    "asset",
    "friction_combination",
    "no_sensing_noise",
)  # what must match for reuse


def evaluated(policy: Path, out: Path, args: Args) -> dict | None:
    """``policy`` evaluated by ``scripts/evaluate.py`` (a process of its own) into ``out``, reused if done before
    with the same settings; None if it failed."""
    settings = {"controller": str(policy), "terrain": args.terrain, "worlds": args.worlds, "episodes": args.episodes,
                "seed": args.seed, "device": args.device, "asset": args.asset,
                "friction_combination": args.friction_combination,
                "no_sensing_noise": args.no_sensing_noise}  # fmt: skip
    done = out / "summary.json"
    if done.is_file():
        old = json.loads(done.read_text()).get("config", {})
        same = all(str(old.get("arguments", {}).get(k)) == str(settings[k]) for k in SAME)
        if same and old.get("controller", {}).get("sha256") == file_sha256(Path(policy)):  # the same file, too
            print(f"{PROG}: {out}: reused")
            return episodes(out)
    if run_evaluate({**settings, "out": out, "quiet": True}) != 0:
        return None
    return episodes(out)


def row(
    run: str,
    iteration: int | None,
    evaluation: tuple[dict, dict],
    base: dict,
    rows: list[dict],
    window: int,
    policy: Path,
) -> dict:
    """One line of the table (see the module docstring)."""
    summary, keyed = evaluation
    out = {"run": run, "iteration": iteration, "policy": str(policy), "episodes": summary["episodes"],
           "success_rate": summary["success_rate"],
           "success_energy_j": summary["success_energy_j_mean"],
           "success_wheel_energy_j": summary["success_wheel_energy_j_mean"]}  # fmt: skip
    try:
        c = paired_change(base, keyed)
        out.update(change=c["change"], ci95=list(c["ci95"]), pairs=c["pairs"])
    except ValueError:  # no episode succeeded in both
        out.update(change=math.nan, ci95=[math.nan, math.nan], pairs=0)
    if iteration is not None:
        out["train_success_rate"] = window_mean(rows, "episode/success_rate", iteration, window)
        out["train_energy_j"] = window_mean(rows, "episode/energy_j", iteration, window)
    return out


def line(r: dict) -> str:
    def f(value, fmt):
        return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, fmt)

    change = f"{100 * r['change']:+.1f} % [{100 * r['ci95'][0]:+.1f}, {100 * r['ci95'][1]:+.1f}]"
    return (f"| {r['run']} | {f(r['iteration'], 'd')} | {f(r.get('train_success_rate'), '.3f')} | "
            f"{f(r.get('train_energy_j'), '.0f')} | {r['success_rate']:.3f} | {f(r['success_energy_j'], '.1f')} | "
            f"{f(r['success_wheel_energy_j'], '.1f')} | {change if r['pairs'] else '—'} |")  # fmt: skip


def main(args: Args) -> int:
    if args.every < 1 or args.window < 1:
        print(f"{PROG}: error: --every {args.every}, --window {args.window}: give 1 or more",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        plans = []
        for run in args.runs:
            kept = list(kept_policies(run).items())
            chosen = kept[:-1][args.every - 1 :: args.every] + kept[-1:]
            plans.append((run, read_log(run), chosen))
    except (FileNotFoundError, ValueError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    base = evaluated(args.base, args.out / "base", args)
    if base is None:
        return 2
    table = [row("base", None, base, base[1], [], args.window, args.base)]
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(args).items()}
    config["runs"] = [str(r) for r in args.runs]
    total, done = sum(len(c) for _, _, c in plans), 0
    for run, rows, chosen in plans:
        for iteration, policy in chosen:
            done += 1
            print(f"{PROG}: [{done}/{total}] {run.name} iteration {iteration}", flush=True)
            result = evaluated(policy, args.out / run.name / policy.stem, args)
            if result is None:
                return 2
            table.append(row(run.name, iteration, result, base[1], rows, args.window, policy))
            write_json_atomic(args.out / "checkpoints.json", {"arguments": config, "rows": table})
    print(f"| run | iteration | training success ({args.window} it.) | training energy [J] | success | "
          "energy / success [J] | of it wheels [J] | paired change [95 % CI] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for r in table:
        print(line(r))
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("base", type=Path, help="the base policy (TorchScript), e.g. the run's start")
    p.add_argument("runs", type=Path, nargs="+", help="run directories with checkpoints/ and log.jsonl")
    p.add_argument("--terrain", default=d.terrain, help="evaluate.py's --terrain")
    p.add_argument("--worlds", type=int, default=d.worlds, help="parallel worlds")
    p.add_argument("--episodes", type=int, default=d.episodes, help="first episodes evaluated per policy")
    p.add_argument("--seed", type=int, default=d.seed, help="task seed (the same episodes for every policy)")
    p.add_argument("--device", default=d.device, help="cpu or cuda")
    p.add_argument("--every", type=int, default=d.every, help="every k-th kept policy (and the last)")
    p.add_argument("--window", type=int, default=d.window, help="training-log iterations before each policy")
    p.add_argument("--asset", type=Path, default=d.asset,
                   help="robot USD every policy runs on (evaluate.py's --asset); default the shipped one")  # fmt: skip
    p.add_argument("--friction-combination", default=d.friction_combination, choices=["product", "solver"],
                   help="evaluate.py's: the robot/terrain friction pair the policies trained under")  # fmt: skip
    p.add_argument("--no-sensing-noise", action="store_true",
                   help="evaluate.py's: exact observations, for policies trained without sensing noise")  # fmt: skip
    p.add_argument("--out", type=Path, default=d.out, help="output folder")
    a = vars(p.parse_args(argv))
    return Args(**{**a, "runs": tuple(a["runs"])})
