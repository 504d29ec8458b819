"""Simulator throughput: physics and 50 Hz control steps/s per solver and world count, graph capture on/off,
the GPU memory each case holds, and the forward+backward cost of a differentiable horizon.

    python benchmarks/bench_sim.py --device cpu --worlds 1 64 1024 --json runs/bench_cpu.json
    python benchmarks/bench_sim.py --device cuda --worlds 1024 4096 16384 65536 --json runs/bench_gpu.json

Each (solver, worlds) case builds its own simulator on the shipped asset, drives every world on its
wheels with a tilt sweep and rotors at 1300 µs (all actuator kernels active, wheel-ground contact),
warms up (compile, graph capture), then times ``--control-steps`` control steps.
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import warp as wp

from dbee.actuation import rotor_speed_for_pwm
from dbee.atomic import write_text_atomic
from dbee.provenance import git_commit, gpu_memory_mib
from dbee.sim import SOLVERS, SimConfig, Simulator

DEFAULT_DT = {"featherstone": 5e-4, "semi_implicit": 5e-5, "mujoco": 1e-3}  # [s], see docs/design.md


@dataclass(frozen=True)
class Args:
    device: str = "cpu"
    worlds: tuple[int, ...] = (1, 64, 1024)
    solvers: tuple[str, ...] = ("mujoco", "featherstone", "semi_implicit")
    control_steps: int = 10
    graph: tuple[bool, ...] = (True, False)  # graph capture on/off (CUDA only; CPU runs eager)
    grad_worlds: tuple[int, ...] = (1,)
    grad_control_steps: int = 1  # horizon of the differentiable case [control steps]
    time_budget: float = 240.0  # [s] per case: fewer timed steps when one step is slow
    json: Path | None = None


def _command(sim: Simulator) -> np.ndarray:
    w = float(rotor_speed_for_pwm(1300.0, sim.robot))
    cmd = np.zeros((sim.world_count, 6), np.float32)
    cmd[:, 0:2] = (w, -w)
    cmd[:, 2:4] = 20.0
    cmd[:, 4:6] = np.linspace(-0.5, 0.5, sim.world_count)[:, None]
    return cmd


def _held_since(device, before: float | None) -> float | None:
    now = gpu_memory_mib(device)
    return None if now is None or before is None else now - before


def forward_case(solver: str, worlds: int, graph: bool, args: Args) -> dict:
    dt = DEFAULT_DT[solver]
    held_before = gpu_memory_mib(wp.get_device(args.device))
    sim = Simulator(
        SimConfig(world_count=worlds, device=args.device, solver=solver, physics_dt=dt, use_cuda_graph=graph)
    )
    sim.set_command(_command(sim))
    started = time.perf_counter()
    sim.step()  # compile + capture
    wp.synchronize_device(sim.device)
    warmup = time.perf_counter() - started
    sim.step()
    wp.synchronize_device(sim.device)
    one = time.perf_counter() - started - warmup
    steps = max(1, min(args.control_steps, int(args.time_budget / max(one, 1e-6))))
    started = time.perf_counter()
    for _ in range(steps):
        sim.step()
    wp.synchronize_device(sim.device)
    elapsed = time.perf_counter() - started
    sim.check_finite()
    row = {
        "solver": solver,
        "physics_dt": dt,
        "worlds": worlds,
        "graph": bool(graph and sim.device.is_cuda),
        "timed_control_steps": steps,
        "s_per_control_step": elapsed / steps,
        "physics_steps_per_s": steps * sim.decimation / elapsed,
        "world_physics_steps_per_s": steps * sim.decimation * worlds / elapsed,
        "world_control_steps_per_s": steps * worlds / elapsed,
        "warmup_s": warmup,
        "gpu_mem_MiB": _held_since(sim.device, held_before),
    }
    del sim
    gc.collect()
    return row


@wp.kernel
def _sum_x(body_q: wp.array(dtype=wp.transform), base: wp.array(dtype=int), loss: wp.array(dtype=float)):
    w = wp.tid()
    wp.atomic_add(loss, 0, wp.transform_get_translation(body_q[base[w]])[0])


def gradient_case(worlds: int, args: Args) -> dict:
    cfg = SimConfig.for_gradients(world_count=worlds, device=args.device)
    held_before = gpu_memory_mib(wp.get_device(args.device))
    sim = Simulator(cfg)
    cmd = _command(sim)

    def once() -> float:
        cmds = [
            wp.array(cmd, dtype=float, device=sim.device, requires_grad=True) for _ in range(args.grad_control_steps)
        ]
        loss = wp.zeros(1, dtype=float, device=sim.device, requires_grad=True)
        tape = wp.Tape()
        started = time.perf_counter()
        with tape:
            states = sim.rollout(cmds)
            wp.launch(
                _sum_x,
                worlds,
                inputs=[states[-1].physics.body_q, sim.index.base_body],
                outputs=[loss],
                device=sim.device,
            )
        wp.synchronize_device(sim.device)
        forward = time.perf_counter() - started
        tape.backward(loss)
        wp.synchronize_device(sim.device)
        total = time.perf_counter() - started
        finite = bool(np.isfinite(cmds[0].grad.numpy()).all())
        tape.reset()
        return forward, total, finite

    once()  # compile
    forward, total, finite = once()
    horizon = args.grad_control_steps * sim.decimation
    return {
        "solver": cfg.solver,
        "physics_dt": cfg.physics_dt,
        "worlds": worlds,
        "horizon_physics_steps": horizon,
        "forward_s": forward,
        "forward_backward_s": total,
        "backward_over_forward": (total - forward) / forward,
        "gradient_finite": finite,
        "gpu_mem_MiB": _held_since(sim.device, held_before),
    }


def to_markdown(result: dict) -> str:
    """The result as the tables docs/notebook/2026-12-24.md holds."""
    lines = [f"{result['device']}, {result['date']}, commit {result['commit']}, warp {result['warp']}"]
    if result["forward"]:
        lines += [
            "",
            "| solver | dt [s] | worlds | graph | s / control step | world control steps/s | world physics steps/s "
            "| GPU MiB held |",
            "|---|---|---|---|---|---|---|---|",
        ]
    for r in result["forward"]:
        if "error" in r:
            lines.append(f"| {r['solver']} | | {r['worlds']} | {r['graph']} | error: {r['error'][:80]} | | | |")
            continue
        mem = "" if r["gpu_mem_MiB"] is None else f"{r['gpu_mem_MiB']:.0f}"
        lines.append(
            f"| {r['solver']} | {r['physics_dt']:g} | {r['worlds']} | {r['graph']} | {r['s_per_control_step']:.4g} "
            f"| {r['world_control_steps_per_s']:.4g} | {r['world_physics_steps_per_s']:.4g} | {mem} |"
        )
    if result["gradient"]:
        lines += [
            "",
            "| solver | dt [s] | worlds | horizon [physics steps] | forward [s] | forward+backward [s] "
            "| GPU MiB held |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in result["gradient"]:
            if "error" in r:
                lines.append(f"| | | {r['worlds']} | error: {r['error'][:80]} | | | |")
                continue
            mem = "" if r["gpu_mem_MiB"] is None else f"{r['gpu_mem_MiB']:.0f}"
            lines.append(
                f"| {r['solver']} | {r['physics_dt']:g} | {r['worlds']} | {r['horizon_physics_steps']} "
                f"| {r['forward_s']:.4g} | {r['forward_backward_s']:.4g} | {mem} |"
            )
    return "\n".join(lines)


def main(args: Args) -> dict:
    wp.config.log_level = wp.LOG_WARNING  # no per-module load lines
    device = wp.get_device(args.device)
    result = {
        "date": time.strftime("%Y-%m-%d"),
        "commit": git_commit(),
        "device": device.name if device.is_cuda else "cpu",
        "warp": wp.__version__,
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()},
        "forward": [],
        "gradient": [],
        "complete": False,  # True once every case ran: the file is rewritten after each row, so a run cut off
        # by a time limit keeps the rows it measured
    }

    def save() -> None:
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(args.json, json.dumps(result, indent=2))

    graphs = args.graph if device.is_cuda else (False,)
    for solver in args.solvers:
        if solver not in SOLVERS:
            raise SystemExit(f"--solvers: unknown solver {solver!r}; choose from {SOLVERS}")
        for worlds in args.worlds:
            for graph in graphs:
                try:
                    row = forward_case(solver, worlds, graph, args)
                except Exception as exc:  # a case that cannot run (e.g. out of memory) is reported, not hidden
                    row = {"solver": solver, "worlds": worlds, "graph": graph, "error": f"{type(exc).__name__}: {exc}"}
                result["forward"].append(row)
                print(json.dumps(row), flush=True)
                save()
    for worlds in args.grad_worlds:
        try:
            row = gradient_case(worlds, args)
        except Exception as exc:
            row = {"worlds": worlds, "error": f"{type(exc).__name__}: {exc}"}
        result["gradient"].append(row)
        print(json.dumps(row), flush=True)
        save()
    result["complete"] = True
    save()
    print(to_markdown(result))
    return result


def parse(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default=Args.device, help="cpu or cuda")
    parser.add_argument("--worlds", type=int, nargs="*", default=list(Args.worlds), help="none: gradient rows only")
    parser.add_argument("--solvers", nargs="+", default=list(Args.solvers))
    parser.add_argument("--control-steps", type=int, default=Args.control_steps)
    parser.add_argument("--no-graph", action="store_true", help="only eager stepping")
    parser.add_argument("--graph-only", action="store_true", help="only graph-captured stepping")
    parser.add_argument("--grad-worlds", type=int, nargs="*", default=list(Args.grad_worlds))
    parser.add_argument("--grad-control-steps", type=int, default=Args.grad_control_steps)
    parser.add_argument("--time-budget", type=float, default=Args.time_budget)
    parser.add_argument("--json", type=Path, default=None)
    ns = parser.parse_args(argv)
    graph = (False,) if ns.no_graph else (True,) if ns.graph_only else (True, False)
    return Args(
        device=ns.device,
        worlds=tuple(ns.worlds),
        solvers=tuple(ns.solvers),
        control_steps=ns.control_steps,
        graph=graph,
        grad_worlds=tuple(ns.grad_worlds),
        grad_control_steps=ns.grad_control_steps,
        time_budget=ns.time_budget,
        json=ns.json,
    )


if __name__ == "__main__":
    main(parse())
