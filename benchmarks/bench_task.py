"""Task throughput: control steps/s of the full stair-task step next to the bare simulator on the same terrain.

    python benchmarks/bench_task.py --device cuda --worlds 4096 16384 --json runs/bench_task_gpu.json
    python benchmarks/bench_task.py --device cpu --worlds 64 --control-steps 5

Per world count: (1) the bare :class:`dbee.sim.Simulator` on the task's terrain (physics substeps and
actuator kernels only), (2) :meth:`StairTask.step` with random actions (physics + goal, strike, reward,
bookkeeping, resets with domain randomisation, contact flags, height scan, observation), with and without
the per-step host check that actions are finite. The difference is the task layer's cost.

``--layouts`` (issue 38) replaces those rows with the terrain layouts side by side, per world count: the task on the
shared pyramid grid in world -1 at each ``--grid-scales`` multiple of its size (terrain_variations x the scale: 1, 2,
4 give 16, 32, 64 tiles), the task on the per-world pyramid (``StairTaskConfig.terrain_layout = "per_world"``, one
tile per world), the per-world grid (``"per_world_grid"``: the grid's levels, each world holding its level's tile) at
each grid scale, each under every ``--broadphases`` entry (``default``: MuJoCo-Warp's own choice; broadphases other
than the default only at grid scale 1), and with ``--flat-bare`` the bare simulator on flat ground. Every row names
its static boxes and MuJoCo-Warp's candidate pairs per world (``dbee.sim.mujoco_contact_pairs``) and ``vs_bare``, its
time per control step over the flat bare simulator's (> 1: slower). The issue's GPU rows, one call:

    python benchmarks/bench_task.py --device cuda --worlds 4096 16384 --layouts shared_grid per_world per_world_grid \
        --grid-scales 1 2 4 --flat-bare --control-steps 30 --time-budget 8 --json runs/bench_terrain_gpu.json

``--differentiable-horizon H`` adds the closed-loop differentiable task (``dbee.tasks.differentiable``, single
stair) on each of ``--differentiable-solvers`` (fused at 1e-3 s, the default; semi_implicit at 5e-5 s): windows of H
control steps with a small MLP policy in the loop, forward only and forward + backward of the summed reward, per
control step, and the device memory the window's tapes hold (what SHAC and refinement pay per iteration). Each
window step replays as graphs (the task's default); ``--differentiable-eager`` also times eager launches, for the
speed-up.

    python benchmarks/bench_task.py --device cuda --worlds 4096 --differentiable-horizon 8 \
        --differentiable-worlds 1024 4096 --differentiable-solvers fused semi_implicit
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import warp as wp
from dbee.tasks.differentiable import DIFFERENTIABLE_SOLVER_DT
from dbee.tasks.stair import TERRAIN_LAYOUTS, StairTask, StairTaskConfig

from dbee.atomic import write_text_atomic
from dbee.provenance import gpu_memory_mib, record
from dbee.sim import MUJOCO_BROADPHASES, SimConfig, Simulator, mujoco_contact_pairs


@dataclass(frozen=True)
class Args:
    device: str = "cpu"
    worlds: tuple[int, ...] = (64,)
    control_steps: int = 50
    terrain: str = "pyramid"
    time_budget: float = 120.0  # [s] per case: fewer timed steps when one step is slow
    json: Path | None = None
    differentiable_horizon: int = 0  # [control steps] 0: skip the differentiable task
    differentiable_worlds: tuple[int, ...] = (1,)
    differentiable_windows: int = 2  # timed windows per case (after the compile and capture windows)
    differentiable_eager: bool = False  # also time the eager (uncaptured) launches, for the speed-up
    task_eager: bool = False  # also time the task stepped eagerly (no CUDA or CPU graph), for the speed-up
    asset: Path | None = None  # the robot (None: the shipped one, the paper's robot); e.g. assets/doublebee_5in/...
    layouts: tuple[str, ...] = ()  # StairTaskConfig.terrain_layout values to compare (issue 38); (): the rows above
    grid_scales: tuple[int, ...] = (1,)  # [-] shared grid sizes: terrain_variations times each
    broadphases: tuple[str, ...] = ("default",)  # "default" (MuJoCo-Warp's choice) or dbee.sim.MUJOCO_BROADPHASES
    flat_bare: bool = False  # with --layouts: also the bare simulator on flat ground (the reference row)
    differentiable_solvers: tuple[str, ...] = ("fused",)  # DifferentiableTaskConfig.solver, each at its own dt


def asset_kw(args: Args) -> dict:
    """SimConfig's asset argument: only where one was given (the default stays SimConfig's)."""
    return {} if args.asset is None else {"asset": args.asset}


def _time(step, steps: int, device, budget: float) -> tuple[float, int, float]:
    started = time.perf_counter()
    step()  # compile + capture
    step()
    wp.synchronize_device(device)
    warmup = time.perf_counter() - started
    started = time.perf_counter()
    step()
    wp.synchronize_device(device)
    one = time.perf_counter() - started
    steps = max(1, min(steps, int(budget / max(one, 1e-6))))
    started = time.perf_counter()
    for _ in range(steps):
        step()
    wp.synchronize_device(device)
    return (time.perf_counter() - started) / steps, steps, warmup


def run_case(worlds: int, args: Args) -> list[dict]:
    rows = []
    device = wp.get_device(args.device)
    held = gpu_memory_mib(device)
    task = StairTask(StairTaskConfig(world_count=worlds, device=args.device, terrain=args.terrain, asset=args.asset))
    task_mem = None if held is None else gpu_memory_mib(device) - held
    generator = torch.Generator(device=task.obs_t.device).manual_seed(0)
    actions = torch.rand(worlds, 6, generator=generator, device=task.obs_t.device) * 2 - 1
    for validate in (True, False):
        task.validate_actions = validate
        step = functools.partial(task.step, actions)
        seconds, steps, warmup = _time(step, args.control_steps, device, args.time_budget)
        rows.append(dict(case="task" + ("" if validate else " (no action check)"), worlds=worlds,
                         s_per_control_step=seconds, world_control_steps_per_s=worlds / seconds, timed_steps=steps,
                         warmup_s=warmup, gpu_mem_MiB=task_mem))  # fmt: skip
    terrain = task.terrain_path
    del task
    gc.collect()
    if args.task_eager:
        eager = StairTask(StairTaskConfig(world_count=worlds, device=args.device, terrain=args.terrain,
                                          asset=args.asset, use_cuda_graph=False, use_cpu_graph=False))  # fmt: skip
        seconds, steps, warmup = _time(functools.partial(eager.step, actions), args.control_steps, device,
                                       args.time_budget)  # fmt: skip
        rows.append(dict(case="task (eager)", worlds=worlds, s_per_control_step=seconds,
                         world_control_steps_per_s=worlds / seconds, timed_steps=steps, warmup_s=warmup,
                         gpu_mem_MiB=task_mem))  # fmt: skip
        del eager
        gc.collect()
    held = gpu_memory_mib(device)
    sim = Simulator(SimConfig(world_count=worlds, device=args.device, terrain=terrain, **asset_kw(args)))
    seconds, steps, warmup = _time(sim.step, args.control_steps, device, args.time_budget)
    rows.append(dict(case="bare simulator", worlds=worlds, s_per_control_step=seconds,
                     world_control_steps_per_s=worlds / seconds, timed_steps=steps, warmup_s=warmup,
                     gpu_mem_MiB=None if held is None else gpu_memory_mib(device) - held))  # fmt: skip
    del sim
    gc.collect()
    bare = rows[-1]["s_per_control_step"]
    for row in rows:
        row["vs_bare"] = row["s_per_control_step"] / bare
    return rows


def _timed_row(case: str, worlds: int, step, args: Args, device, memory: float | None, extra: dict) -> dict:
    seconds, steps, warmup = _time(step, args.control_steps, device, args.time_budget)
    return dict(case=case, worlds=worlds, s_per_control_step=seconds, world_control_steps_per_s=worlds / seconds,
                timed_steps=steps, warmup_s=warmup, gpu_mem_MiB=memory, **extra)  # fmt: skip


def run_layouts(worlds: int, args: Args) -> list[dict]:
    """Issue 38's rows at ``worlds``: the task per terrain layout, grid scale and broadphase, and the bare simulator on
    flat ground; ``vs_bare`` is each row's time per control step over the flat bare simulator's (NaN without it)."""
    device = wp.get_device(args.device)
    base = StairTaskConfig()
    cases = []
    for broadphase in args.broadphases:
        for layout in args.layouts:  # the grids at every scale (default broadphase), the lone tile once
            grid = layout != "per_world"
            cases += [(layout, scale, broadphase) for scale in (args.grid_scales if grid and broadphase == "default"
                                                                else (1,))]  # fmt: skip
    rows = []
    for layout, scale, broadphase in cases:
        held = gpu_memory_mib(device)
        cfg = StairTaskConfig(world_count=worlds, device=args.device, terrain=args.terrain, asset=args.asset,
                              terrain_layout=layout, terrain_variations=base.terrain_variations * scale,
                              mujoco_broadphase=None if broadphase == "default" else broadphase)  # fmt: skip
        task = StairTask(cfg)
        memory = None if held is None else gpu_memory_mib(device) - held
        pairs = mujoco_contact_pairs(task.sim)
        extra = dict(layout=layout, grid_scale=scale if layout != "per_world" else None,
                     broadphase=pairs["broadphase"], boxes_per_world=pairs["static_geoms"],
                     pairs_per_world=pairs["pairs"])  # fmt: skip
        generator = torch.Generator(device=task.obs_t.device).manual_seed(0)
        actions = torch.rand(worlds, 6, generator=generator, device=task.obs_t.device) * 2 - 1
        for validate in (True, False):
            task.validate_actions = validate
            name = f"task {layout}" + (f" x{scale}" if layout != "per_world" else "") + f" {pairs['broadphase']}"
            rows.append(_timed_row(name + ("" if validate else " (no action check)"), worlds,
                                   functools.partial(task.step, actions), args, device, memory, extra))  # fmt: skip
        del task
        gc.collect()
    if args.flat_bare:
        held = gpu_memory_mib(device)
        sim = Simulator(SimConfig(world_count=worlds, device=args.device, **asset_kw(args)))
        memory = None if held is None else gpu_memory_mib(device) - held
        pairs = mujoco_contact_pairs(sim)
        extra = dict(layout="flat", grid_scale=None, broadphase=pairs["broadphase"], boxes_per_world=0,
                     pairs_per_world=pairs["pairs"])  # fmt: skip
        rows.append(_timed_row("bare simulator, flat ground", worlds, sim.step, args, device, memory, extra))
        del sim
        gc.collect()
    flat = rows[-1]["s_per_control_step"] if args.flat_bare else math.nan
    for row in rows:
        row["vs_bare"] = row["s_per_control_step"] / flat
    return rows


def run_differentiable(worlds: int, args: Args, capture: bool, solver: str) -> list[dict]:
    """Windows of the closed-loop differentiable task on ``solver`` (DifferentiableTaskConfig.solver, at its own
    physics step): forward, and forward + backward, per control step, with each window step replayed as graphs
    (``capture``) or launched eagerly."""
    from dbee.tasks.differentiable import DifferentiableStairTask, DifferentiableTaskConfig

    device = wp.get_device(args.device)
    task = DifferentiableStairTask(DifferentiableTaskConfig(
        task=StairTaskConfig(terrain="single_stair", world_count=worlds, device=args.device, asset=args.asset),
        capture_graphs=capture, solver=solver))  # fmt: skip
    policy = torch.nn.Sequential(torch.nn.Linear(task.observation_size, 64), torch.nn.ELU(),
                                 torch.nn.Linear(64, 6)).to(task.torch_device)  # fmt: skip
    task.reset()
    horizon = args.differentiable_horizon

    def window(backward: bool) -> float | None:
        obs, total = task.cut(), 0.0
        for _ in range(horizon):
            obs, reward, alive = task.step(0.3 * torch.tanh(policy(obs)) + 0.2)
            total = total + (reward * alive).sum()
        held = gpu_memory_mib(device)
        if backward:
            total.backward()
        wp.synchronize_device(device)
        return held

    started = time.perf_counter()
    for _ in range(2 if capture else 1):  # compile; with capture, the second window records the graphs
        window(True)
    warmup = time.perf_counter() - started
    mode = "graphs" if capture else "eager"
    rows = []
    for backward in (False, True):
        before = gpu_memory_mib(device)
        started = time.perf_counter()
        held = [window(backward) for _ in range(args.differentiable_windows)][-1]
        seconds = (time.perf_counter() - started) / (horizon * args.differentiable_windows)
        name = f"differentiable {solver} {'forward+backward' if backward else 'forward'} ({mode})"
        rows.append(dict(case=name, worlds=worlds, s_per_control_step=seconds,
                         world_control_steps_per_s=worlds / seconds, timed_steps=horizon * args.differentiable_windows,
                         warmup_s=warmup, graph_setup_s=task.graph_setup_seconds(), physics_dt=task.cfg.step_dt,
                         gpu_mem_MiB=None if held is None else held - before,
                         vs_bare=math.nan))  # fmt: skip
    return rows


def main(args: Args) -> list[dict]:
    head = record(args.device)
    rows = []
    for worlds in args.worlds:
        for row in run_layouts(worlds, args) if args.layouts else run_case(worlds, args):
            rows.append(row)
            print(json.dumps(row), flush=True)
    for worlds in args.differentiable_worlds if args.differentiable_horizon > 0 else ():
        for solver in args.differentiable_solvers:
            for capture in (True, False) if args.differentiable_eager else (True,):
                for row in run_differentiable(worlds, args, capture, solver):
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    print(f"\n{head['device']}, {head['date']}, commit {head['commit']}, warp {head['warp']}, terrain {args.terrain}\n")
    versus = "× flat bare" if args.layouts else "× bare"
    print(
        f"| case | worlds | boxes / world | pairs / world | s / control step | world control steps/s | {versus} "
        "| GPU MiB held |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        mem = "-" if r["gpu_mem_MiB"] is None else f"{r['gpu_mem_MiB']:.0f}"
        vs = "-" if math.isnan(r["vs_bare"]) else f"{r['vs_bare']:.2f}"
        print(f"| {r['case']} | {r['worlds']} | {r.get('boxes_per_world', '-')} | {r.get('pairs_per_world', '-')} | "
              f"{r['s_per_control_step']:.4g} | {r['world_control_steps_per_s']:.4g} | {vs} | {mem} |")  # fmt: skip
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
        write_text_atomic(args.json, json.dumps({**head, "config": config, "rows": rows}, indent=2))
    return rows


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=d.device)
    p.add_argument("--worlds", type=int, nargs="*", default=list(d.worlds), help="task cases (none: skip them)")
    p.add_argument("--control-steps", type=int, default=d.control_steps)
    p.add_argument("--terrain", default=d.terrain)
    p.add_argument("--time-budget", type=float, default=d.time_budget)
    p.add_argument("--json", type=Path, default=d.json)
    p.add_argument("--differentiable-horizon", type=int, default=d.differentiable_horizon)
    p.add_argument("--differentiable-worlds", type=int, nargs="+", default=list(d.differentiable_worlds))
    p.add_argument("--differentiable-windows", type=int, default=d.differentiable_windows)
    p.add_argument(
        "--differentiable-solvers",
        nargs="+",
        default=list(d.differentiable_solvers),
        choices=tuple(DIFFERENTIABLE_SOLVER_DT),
        help="the differentiable task's solvers, each at its dt",
    )
    p.add_argument("--differentiable-eager", action="store_true", help="also time eager launches (no graphs)")
    p.add_argument("--task-eager", action="store_true", help="also time the task stepped eagerly (no graph)")
    p.add_argument("--asset", type=Path, default=None, help="robot USD (default: the shipped paper's robot)")
    p.add_argument("--layouts", nargs="*", default=list(d.layouts), choices=TERRAIN_LAYOUTS,
                   help="compare these terrain layouts (issue 38) instead of the task/bare rows")  # fmt: skip
    p.add_argument("--grid-scales", type=int, nargs="+", default=list(d.grid_scales),
                   help="shared grid sizes, terrain_variations times each (1 2 4: 16, 32, 64 tiles)")  # fmt: skip
    p.add_argument("--broadphases", nargs="+", default=list(d.broadphases), choices=("default", *MUJOCO_BROADPHASES),
                   help="MuJoCo-Warp broadphases of the layout rows (others than default: grid scale 1)")  # fmt: skip
    p.add_argument("--flat-bare", action="store_true", help="with --layouts: the bare simulator on flat ground too")
    a = p.parse_args(argv)
    if min(a.grid_scales) < 1:
        p.error(f"--grid-scales {a.grid_scales}: each must be a whole multiple >= 1")
    if (a.flat_bare or a.grid_scales != list(d.grid_scales) or a.broadphases != list(d.broadphases)) and not a.layouts:
        p.error("--flat-bare, --grid-scales and --broadphases apply to the --layouts rows: name the layouts")
    return Args(a.device, tuple(a.worlds), a.control_steps, a.terrain, a.time_budget, a.json,
                a.differentiable_horizon, tuple(a.differentiable_worlds), a.differentiable_windows,
                a.differentiable_eager, a.task_eager, a.asset, tuple(a.layouts), tuple(a.grid_scales),
                tuple(a.broadphases), a.flat_bare, tuple(a.differentiable_solvers))  # fmt: skip


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    main(parse())
