"""What a riser costs a robot that drives and fires one thrust burst: a grid search per riser height.

    python experiments/riser_cost/riser_manoeuvres.py --device cuda --out runs/riser                    # the full grid
    python experiments/riser_cost/riser_manoeuvres.py --device cpu --grid quick --heights 0.028 0.062 \\
        --out runs/riser_cpu
    python scripts/evaluate.py --controller drivehop:runs/riser/schedule.json --terrain pyramid --worlds 256 \\
        --episodes 256 --device cuda --seed 1 --quiet --out runs/eval/drivehop_pyramid

Every point of the grid (dbee.manoeuvre.ManoeuvreGrid: wheel speed, trigger row, delay, burst length, PWM,
thrust lean) drives ``--repeats`` worlds of the single stair (riser 1 m ahead, goal 2 m, no randomisation)
under dbee.manoeuvre.DriveHopController; the same wheel speeds over 2 m and 4 m of the single stair with a
1 mm step give the driving energy. Per riser height the report keeps the cheapest point that crossed in at
least ``--min-success`` of its worlds, the riser's cost (its mean energy less the 2 m drive at its speed)
and the ideal vertical hop's energy (dbee.crossing.nominal_hop_floor). It then estimates a 4 m pyramid
episode per level (the 4 m drive plus 4 risers of the level's height), averaged over the levels, for the
wheel speed with the lowest estimate, and writes that speed's cheapest bursts as OUT/schedule.json, which
``evaluate.py --controller drivehop:`` runs on the pyramid itself. Beside the estimate: the idealised floor of
a pyramid episode (dbee.crossing.pyramid_floor), lag-free and with the asset's rotor lag.
Writes OUT/report.json (atomic). Exit status 0, or 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import warp as wp
from dbee.tasks.stair import StairTask, StairTaskConfig, build_terrain

from dbee.asset import load_robot_params, open_stage
from dbee.baseline import DEFAULT_ASSET
from dbee.crossing import nominal_hop_floor, pyramid_floor
from dbee.evaluation import evaluate, write_json_atomic
from dbee.manoeuvre import (
    DriveHopController,
    Manoeuvre,
    ManoeuvreConfig,
    ManoeuvreGrid,
    RiserSchedule,
    manoeuvre_tensors,
    write_schedule,
)
from dbee.provenance import git_commit

QUICK_GRID = ManoeuvreGrid(
    wheel_speed=(50.0,), trigger_row=(5, 4), burst_delay=(0, 2), burst_steps=(0, 3, 5, 8),
    burst_pwm=(1800.0, 2000.0), burst_lean=(-0.3, 0.0, 0.3),
)  # fmt: skip
"""96 points: with 2 repeats a CPU run of about a minute per height."""

FULL_GRID = ManoeuvreGrid(
    wheel_speed=(30.0, 40.0, 50.0), trigger_row=(5, 4, 3), burst_delay=(0, 2),
    burst_steps=(0, 2, 3, 4, 6, 8, 10, 13), burst_pwm=(1700.0, 1850.0, 2000.0), burst_lean=(-0.3, 0.0, 0.3),
)  # fmt: skip
"""1296 points per height (10 368 worlds at 8 repeats). Slower drives miss the 5 s episode; at 65 rad/s the
flat drive ran 9 s per 2 m (CPU)."""

PRESS_GRID = ManoeuvreGrid(
    wheel_speed=(30.0, 50.0), trigger_row=(4, 3), burst_delay=(0, 2, 4), burst_steps=(6, 10, 15, 20, 25),
    burst_pwm=(1500.0, 1550.0, 1600.0, 1650.0), burst_lean=(0.3, 0.45, 0.6),
)  # fmt: skip
"""720 points of long bursts near the thrust that lets the wheels climb the riser's face: pressed onto it by
the thrust's forward part, friction (0.8 x 0.8 per contact pair) carries the rest of the weight, so
T (cos lean + 0.64 sin lean) >= m g needs T >= m g / sqrt(1 + 0.64^2) = 3.14 N (1525 µs) at lean 0.57 rad."""

GRIDS = {"quick": QUICK_GRID, "full": FULL_GRID, "press": PRESS_GRID}

FLAT_EPISODE_S = 12.0
"""[s] the level drives' timeout: 4 m at 30 rad/s (0.9 m/s) took 4.8 s on the CPU."""

