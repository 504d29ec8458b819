"""Plot a controller's stair traversal (the paper's Fig. sim_run): body-frame v_x and v_z, pitch, thrust
against body weight, servo tilt, electrical power and distance to the goal over time; report how often
thrust exceeds the robot's weight, how the episodes ended, how far from the goal each stopped, where the
slowest episodes spent their time, how fast the wheels spun (encoder speed, off the ground and in contact,
against the largest speed reference), and the paper's behaviour sequence at the first riser of each world's
episode (dbee.behaviour: lean-back onset after the scan detects the riser, speed gain and servo tilt change at
contact, post-contact thrust duration, thrust above weight; quartiles over the episodes, one per world: use many
worlds, e.g. --worlds 256 --device cuda).

    python scripts/plot_rollout.py runs/ppo_hybrid/policy.pt --terrain single_stair --worlds 4 --out runs/rollout
    python scripts/plot_rollout.py decoupled --terrain single_stair --stair-height 0.01 --out runs/rollout_dec
    python scripts/plot_rollout.py constant:0.1,0.1,0,0,0,0 --terrain flat --worlds 8 --max-steps 150 --out runs/drive
    python scripts/plot_rollout.py runs/ppo_wheels_only/policy.pt --actuation wheels_only --out runs/rollout_wheels

Writes ``OUT/rollout.png`` and ``OUT/rollout.json`` (the statistics and the configuration).
Domain randomisation is off by default so that the weight line is the robot's.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import warp as wp
from dbee.tasks.stair import TERRAINS, StairTask, StairTaskConfig

from dbee.actuation import ACTUATION_MODES, ActionMapping
from dbee.atomic import replaced_atomically, write_text_atomic
from dbee.behaviour import BehaviourConfig, summarize_behaviour
from dbee.evaluation import PolicyLoadError, make_controller
from dbee.provenance import record as provenance
from dbee.trace import Trace as Rollout  # dbee.rollout until 2026-12-25
from dbee.trace import record


@dataclass(frozen=True)
class Args:
    controller: str = "decoupled"
    actuation: str = "hybrid"  # the policy's own: a wheels-only policy's rotor outputs were never trained
    terrain: str = "single_stair"
    worlds: int = 4
    stair_height: float = 0.10  # [m] single_stair only
    goal_distance: float | None = None  # [m] None: the task's evaluation default
    max_steps: int = 500  # [control steps] 10 s
    randomization: float = 0.0
    asset: Path | None = None  # the robot USD or an override layer over it; None: the shipped asset
    device: str = "cpu"
    seed: int = 0
    out: Path = Path("runs/rollout")


def plot(rollout: Rollout, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rollout.time
    mask = np.where(rollout.active, 1.0, np.nan)
    panels = [
        ("body-frame $v_x$ [m/s]", rollout.forward_velocity),
        ("body-frame $v_z$ [m/s]", rollout.vertical_velocity),
        ("pitch [deg]", np.degrees(rollout.pitch)),
        ("thrust, both rotors [N]", rollout.thrust),
        ("servo tilt [deg]", np.degrees(rollout.tilt.mean(axis=2))),
        ("electrical power [W]", rollout.power),
        ("distance to goal [m]", rollout.goal_distance),
    ]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.0 * len(panels)), sharex=True)
    for ax, (label, values) in zip(axes, panels, strict=True):
        ax.plot(t, values * mask, lw=1.0)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[3].axhline(rollout.weight, color="k", ls="--", lw=1.0, label=f"weight {rollout.weight:.2f} N")
    axes[3].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with replaced_atomically(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main(args: Args) -> int:
    if args.terrain not in TERRAINS:
        print(f"plot_rollout.py: error: --terrain {args.terrain!r}: choose one of {TERRAINS}", file=sys.stderr)
        return 2
    if args.worlds < 1 or args.max_steps < 1:
        print("plot_rollout.py: error: --worlds and --max-steps must be at least 1", file=sys.stderr)
        return 2
    if args.asset is not None and not Path(args.asset).is_file():
        print(f"plot_rollout.py: error: --asset {args.asset}: no such USD file (omit it for the shipped asset)",
              file=sys.stderr)  # fmt: skip
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = StairTaskConfig(world_count=args.worlds, device=args.device, seed=args.seed, terrain=args.terrain,
                          actuation=args.actuation, asset=args.asset,
                          stair_height=args.stair_height, goal_distance=args.goal_distance, terrain_curriculum=False,
                          randomization=args.randomization, terrain_dir=out / "terrain")  # fmt: skip
    task = StairTask(cfg)
    try:
        controller, description = make_controller(args.controller, task.layout, args.worlds, task.obs_t.device)
    except (PolicyLoadError, ValueError) as error:
        print(f"plot_rollout.py: error: {error}", file=sys.stderr)
        return 2
    rollout = record(task, controller, args.max_steps)
    active = rollout.active
    stats = {
        "thrust_over_weight_fraction": rollout.thrust_over_weight_fraction(),
        "end_reasons": dict(Counter(rollout.end_reason)),
        "pitch_deg_mean": float(np.degrees(rollout.pitch[active]).mean()),
        "pitch_deg_min": float(np.degrees(rollout.pitch[active]).min()),
        "pitch_deg_max": float(np.degrees(rollout.pitch[active]).max()),
        "thrust_n_max": float(rollout.thrust[active].max()),
        "power_w_mean": float(rollout.power[active].mean()),
        "rotor_power_w_mean": float(rollout.rotor_power[active].mean()),
        "wheel_power_w_mean": float(rollout.wheel_power[active].mean()),
        "forward_speed_mps_mean": float(rollout.forward_velocity[active].mean()),
        "final_goal_distance_m": [round(float(d), 3) for d in rollout.final_goal_distance()],
        "slowest_episodes": rollout.slowest_episodes(),  # where the longest episodes spent their time
        # above the largest reference an action can ask for: overshoot of the wheel loop (docs/notebook/2026-12-24.md)
        "wheel_speed": rollout.wheel_speed_statistics(ActionMapping(mode=args.actuation).wheel_scale),
        "weight_n": rollout.weight,
        "rates_rad_s": rollout.rate_statistics(),  # |body rates| and |servo tilt rate|: p50, p90, p99, max
    }
    episodes = rollout.behaviour()
    stats["behaviour"] = summarize_behaviour(episodes, task.control_dt, BehaviourConfig())
    share = 100 * stats["thrust_over_weight_fraction"]
    title = f"{description['name']} on {args.terrain}: thrust > weight {share:.0f} % of steps"
    plot(rollout, out / "rollout.png", title)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
    report = {**provenance(task.device), "args": config, "controller": description, "task": cfg.to_dict(), **stats,
              "behaviour_episodes": [asdict(e) for e in episodes]}  # fmt: skip
    write_text_atomic(out / "rollout.json", json.dumps(report, indent=2))
    print(json.dumps(stats))
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "controller",
        nargs="?",
        default=d.controller,
        help="decoupled, random, constant:a1,...,a6 (six actions in [-1, 1]) or a TorchScript policy",
    )
    p.add_argument("--actuation", default=d.actuation, choices=ACTUATION_MODES, help="the policy's actuation mode")
    p.add_argument("--terrain", default=d.terrain)
    p.add_argument("--worlds", type=int, default=d.worlds)
    p.add_argument("--stair-height", type=float, default=d.stair_height)
    p.add_argument("--goal-distance", type=float, default=d.goal_distance)
    p.add_argument("--max-steps", type=int, default=d.max_steps)
    p.add_argument("--randomization", type=float, default=d.randomization)
    p.add_argument("--asset", type=Path, default=d.asset, help="robot USD or override layer (edit_asset.py)")
    p.add_argument("--device", default=d.device)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", type=Path, default=d.out)
    return Args(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
