"""Watch a controller in the stair task: record it as animated USD, a Newton or a Rerun recording, or serve it live.

    python scripts/play.py runs/ppo_hybrid/policy.pt --terrain gap8 --viewer usd --out runs/play
    python scripts/play.py runs/deploy/policy.onnx --terrain pyramid --level 7 --viewer file --out runs/play
    python scripts/play.py decoupled --terrain single_stair --worlds 4 --viewer viser --port 8080
    python scripts/play.py --replay runs/play/recording.json --viewer usd --out runs/replay
    python scripts/play.py decoupled --terrain gap8 --worlds 2 --viewer rerun --out runs/play  # rerun OUT/recording.rrd

CONTROLLER is ``decoupled``, ``random``, a TorchScript ``policy.pt`` (scripts/train.py) or an exported
``policy.onnx`` (scripts/export_policy.py, with its policy.json beside it). Viewers:

* ``usd``: OUT/stage.usda, an animated stage referencing the robot asset and OUT/terrain/*.usda
  (usdview OUT/stage.usda; Omniverse opens it too);
* ``file``: OUT/recording.json, Newton's ViewerFile recording (+ recording.dbee.json: thrust, power,
  scene), replayable with ``--replay``;
* ``viser``: http://127.0.0.1:PORT in a browser while the rollout runs (needs the viser package);
* ``rerun``: OUT/recording.rrd through Newton's ViewerRerun (open it with ``rerun OUT/recording.rrd``):
  bodies, terrain, thrust and the pitch, thrust and power time series; ``--rerun-serve`` also serves it live
  on 127.0.0.1 (Rerun's web viewer on --port, its gRPC server on --grpc-port).

Each world shows its first episode; a world that finished holds its last pose. Domain randomisation is
off by default. OUT/play.json records the arguments, the controller and how each world's episode ended.
Exit status 0 when done, 2 on bad arguments (the message says which).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import warp as wp
from dbee.tasks.stair import TERRAINS, StairTask, StairTaskConfig

from dbee.evaluation import (
    DEFAULT_GOAL_DISTANCE,
    PolicyLoadError,
    is_builtin_controller,
    make_controller,
    write_json_atomic,
)
from dbee.observation import LAYOUTS
from dbee.provenance import record as provenance
from dbee.viewing.frames import make_scene, run, select_worlds, set_levels
from dbee.viewing.recording import FileRecorder, replay
from dbee.viewing.rerun_log import RerunRecorder
from dbee.viewing.usd import UsdRecorder

VIEWERS = ("usd", "file", "viser", "rerun")
OUTPUTS = {"usd": "stage.usda", "file": "recording.json", "rerun": "recording.rrd"}  # in OUT


@dataclass(frozen=True)
class PlayArgs:
    """The command line, one field per flag (``--max-steps`` for ``max_steps``); ``controller`` is positional."""

    controller: str | None = field(
        default=None, metadata={"help": "decoupled, random, constant:a1,...,a6, policy.pt or policy.onnx"}
    )
    terrain: str = field(default="gap8", metadata={"help": f"one of {', '.join(TERRAINS)}"})
    worlds: int = field(default=1, metadata={"help": "parallel worlds (keep <= 4 on a CPU)"})
    world: int = field(default=-1, metadata={"help": "the world to show; -1: all"})
    level: int | None = field(default=None, metadata={"help": "pyramid difficulty level 0-7; default round-robin"})
    viewer: str = field(default="usd", metadata={"help": f"one of {', '.join(VIEWERS)}"})
    out: Path = field(default=Path("runs/play"), metadata={"help": "output folder"})
    max_steps: int = field(default=500, metadata={"help": "[control steps] at most (50 Hz): 10 s"})
    replay: Path | None = field(default=None, metadata={"help": "a --viewer file recording to show instead of a run"})
    device: str = field(default="cpu", metadata={"help": "cpu or cuda"})
    seed: int = field(default=0, metadata={"help": "task and random-controller seed"})
    randomization: float = field(default=0.0, metadata={"help": "[-] domain-randomisation half-width"})
    goal_distance: float | None = field(default=None, metadata={"help": "[m] default 2.0, 4.0 on the pyramid"})
    stair_height: float = field(default=0.10, metadata={"help": "[m] single_stair step height"})
    observation: str = field(default="scan6x6", metadata={"help": f"observation layout: {', '.join(LAYOUTS)}"})
    decoupled_preset: int = field(default=1, metadata={"help": "1: lean-back Decouple-1, 2: upright Decouple-2"})
    spacing: float = field(default=0.0, metadata={"help": "[m] usd: display offset between worlds along y"})
    thrust_scale: float = field(default=0.05, metadata={"help": "[m/N] thrust arrow length per newton"})
    port: int = field(default=8080, metadata={"help": "viser, rerun --rerun-serve: web page port on 127.0.0.1"})
    speed: float = field(default=1.0, metadata={"help": "viser: at most this x real time; 0: unpaced"})
    linger: float = field(default=math.inf, metadata={"help": "[s] viser, --rerun-serve: served after; inf: Ctrl-C"})
    rerun_serve: bool = field(default=False, metadata={"help": "rerun: also serve live (web viewer + gRPC)"})
    grpc_port: int = field(default=9876, metadata={"help": "rerun --rerun-serve: gRPC server port on 127.0.0.1"})


def parse_args(argv: list[str] | None = None) -> PlayArgs:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = {"int": int, "float": float, "float | None": float, "int | None": int, "Path": Path, "Path | None": Path}
    for f in dataclasses.fields(PlayArgs):
        kind = kinds.get(str(f.type), str)
        if f.name == "controller":
            parser.add_argument("controller", nargs="?", default=None, help=f.metadata["help"])
        elif str(f.type) == "bool":
            parser.add_argument(f"--{f.name.replace('_', '-')}", action="store_true", help=f.metadata["help"])
        else:
            parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=f.default, help=f.metadata["help"])
    return PlayArgs(**vars(parser.parse_args(argv)))


def fail(message: str) -> int:
    print(f"play.py: error: {message}", file=sys.stderr)
    return 2


def make_sink(args: PlayArgs):
    out = Path(args.out)
    if args.viewer == "usd":
        return UsdRecorder(out / OUTPUTS["usd"], spacing=args.spacing, thrust_scale=args.thrust_scale)
    if args.viewer == "file":
        return FileRecorder(out / OUTPUTS["file"])
    if args.viewer == "rerun":
        return RerunRecorder(out / OUTPUTS["rerun"], serve=args.rerun_serve, web_port=args.port,
                             grpc_port=args.grpc_port, linger=args.linger, thrust_scale=args.thrust_scale)  # fmt: skip
    from dbee.viewing.browser import ViserView

    return ViserView(port=args.port, speed=args.speed, linger=args.linger, thrust_scale=args.thrust_scale)


def check(args: PlayArgs) -> str | None:
    """What is wrong with ``args``, or None."""
    if args.viewer not in VIEWERS:
        return f"--viewer {args.viewer!r}: choose one of {VIEWERS}"
    if args.rerun_serve and args.viewer != "rerun":
        return "--rerun-serve goes with --viewer rerun"
    if args.rerun_serve and args.port == args.grpc_port:
        return f"--port and --grpc-port must differ (both {args.port})"
    if args.replay is not None:
        if args.controller is not None:
            return "give either a CONTROLLER or --replay RECORDING, not both"
        if args.viewer == "file":
            return "--replay shows a recording: use --viewer usd, viser or rerun"
        if not Path(args.replay).is_file():
            return f"--replay {args.replay}: recording not found (make one with --viewer file)"
        return None
    if args.controller is None:
        return (
            "give a CONTROLLER (decoupled, random, constant:a1,...,a6, policy.pt or policy.onnx) or --replay RECORDING"
        )
    if not is_builtin_controller(args.controller) and not Path(args.controller).is_file():
        return (f"{args.controller}: no such policy file "
                "(give decoupled, random, constant:..., a policy.pt or a policy.onnx)")  # fmt: skip
    if args.terrain not in TERRAINS:
        return f"--terrain {args.terrain!r}: choose one of {TERRAINS}"
    if args.worlds < 1 or args.max_steps < 1:
        return "--worlds and --max-steps must be at least 1"
    if args.world >= args.worlds:
        return f"--world {args.world}: the run has worlds 0..{args.worlds - 1}"
    if args.spacing < 0.0 or args.thrust_scale <= 0.0 or args.speed < 0.0 or args.linger < 0.0:
        return "--spacing, --speed and --linger must be >= 0 and --thrust-scale > 0"
    return None


def main(args: PlayArgs) -> int:
    problem = check(args)
    if problem:
        return fail(problem)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        sink = make_sink(args)
    except (ImportError, ValueError) as error:
        return fail(str(error))
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(args).items()}
    if args.replay is not None:
        worlds = None if args.world < 0 else [args.world]
        try:
            result = replay(Path(args.replay), [sink], worlds)
        except (ValueError, FileNotFoundError) as error:
            return fail(str(error))
        report = {"args": config, "replay": str(Path(args.replay).resolve()), "frames": result.frames}
    else:
        goal = args.goal_distance if args.goal_distance is not None else DEFAULT_GOAL_DISTANCE[args.terrain]
        cfg = StairTaskConfig(world_count=args.worlds, device=args.device, seed=args.seed, terrain=args.terrain,
                              stair_height=args.stair_height, goal_distance=goal, terrain_curriculum=False,
                              randomization=args.randomization, observation=args.observation,
                              terrain_dir=out / "terrain")  # fmt: skip
        task = StairTask(cfg)
        try:
            set_levels(task, args.level)
            controller, description = make_controller(
                args.controller, task.layout, task.world_count, task.obs_t.device, args.seed, args.decoupled_preset
            )
        except (PolicyLoadError, ValueError, FileNotFoundError) as error:
            return fail(str(error))
        info = {"controller": description["name"], "terrain": args.terrain, "level": args.level}
        scene = make_scene(task, select_worlds(args.world, args.worlds), info)
        result = run(task, controller, [sink], args.max_steps, scene)
        report = {**provenance(task.device), "args": config, "controller": description, "task": cfg.to_dict(),
                  "frames": result.frames, "end_reason": result.end_reason}  # fmt: skip
    if args.viewer in OUTPUTS:
        report["output"] = str((out / OUTPUTS[args.viewer]).resolve())
    write_json_atomic(out / "play.json", report)
    where = report.get("output", f"http://127.0.0.1:{args.port}")
    print(f"[play] {result.frames} frames -> {where}; worlds ended: {report.get('end_reason', 'replayed')}")
    return 0


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse_args()))