LEVEL_STEP_M = 0.001
"""[m] the driving reference's step: the single stair's spawn and heading (the flat terrain's are random, and
turning to the goal cost up to 2x the energy of 2 m), with a riser the wheels do not notice."""


def pyramid_heights() -> tuple[float, ...]:
    """The default task's pyramid step heights [m], one per level."""
    _, _, heights = build_terrain(StairTaskConfig(world_count=1, micro_geometry=False))
    return tuple(round(float(h), 4) for h in heights)


@dataclass(frozen=True)
class Args:
    """The command line, one field per flag."""

    heights: tuple[float, ...] = field(default=(), metadata={"help": "[m] riser heights; default the pyramid's levels"})
    device: str = field(default="cpu", metadata={"help": "cpu or cuda"})
    grid: str = field(
        default="full", metadata={"help": "full (1296 points), quick (96, for a CPU) or press (720 long bursts)"}
    )
    randomization: float = field(default=0.0, metadata={"help": "[-] domain-randomisation half-width of the runs"})
    asset: Path | None = field(
        default=None, metadata={"help": "robot USD or override layer (scripts/edit_asset.py); default the shipped one"}
    )
    batch: int = field(default=0, metadata={"help": "worlds per task; default 16384 on cuda, 256 on cpu"})
    episode_length: float = field(default=5.0, metadata={"help": "[s] per episode: a 2 m drive at 0.6 m/s fits"})
    seed: int = field(default=0, metadata={"help": "terrain micro-geometry seed"})
    repeats: int = field(default=8, metadata={"help": "worlds (episodes) per grid point"})
    min_success: float = field(
        default=0.75, metadata={"help": "[-] success fraction a point needs to count as a crossing"}
    )
    pyramid_reference: float | None = field(
        default=None, metadata={"help": "[J] a propellers-only policy's pyramid energy, for the ratio line"}
    )
    out: Path = field(default=Path("runs/riser"), metadata={"help": "output folder"})
    from_report: Path | None = field(
        default=None, metadata={"help": "re-derive the estimate and schedule.json from this report.json, no runs"}
    )


def run_points(
    args: Args, points: list[Manoeuvre], terrain: str, height: float, goal: float, episode_length: float
) -> list[dict]:
    """``args.repeats`` episodes per point, each in its own world (the spawn's offset and the micro-geometry
    under the wheels differ between worlds); per point, in point order: the manoeuvre, the outcomes, the
    success fraction and the mean energy [J] and duration [s] of its successful episodes (None without one)."""
    batch = args.batch or (16384 if args.device.startswith("cuda") else 256)
    worlds = [p for p in points for _ in range(args.repeats)]
    episodes: list[dict] = []
    for start in range(0, len(worlds), batch):
        chunk = worlds[start : start + batch]
        cfg = StairTaskConfig(
            world_count=len(chunk), device=args.device, seed=args.seed, terrain=terrain, stair_height=height,
            goal_distance=goal, terrain_curriculum=False, randomization=args.randomization,
            episode_length_s=episode_length, terrain_dir=args.out / "terrain", asset=args.asset,
        )  # fmt: skip
        task = StairTask(cfg)
        points_t = manoeuvre_tensors(chunk, task.obs_t.device)
        controller = DriveHopController(points_t, task.layout, scan=cfg.scan, robot=task.sim.robot)
        summary = evaluate(task, controller, len(chunk), progress=False)
        episodes += sorted(summary["episode_records"], key=lambda r: r["world"])
        if len(worlds) > batch:
            print(f"[riser]   {terrain} {height * 100:.1f} cm: {len(episodes)}/{len(worlds)} worlds", flush=True)
    out = []
    for i, point in enumerate(points):
        mine = episodes[i * args.repeats : (i + 1) * args.repeats]
        goals = [r for r in mine if r["reason"] == "goal"]
        outcomes: dict[str, int] = {}
        for r in mine:
            outcomes[r["reason"]] = outcomes.get(r["reason"], 0) + 1
        out.append({
            "manoeuvre": dataclasses.asdict(point), "outcomes": outcomes, "success": len(goals) / len(mine),
            "energy_j": float(np.mean([r["energy_j"] for r in goals])) if goals else None,
            "duration_s": float(np.mean([r["duration_s"] for r in goals])) if goals else None,
        })  # fmt: skip
    return out


