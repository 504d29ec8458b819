"""Evaluate a controller on the stair task; writes OUT/summary.json and OUT/summary.png.

    python scripts/evaluate.py --controller decoupled --terrain single_stair --stair-height 0.01 \\
        --worlds 4 --episodes 8 --device cpu --seed 0 --out runs/eval/decoupled_stair1cm
    python scripts/evaluate.py --controller runs/ppo_hybrid/policy.pt --terrain pyramid --worlds 1024 \\
        --episodes 4096 --device cuda --out runs/eval/ppo_pyramid

--controller is ``decoupled`` (the paper's baseline, --decoupled-preset 1 or 2), ``random`` (uniform
actions), ``constant:a1,...,a6`` (one open-loop action, e.g. standing still), ``drivehop:SCHEDULE.json`` (the
scripted drive-and-hop controller with the bursts experiments/riser_cost/riser_manoeuvres.py chose) or the path of a
TorchScript policy. --asset evaluates on another robot model (e.g. the override
layer scripts/sysid.py writes, which adds the identified supply-voltage effect) and --supply-voltage sets
the battery voltage [V] of every world; the summary records both and the rotor voltage parameters used.
Exit status 0 after a completed evaluation, 2 on bad arguments (the message says which), 3 when the
controller returned a NaN or infinite action (the message names the world, its episode and step; no summary is
written). An earlier evaluation in --out is kept: its summary.json and summary.png move to summary.K.json and
summary.K.png (K = 1, 2, ...).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import shlex
import sys
from dataclasses import dataclass, field
from pathlib import Path

import warp as wp
from dbee.tasks.stair import TERRAIN_LAYOUTS, TERRAINS, StairTask, StairTaskConfig

from dbee.actuation import ACTUATION_MODES
from dbee.baseline import PRESETS
from dbee.evaluation import (
    DEFAULT_GOAL_DISTANCE,
    AirborneWheelScale,
    NonFiniteActionError,
    PolicyLoadError,
    evaluate,
    is_builtin_controller,
    keep_earlier,
    make_controller,
    plot_summary,
    write_json_atomic,
)
from dbee.observation import LAYOUTS, NO_SENSING_NOISE, ObservationLayout, SensingNoise
from dbee.provenance import git_commit
from dbee.sim import FRICTION_COMBINATIONS, WHEEL_POWER_SOURCES


@dataclass(frozen=True)
class EvaluateArgs:
    """The command line, one field per flag (``--episode-length`` for ``episode_length``)."""

    controller: str = field(
        default="decoupled",
        metadata={"help": "decoupled, random, constant:a1,...,a6, drivehop:SCHEDULE.json or a TorchScript policy path"},
    )
    terrain: str = field(default="single_stair", metadata={"help": f"one of {', '.join(TERRAINS)}"})
    worlds: int = field(default=4, metadata={"help": "parallel worlds"})
    episodes: int = field(default=8, metadata={"help": "finished episodes to evaluate"})
    device: str = field(default="cpu", metadata={"help": "cpu or cuda"})
    seed: int = field(default=0, metadata={"help": "task (terrain, spawn, randomisation) and random-controller seed"})
    out: Path = field(default=Path("runs/eval"), metadata={"help": "output folder"})
    goal_distance: float | None = field(
        default=None, metadata={"help": "[m] fixed goal distance; default 2.0 (4.0 on the pyramid, the top border)"}
    )
    randomization: float = field(
        default=0.2, metadata={"help": "[-] domain-randomisation half-width; the task's training default"}
    )
    episode_length: float = field(default=20.0, metadata={"help": "[s] episode timeout"})
    stair_height: float = field(default=0.10, metadata={"help": "[m] single_stair step height (the task default)"})
    decoupled_preset: int = field(default=1, metadata={"help": "1: lean-back Decouple-1, 2: upright Decouple-2"})
    observation: str = field(default="scan6x6", metadata={"help": f"observation layout: {', '.join(LAYOUTS)}"})
    actuation: str = field(
        default="hybrid", metadata={"help": "hybrid, wheels_only or propellers_only: the policy's training mode"}
    )
    asset: Path | None = field(
        default=None,
        metadata={"help": "robot USD or override layer (e.g. scripts/sysid.py's OUT/doublebee_sysid.usda); "
                  "default the shipped asset"},
    )  # fmt: skip
    supply_voltage: float | None = field(
        default=None,
        metadata={"help": "[V] battery voltage in every world; default the rotors' reference voltage "
                  "(the PWM-only model's operating point)"},
    )  # fmt: skip
    wheel_power: str = field(
        default="reference_speed",
        metadata={"help": "wheel power accounting: reference_speed (the paper's text), measured_speed (the reference "
                  "code) or load (a DC motor's draw for the applied torque); an accounting only: the same episodes"},
    )  # fmt: skip
    friction_combination: str = field(
        default="product",
        metadata={"help": "robot/terrain friction pair: product (the paper's mu_r * mu_t, 0.64) or solver (MuJoCo's "
                  "larger of the two, 0.8: runs before 2026-12-25's second session)"},
    )  # fmt: skip
    no_sensing_noise: bool = field(
        default=False,
        metadata={"help": "exact observations (dbee.observation.NO_SENSING_NOISE); default the task's sensing noise"},
    )
    airborne_wheel_scale: float | None = field(
        default=None,
        metadata={"help": "ablation: multiply the controller's wheel actions by this factor while both wheels are "
                  "off the ground (0: no wheel references in the air); default off"},
    )  # fmt: skip
    terrain_layout: str = field(
        default="shared_grid",
        metadata={"help": "shared_grid (the pyramid grid in world -1) or per_world (the paper's one pyramid per world, "
                  "issue 41); the policy's training layout"},
    )  # fmt: skip
    level: int | None = field(
        default=None,
        metadata={
            "help": f"pyramid: every world on this difficulty level (0-{StairTaskConfig().terrain_levels - 1}); "
            "default round-robin"
        },
    )
    quiet: bool = field(default=False, metadata={"help": "no progress lines"})


def parse_args(argv: list[str] | None = None) -> EvaluateArgs:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(EvaluateArgs):
        flag = f"--{f.name.replace('_', '-')}"
        if f.type in (bool, "bool"):
            parser.add_argument(flag, action="store_true", help=f.metadata["help"])
            continue
        kinds = {
            "int": int,
            "int | None": int,
            "float": float,
            "float | None": float,
            "Path": Path,
            "Path | None": Path,
        }
        kind = kinds.get(str(f.type), str)
        parser.add_argument(flag, type=kind, default=f.default, help=f.metadata["help"])
    return EvaluateArgs(**vars(parser.parse_args(argv)))


def command_line(args: EvaluateArgs) -> str:
    """The command that repeats this evaluation."""
    parts = ["python", "scripts/evaluate.py"]
    for f in dataclasses.fields(EvaluateArgs):
        value = getattr(args, f.name)
        if isinstance(value, bool):
            parts += [f"--{f.name.replace('_', '-')}"] if value else []
        elif value is not None:
            parts += [f"--{f.name.replace('_', '-')}", str(value)]
    return shlex.join(parts)


def check(args: EvaluateArgs) -> str | None:
    """The first problem with ``args``, or None."""
    if args.terrain not in TERRAINS:
        return f"--terrain {args.terrain!r}: unknown terrain; choose one of {', '.join(TERRAINS)}"
    if args.worlds < 1:
        return f"--worlds {args.worlds}: need at least one world"
    if args.episodes < 1:
        return f"--episodes {args.episodes}: need at least one episode"
    if args.episode_length <= 0.0:
        return f"--episode-length {args.episode_length}: must be a positive time in s"
    if args.goal_distance is not None and args.goal_distance <= 0.0:
        return f"--goal-distance {args.goal_distance}: must be a positive distance in m"
    if args.decoupled_preset not in PRESETS:
        return f"--decoupled-preset {args.decoupled_preset}: choose one of {', '.join(map(str, PRESETS))}"
    if args.actuation not in ACTUATION_MODES:
        return f"--actuation {args.actuation!r}: choose one of {', '.join(ACTUATION_MODES)}"
    if args.observation not in LAYOUTS:
        return f"--observation {args.observation!r}: choose one of {', '.join(LAYOUTS)}"
    if not (args.device == "cpu" or args.device.startswith("cuda")):
        return f"--device {args.device!r}: choose cpu or cuda"
    if args.device.startswith("cuda") and not wp.is_cuda_available():
        return f"--device {args.device}: no CUDA device is available here; use --device cpu"
    if not is_builtin_controller(args.controller) and not Path(args.controller).is_file():
        return (
            f"--controller {args.controller}: no such checkpoint file "
            "(or give decoupled / random / constant:... / drivehop:...)"
        )
    if args.asset is not None and not Path(args.asset).is_file():
        return f"--asset {args.asset}: no such USD file (omit it for the shipped asset)"
    if args.asset is not None:
        from pxr import Usd, UsdGeom

        stage = Usd.Stage.Open(str(args.asset))
        up, unit = UsdGeom.GetStageUpAxis(stage), UsdGeom.GetStageMetersPerUnit(stage)
        if up != "Z" or unit != 1.0:  # USD's fallbacks (Y, 0.01) would turn and rescale the robot
            return (
                f'--asset {args.asset}: opens {up}-up at {unit} m per unit; the simulator needs upAxis = "Z" and '
                "metersPerUnit = 1 on its root layer (an override layer must repeat them; scripts/sysid_loop.py "
                "copies them from the base)"
            )
    if args.airborne_wheel_scale is not None and not math.isfinite(args.airborne_wheel_scale):
        return f"--airborne-wheel-scale {args.airborne_wheel_scale}: give a finite factor (0 zeroes the references)"
    levels = StairTaskConfig().terrain_levels
    if args.level is not None and (args.terrain != "pyramid" or not 0 <= args.level < levels):
        return f"--level {args.level}: for --terrain pyramid, one of its levels 0-{levels - 1}"
    if args.terrain_layout not in TERRAIN_LAYOUTS:
        return f"--terrain-layout {args.terrain_layout}: choose one of {', '.join(TERRAIN_LAYOUTS)}"
    if args.wheel_power not in WHEEL_POWER_SOURCES:
        return f"--wheel-power {args.wheel_power}: choose one of {', '.join(WHEEL_POWER_SOURCES)}"
    if args.friction_combination not in FRICTION_COMBINATIONS:
        return f"--friction-combination {args.friction_combination}: choose one of {', '.join(FRICTION_COMBINATIONS)}"
    if args.supply_voltage is not None and not (math.isfinite(args.supply_voltage) and args.supply_voltage > 0.0):
        return f"--supply-voltage {args.supply_voltage}: must be a positive, finite voltage in V (e.g. 10.8)"
    return None


def task_config(args: EvaluateArgs) -> StairTaskConfig:
    """The evaluation task: a fixed goal distance, the pyramid without its curricula."""
    goal = args.goal_distance if args.goal_distance is not None else DEFAULT_GOAL_DISTANCE[args.terrain]
    return StairTaskConfig(
        world_count=args.worlds, device=args.device, seed=args.seed, terrain=args.terrain,
        terrain_curriculum=False, goal_distance=goal, randomization=args.randomization,
        episode_length_s=args.episode_length, stair_height=args.stair_height, observation=args.observation,
        actuation=args.actuation, terrain_dir=args.out / "terrain", asset=args.asset,
        supply_voltage=args.supply_voltage,
        wheel_power=args.wheel_power, friction_combination=args.friction_combination,
        sensing=NO_SENSING_NOISE if args.no_sensing_noise else SensingNoise(), terrain_layout=args.terrain_layout,
    )  # fmt: skip


def model_record(task: StairTask) -> dict:
    """The robot model the evaluation ran on: asset, battery voltage [V] of the worlds, the rotors' voltage
    parameters and the resulting thrust and power factors at a fixed PWM [-] (1 for the PWM-only model)."""
    robot, sim = task.sim.robot, task.sim
    voltage = sim.params.supply_voltage.numpy()
    v = float(voltage[0])
    pairs = list(zip(robot.reference_voltage, robot.thrust_voltage_exponent, robot.power_voltage_exponent, strict=True))
    return {
        "asset": str(Path(sim.config.asset).resolve()),
        "supply_voltage_v": v,
        "supply_voltage_uniform": bool((voltage == voltage[0]).all()),
        "reference_voltage_v": list(robot.reference_voltage),
        "thrust_voltage_exponent": list(robot.thrust_voltage_exponent),
        "power_voltage_exponent": list(robot.power_voltage_exponent),
        "thrust_factor": [(v / ref) ** a for ref, a, _ in pairs],
        "power_factor": [(v / ref) ** b for ref, _, b in pairs],
    }


def main(args: EvaluateArgs) -> int:
    """Run the evaluation ``args`` describe; 0 when the summary was written, 2 on bad arguments, 3 when the
    controller's action went non-finite."""
    wp.config.log_level = wp.LOG_WARNING  # warp 1.19 reports every module load at LOG_INFO
    wp.config.quiet = args.quiet
    problem = check(args)
    layout = ObservationLayout(args.observation) if problem is None else None
    controller = None
    if problem is None:
        try:
            cfg = task_config(args)
            controller, described = make_controller(
                args.controller, layout, args.worlds, args.device, args.seed, args.decoupled_preset
            )
        except (PolicyLoadError, ValueError) as exc:
            problem = str(exc)
    if problem is not None:
        print(f"evaluate.py: error: {problem}", file=sys.stderr)
        return 2
    if args.airborne_wheel_scale is not None:
        controller = AirborneWheelScale(controller, layout, args.airborne_wheel_scale)
        described = {**described, "airborne_wheel_scale": args.airborne_wheel_scale}
    args.out.mkdir(parents=True, exist_ok=True)
    task = StairTask(cfg)
    try:
        result = evaluate(task, controller, args.episodes, progress=not args.quiet, level=args.level)
    except NonFiniteActionError as exc:
        print(f"evaluate.py: error: {args.controller}: {exc}", file=sys.stderr)
        return 3
    summary = {
        **result,
        "config": {
            "task": cfg.to_dict(),
            "controller": described,
            "model": model_record(task),
            "seed": args.seed,
            "arguments": dataclasses.asdict(args),
            "command_line": command_line(args),
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "git_commit": git_commit(),
        },
    }
    kept = keep_earlier(args.out / "summary.json", args.out / "summary.png")  # another evaluation's: not lost
    if kept is not None:
        print(f"evaluate.py: {args.out} held an earlier evaluation: kept as summary.{kept}.json (and .png)")
    write_json_atomic(args.out / "summary.json", summary)
    name = described["name"] + (f" {described['preset']}" if "preset" in described else "")
    plot_summary(summary, args.out / "summary.png", title=f"{name} on {args.terrain}")
    energy, power, wheel = summary["energy_j_mean"], summary["power_w_mean"], summary["wheel_energy_j_mean"]
    print(
        f"{name} on {args.terrain}: success {summary['success_rate']:.2f} over {summary['episodes']} episodes, "
        f"energy {energy if energy is not None else float('nan'):.1f} J "
        f"(wheels {wheel if wheel is not None else float('nan'):.1f} J), "
        f"power {power if power is not None else float('nan'):.1f} W; wrote {args.out / 'summary.json'}"
    )
    # asymmetric_contact: a timeout with the wheels on terrain of different heights (the paper's second failure mode)
    failures = ", ".join(f"{mode} {k}" for mode, k in summary["failures"].items() if k)
    print(f"failures: {failures or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(parse_args()))
