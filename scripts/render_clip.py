"""Render a GIF of a controller in the stair task, headless and without a GPU (for the docs).

    python scripts/render_clip.py runs/ppo_hybrid/policy.pt --terrain pyramid --level 7 --out docs/clip_pyramid.gif
    python scripts/render_clip.py runs/ppo_hybrid/policy.pt --terrain gap8 --out docs/clip_gap8.gif

Runs one world's first episode (domain randomisation off, the evaluation's goal distance: 4 m on the
pyramid, 2 m on the stairs) and draws it with dbee.viewing.clip: an orthographic software renderer in
matplotlib (painter's algorithm over the model's collision shapes), a fixed camera side-on to the
direction of travel, rotor thrust as orange arrows, by default at half speed. CONTROLLER is as for
scripts/play.py. Exit status 0 when written, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import warp as wp
from dbee.tasks.stair import TERRAINS, StairTask, StairTaskConfig

from dbee.evaluation import DEFAULT_GOAL_DISTANCE, PolicyLoadError, make_controller
from dbee.viewing.clip import ClipRecorder, ClipStyle
from dbee.viewing.frames import make_scene, run, set_levels

LEVEL_NAMES = "pyramid levels 0-7 (step 1.2 to 12.9 cm)"


@dataclass(frozen=True)
class ClipArgs:
    """The command line, one field per flag; ``controller`` is positional."""

    controller: str = field(default="runs/ppo_hybrid/policy.pt", metadata={"help": "as for scripts/play.py"})
    terrain: str = field(default="gap8", metadata={"help": f"one of {', '.join(TERRAINS)}"})
    level: int | None = field(default=None, metadata={"help": f"{LEVEL_NAMES}; default the hardest"})
    out: Path = field(default=Path("runs/clip.gif"), metadata={"help": "the GIF to write"})
    max_steps: int = field(default=500, metadata={"help": "[control steps] at most (50 Hz)"})
    seed: int = field(default=0, metadata={"help": "task seed (terrain micro-geometry, spawn yaw)"})
    device: str = field(default="cpu", metadata={"help": "simulation device; rendering is on the CPU"})
    goal_distance: float | None = field(default=None, metadata={"help": "[m] default 2.0, 4.0 on the pyramid"})
    width: int = field(default=ClipStyle.width_px, metadata={"help": "[px]"})
    height: int = field(default=ClipStyle.height_px, metadata={"help": "[px]"})
    speed: float = field(default=ClipStyle.speed, metadata={"help": "playback speed relative to real time"})
    every: int = field(default=ClipStyle.every, metadata={"help": "[control steps] per GIF frame"})
    title: str | None = field(default=None, metadata={"help": "caption; default names controller and terrain"})


def parse_args(argv: list[str] | None = None) -> ClipArgs:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = {"int": int, "float": float, "float | None": float, "int | None": int, "Path": Path}
    for f in dataclasses.fields(ClipArgs):
        if f.name == "controller":
            parser.add_argument("controller", nargs="?", default=f.default, help=f.metadata["help"])
        else:
            kind = kinds.get(str(f.type), str)
            parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=f.default, help=f.metadata["help"])
    return ClipArgs(**vars(parser.parse_args(argv)))


def fail(message: str) -> int:
    print(f"render_clip.py: error: {message}", file=sys.stderr)
    return 2


def main(args: ClipArgs) -> int:
    if args.terrain not in TERRAINS:
        return fail(f"--terrain {args.terrain!r}: choose one of {TERRAINS}")
    if args.max_steps < 1 or args.every < 1 or args.width < 64 or args.height < 64 or args.speed <= 0.0:
        return fail("--max-steps and --every must be >= 1, --width/--height >= 64 px, --speed > 0")
    if Path(args.out).suffix.lower() != ".gif":
        return fail(f"--out {args.out}: the clip is a GIF; give a .gif name")
    started = time.monotonic()
    goal = args.goal_distance if args.goal_distance is not None else DEFAULT_GOAL_DISTANCE[args.terrain]
    cfg = StairTaskConfig(world_count=1, device=args.device, seed=args.seed, terrain=args.terrain, goal_distance=goal,
                          terrain_curriculum=False, randomization=0.0)  # fmt: skip
    task = StairTask(cfg)
    level = args.level if args.level is not None else task.level_count - 1
    try:
        set_levels(task, level)
        controller, description = make_controller(
            args.controller, task.layout, task.world_count, task.obs_t.device, args.seed
        )
    except (PolicyLoadError, ValueError, FileNotFoundError) as error:
        return fail(str(error))
    height_cm = task.level_step_height[level] * 100
    where = f"level {level}, {height_cm:.1f} cm steps" if task.level_count > 1 else f"{height_cm:.0f} cm step"
    name = Path(args.controller).parent.name if description["name"] in ("torchscript", "onnx") else description["name"]
    title = args.title or f"{name} on {args.terrain} ({where}), goal {goal:g} m"
    title += f" - {args.speed:g}x speed" if args.speed != 1.0 else ""
    style = ClipStyle(width_px=args.width, height_px=args.height, speed=args.speed, every=args.every)
    clip = ClipRecorder(Path(args.out), 0, title, style)
    result = run(task, controller, [clip], args.max_steps, make_scene(task))
    size = os.path.getsize(args.out)
    print(f"[render_clip] {args.out}: {clip.rendered} frames from {result.frames} control steps, "
          f"episode {result.end_reason[0]}, {size / 1e6:.2f} MB, {time.monotonic() - started:.0f} s")  # fmt: skip
    return 0


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse_args()))