def cheapest(records: list[dict], min_success: float, wheel_speed: float | None = None) -> dict | None:
    """The point of least mean energy among those at least ``min_success`` successful (at ``wheel_speed``
    [rad/s] if given), or None."""
    good = [r for r in records if r["success"] >= min_success and r["energy_j"] is not None]
    if wheel_speed is not None:
        good = [r for r in good if r["manoeuvre"]["wheel_speed"] == wheel_speed]
    return min(good, key=lambda r: r["energy_j"], default=None)


def ideal_pyramid(report: dict, args: Args, lag: bool = False) -> dict:
    """dbee.crossing.pyramid_floor for the report's heights, on the asset the grid ran on (``lag``: with its
    rotor lag)."""
    measured = [d["energy_j"] for d in report["level_drive"] if d["goal_m"] == 4.0 and d["energy_j"] is not None]
    stage = open_stage(args.asset if args.asset is not None else DEFAULT_ASSET)
    heights = [row["height_m"] for row in report["risers"]]
    return pyramid_floor(stage, heights, min(measured) if measured else None, args.pyramid_reference, lag=lag)


def choose_schedule(report: dict, args: Args) -> dict:
    """The pyramid estimate per wheel speed and the schedule: the speed that crosses the most heights (then the
    lowest estimate), its cheapest crossing per height it crosses. A rise it has no crossing for takes the next
    taller height's burst (RiserSchedule.lookup). Writes OUT/schedule.json; returns the report's fields."""
    rows = report["risers"]
    drive = {(d["wheel_speed"], d["goal_m"]): d["energy_j"] for d in report["level_drive"]}
    speeds = sorted({s for s, _ in drive})
    estimates = {}
    for s in speeds:
        costs = [row["cheapest_per_speed"].get(str(s)) for row in rows]
        level = drive[(s, 4.0)]
        per_level = [None if c is None or level is None else level + 4.0 * max(c["riser_cost_j"], 0.0)
                     for c in costs]  # fmt: skip
        complete = all(e is not None for e in per_level)
        estimates[str(s)] = {"per_level_j": per_level, "heights_crossed": sum(e is not None for e in per_level),
                             "mean_j": float(np.mean(per_level)) if complete else None}  # fmt: skip
    # Each level at its own cheapest crossing, whatever its speed: what the measured crossings allow at best.
    any_speed = []
    for row in rows:
        totals = [
            drive[(float(s), 4.0)] + 4.0 * max(c["riser_cost_j"], 0.0)
            for s, c in row["cheapest_per_speed"].items()
            if c is not None and drive[(float(s), 4.0)] is not None
        ]
        any_speed.append(min(totals) if totals else None)  # fmt: skip
    complete = all(e is not None for e in any_speed)
    estimates["any_speed"] = {"per_level_j": any_speed, "heights_crossed": sum(e is not None for e in any_speed),
                              "mean_j": float(np.mean(any_speed)) if complete else None}  # fmt: skip
    if complete and args.pyramid_reference:
        estimates["any_speed"]["ratio_to_reference"] = args.pyramid_reference / estimates["any_speed"]["mean_j"]
    out: dict = {"pyramid_estimate": estimates, "ideal": ideal_pyramid(report, args),
                 "ideal_lagged": ideal_pyramid(report, args, lag=True)}  # fmt: skip
    for key, name in (("ideal", "lag-free"), ("ideal_lagged", "with the rotor lag")):
        ideal = out[key]
        text = (f"[riser] ideal floor {name} (hops, one hop over four risers, face climbs): {ideal['mean_j']:.1f} J "
                "per episode")  # fmt: skip
        if "ratio_ceiling" in ideal:
            text += f", at most {ideal['ratio_ceiling']:.2f}x of {args.pyramid_reference:g} J"
        print(text, flush=True)
    usable = [s for s in speeds if estimates[str(s)]["heights_crossed"] > 0]
    if not usable:
        print("[riser] no wheel speed crossed any height: no schedule", flush=True)
        return out

    def rank(s: float) -> tuple:
        e = estimates[str(s)]
        return (
            -e["heights_crossed"],
            e["mean_j"]
            if e["mean_j"] is not None
            else np.nansum([x if x is not None else np.nan for x in e["per_level_j"]]),
        )

    speed = min(usable, key=rank)
    kept = [(row["height_m"], row["cheapest_per_speed"][str(speed)]) for row in rows
            if row["cheapest_per_speed"].get(str(speed)) is not None]  # fmt: skip
    schedule = RiserSchedule(tuple(h for h, _ in kept), tuple(Manoeuvre(**b["manoeuvre"]) for _, b in kept))
    write_schedule(args.out / "schedule.json", float(speed), schedule, ManoeuvreConfig(),
                   {"report": str(args.out / "report.json"), "git_commit": report["git_commit"],
                    "min_success": args.min_success})  # fmt: skip
    missing = [row["height_m"] for row in rows if row["cheapest_per_speed"].get(str(speed)) is None]
    out.update(chosen_wheel_speed=float(speed), schedule_heights_m=[h for h, _ in kept], uncrossed_heights_m=missing)
    mean = estimates[str(speed)]["mean_j"]
    line = f"[riser] schedule at {speed:g} rad/s over {len(kept)}/{len(rows)} heights"
    if mean is not None:
        line += f"; pyramid estimate {mean:.1f} J per 4 m episode (mean over levels)"
        if args.pyramid_reference:
            out["ratio_to_reference"] = args.pyramid_reference / mean
            line += f"; {args.pyramid_reference:g} J / it = {args.pyramid_reference / mean:.2f}x"
    else:
        line += f"; no crossing at {missing} m, so no pyramid estimate"
    print(line + f"; wrote {args.out / 'schedule.json'}", flush=True)
    return out


