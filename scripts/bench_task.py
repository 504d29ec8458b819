"""Task throughput: control steps/s of the full stair-task step next to the bare simulator on the same terrain.

    python scripts/bench_task.py --device cuda --worlds 4096 16384 --json runs/bench_task_gpu.json
    python scripts/bench_task.py --device cpu --worlds 64 --control-steps 5

Per world count: (1) the bare :class:`dbee.sim.Simulator` on the task's terrain (physics substeps and
actuator kernels only), (2) :meth:`StairTask.step` with random actions (physics + goal, strike, reward,
bookkeeping, resets with domain randomisation, contact flags, height scan, observation), with and without
the per-step host check that actions are finite. The difference is the task layer's cost.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import warp as wp
from dbee.tasks.stair import StairTask, StairTaskConfig

from dbee.provenance import gpu_memory_mib, record
from dbee.sim import SimConfig, Simulator


@dataclass(frozen=True)
class Args:
    device: str = "cpu"
    worlds: tuple[int, ...] = (64,)
    control_steps: int = 50
    terrain: str = "pyramid"
    time_budget: float = 120.0  # [s] per case: fewer timed steps when one step is slow
    json: Path | None = None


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
    task = StairTask(StairTaskConfig(world_count=worlds, device=args.device, terrain=args.terrain))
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
    held = gpu_memory_mib(device)
    sim = Simulator(SimConfig(world_count=worlds, device=args.device, terrain=terrain))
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


def main(args: Args) -> list[dict]:
    head = record(args.device)
    rows = []
    for worlds in args.worlds:
        for row in run_case(worlds, args):
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"\n{head['device']}, {head['date']}, commit {head['commit']}, warp {head['warp']}, terrain {args.terrain}\n")
    print("| case | worlds | s / control step | world control steps/s | × bare | GPU MiB held |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        mem = "-" if r["gpu_mem_MiB"] is None else f"{r['gpu_mem_MiB']:.0f}"
        print(f"| {r['case']} | {r['worlds']} | {r['s_per_control_step']:.4g} | "
              f"{r['world_control_steps_per_s']:.4g} | {r['vs_bare']:.2f} | {mem} |")  # fmt: skip
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
        tmp.write_text(json.dumps({**head, "config": config, "rows": rows}, indent=2))
        os.replace(tmp, args.json)
    return rows


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=d.device)
    p.add_argument("--worlds", type=int, nargs="+", default=list(d.worlds))
    p.add_argument("--control-steps", type=int, default=d.control_steps)
    p.add_argument("--terrain", default=d.terrain)
    p.add_argument("--time-budget", type=float, default=d.time_budget)
    p.add_argument("--json", type=Path, default=d.json)
    a = p.parse_args(argv)
    return Args(a.device, tuple(a.worlds), a.control_steps, a.terrain, a.time_budget, a.json)


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    main(parse())