def main(args: Args) -> int:
    wp.config.log_level = wp.LOG_WARNING
    wp.config.quiet = True
    if not (args.device == "cpu" or args.device.startswith("cuda")):
        print(f"riser_manoeuvres.py: error: --device {args.device!r}: choose cpu or cuda", file=sys.stderr)
        return 2
    if args.device.startswith("cuda") and not wp.is_cuda_available():
        print(f"riser_manoeuvres.py: error: --device {args.device}: no CUDA device here; use cpu", file=sys.stderr)
        return 2
    if args.from_report is not None:
        try:
            report = json.loads(Path(args.from_report).read_text())
            report["risers"], report["level_drive"]  # noqa: B018
        except (OSError, json.JSONDecodeError, KeyError) as error:
            print(f"riser_manoeuvres.py: error: --from-report {args.from_report}: not a finished report ({error})",
                  file=sys.stderr)  # fmt: skip
            return 2
        args.out.mkdir(parents=True, exist_ok=True)
        report.update(choose_schedule(report, args), derived_from=str(args.from_report))
        write_json_atomic(args.out / "report.json", report)
        return 0
    heights = args.heights or pyramid_heights()
    if any(not (math.isfinite(h) and 0.0 < h <= 0.3) for h in heights):
        print(f"riser_manoeuvres.py: error: --heights {heights}: give riser heights in m within (0, 0.3]",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.repeats < 1 or not 0.0 < args.min_success <= 1.0:
        print(f"riser_manoeuvres.py: error: --repeats {args.repeats} / --min-success {args.min_success}: need at "
              "least one repeat and a success fraction in (0, 1]", file=sys.stderr)  # fmt: skip
        return 2
    if args.asset is not None and not Path(args.asset).is_file():
        print(f"riser_manoeuvres.py: error: --asset {args.asset}: no such USD file", file=sys.stderr)
        return 2
    if args.grid not in GRIDS or not 0.0 <= args.randomization < 1.0:
        print(f"riser_manoeuvres.py: error: --grid {args.grid!r} / --randomization {args.randomization}: choose a "
              f"grid of {', '.join(GRIDS)} and a half-width in [0, 1)", file=sys.stderr)  # fmt: skip
        return 2
    grid = GRIDS[args.grid]
    points = grid.points()
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    speeds = grid.wheel_speed
    drives = [Manoeuvre(wheel_speed=s) for s in speeds]
    drive = {}
    for goal in (2.0, 4.0):
        for r in run_points(args, drives, "single_stair", LEVEL_STEP_M, goal, FLAT_EPISODE_S):
            if r["success"] < 1.0:
                print(f"[riser] level drive at {r['manoeuvre']['wheel_speed']} rad/s over {goal} m: outcomes "
                      f"{r['outcomes']}; its energy is the successful episodes' mean", flush=True)  # fmt: skip
            drive[(r["manoeuvre"]["wheel_speed"], goal)] = r["energy_j"]
    print(f"[riser] level drives done ({time.monotonic() - started:.0f} s): "
          + ", ".join(f"{s:g} rad/s {drive[(s, 2.0)]} J / 2 m" for s in speeds), flush=True)  # fmt: skip
    robot = load_robot_params(open_stage(args.asset if args.asset is not None else DEFAULT_ASSET))
    rows = []
    for i, h in enumerate(heights):
        records = run_points(args, points, "single_stair", h, 2.0, args.episode_length)
        best = cheapest(records, args.min_success)
        crossed = sum(r["success"] >= args.min_success for r in records)
        per_speed = {}
        for s in speeds:
            b = cheapest(records, args.min_success, s)
            base = drive[(s, 2.0)]
            per_speed[str(s)] = None if b is None or base is None else {**b, "riser_cost_j": b["energy_j"] - base}
        rows.append({"height_m": h, "points": len(records), "crossing_points": crossed,
                     "best_success": max(r["success"] for r in records), "cheapest": best,
                     "cheapest_per_speed": per_speed,
                     "ideal_hop": nominal_hop_floor(robot, h)})  # fmt: skip
        # Each height's rows as they come (atomic): a run cut short keeps the heights it finished.
        write_json_atomic(args.out / "report.json", {"partial": True, "risers": rows, "git_commit": git_commit(),
                          "level_drive": [{"wheel_speed": s, "goal_m": g, "energy_j": e}
                                          for (s, g), e in drive.items()]})  # fmt: skip
        print(f"[riser] {i + 1}/{len(heights)} riser {h * 100:.1f} cm: {crossed}/{len(records)} "
              f"points crossed in >= {args.min_success:.0%} of {args.repeats}; "
              f"cheapest {best['energy_j'] if best else float('nan'):.1f} J "
              f"({time.monotonic() - started:.0f} s)", flush=True)  # fmt: skip
    report = {
        "partial": False,
        "heights_m": list(heights), "grid": dataclasses.asdict(grid), "config": dataclasses.asdict(ManoeuvreConfig()),
        "level_drive": [{"wheel_speed": s, "goal_m": g, "energy_j": e} for (s, g), e in drive.items()],
        "risers": rows, "arguments": {k: str(v) for k, v in dataclasses.asdict(args).items()},
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), "git_commit": git_commit(),
        "wall_time_s": time.monotonic() - started,
    }  # fmt: skip
    report.update(choose_schedule(report, args))
    write_json_atomic(args.out / "report.json", report)
    print(f"[riser] wrote {args.out / 'report.json'} ({report['wall_time_s']:.0f} s)", flush=True)
    return 0


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = Args()
    parser.add_argument(
        "--heights",
        type=float,
        nargs="+",
        default=list(d.heights),
        help=Args.__dataclass_fields__["heights"].metadata["help"],
    )
    for f in dataclasses.fields(Args):
        if f.name == "heights":
            continue
        flag = f"--{f.name.replace('_', '-')}"
        if f.type in (bool, "bool"):
            parser.add_argument(flag, action="store_true", help=f.metadata["help"])
            continue
        kinds = {"int": int, "float": float, "float | None": float, "Path": Path, "Path | None": Path}
        parser.add_argument(flag, type=kinds.get(str(f.type), str), default=f.default, help=f.metadata["help"])
    values = vars(parser.parse_args(argv))
    values["heights"] = tuple(values["heights"])
    return Args(**values)


if __name__ == "__main__":
    sys.exit(main(parse_args()))
