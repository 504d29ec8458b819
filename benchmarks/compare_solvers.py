"""Measure the solver choices the simulator's defaults rest on (docs/design.md, "Solver decision").

For each (solver, physics dt): forward stability and fidelity on the wheels (0.6 m/s drive for 1 s:
distance at 0.5 s and 1 s, wheel-speed mean and chatter; convergence is read across the dt rows), hover hold,
CPU cost per control step; for the differentiable solvers, the tape gradient of the base's travel
w.r.t. the wheel reference against central finite differences over growing horizons.

    python benchmarks/compare_solvers.py --json runs/compare_solvers.json
    python benchmarks/compare_solvers.py --asset assets/doublebee_5in/doublebee_5in.usda   # the decision's robot

docs/design.md's numbers were measured on the 5-inch robot, which rests on its wheels; the shipped robot (the
paper's, an inverted pendulum) topples under an open-loop drive, and its 0.51 N*m wheels saturate their PI loop
at the default 20 rad/s reference within a control step, so the travel's gradient there is exactly zero.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import warp as wp

from dbee.actuation import rotor_speed_for_pwm
from dbee.atomic import write_text_atomic
from dbee.sim import DEFAULT_ASSET, SimConfig, Simulator, read_base

FORWARD = (
    ("featherstone", 1e-3),
    ("featherstone", 5e-4),
    ("featherstone", 1e-4),
    ("semi_implicit", 1e-4),
    ("semi_implicit", 5e-5),
    ("mujoco", 2e-3),
    ("mujoco", 1e-3),
)
GRADIENT = (("featherstone", 5e-4), ("semi_implicit", 5e-5))


@dataclass(frozen=True)
class Args:
    json: Path = Path("runs/compare_solvers.json")
    device: str = "cpu"
    wheel_speed: float = 20.0  # [rad/s]
    drive_steps: int = 50  # control steps (1 s)
    gradient_horizons: tuple[int, ...] = (5, 25)  # control steps (0.1 s, 0.5 s)
    fd_step: float = 0.5  # [rad/s]
    forward: tuple[tuple[str, float], ...] = FORWARD  # (solver, physics dt [s]) cases
    gradient: tuple[tuple[str, float], ...] = GRADIENT
    asset: Path = DEFAULT_ASSET  # the robot USD (or an override layer)


def forward_case(solver: str, dt: float, args: Args) -> dict:
    sim = Simulator(SimConfig(world_count=1, device=args.device, solver=solver, physics_dt=dt, asset=args.asset))
    sim.set_command([0, 0, args.wheel_speed, args.wheel_speed, 0, 0])
    sim.step()  # compile outside the timing
    sim.reset()
    x, speed = [], []
    started = time.perf_counter()
    for _ in range(args.drive_steps):
        sim.set_command([0, 0, args.wheel_speed, args.wheel_speed, 0, 0])
        state = sim.step()
        x.append(float(read_base(sim, state).base_position[0, 0]))
        speed.append(state.actuators.wheel_speed.numpy()[0].copy())
    cost = (time.perf_counter() - started) / args.drive_steps
    speed = np.asarray(speed)[args.drive_steps // 2 :]
    w = float(rotor_speed_for_pwm(sim.robot.hover_pwm(), sim.robot))
    sim.reset(base_position=(0.0, 0.0, 0.5), command=[w, -w, 0, 0, 0, 0])
    z = []
    for _ in range(50):
        sim.set_command([w, -w, 0, 0, 0, 0])
        z.append(float(read_base(sim, sim.step()).base_position[0, 2]))
    finite = bool(np.isfinite(x).all() and np.isfinite(z).all())
    return {
        "solver": solver,
        "physics_dt": dt,
        "finite": finite,
        "x_0p5s_m": x[args.drive_steps // 2 - 1],
        "x_1s_m": x[-1],
        "wheel_speed_mean": speed.mean(0).round(3).tolist(),
        "wheel_speed_std": speed.std(0).round(3).tolist(),
        "hover_drift_1s_m": float(np.max(np.abs(np.asarray(z) - 0.5))),
        "cpu_s_per_control_step_1_world": cost,
    }


@wp.kernel
def _base_x(body_q: wp.array(dtype=wp.transform), body: int, loss: wp.array(dtype=float)):
    loss[0] = wp.transform_get_translation(body_q[body])[0]


def gradient_case(solver: str, dt: float, horizon: int, args: Args) -> dict:
    sim = Simulator(
        SimConfig.for_gradients(world_count=1, device=args.device, solver=solver, physics_dt=dt, asset=args.asset)
    )
    base = int(sim.index.base_body.numpy()[0])

    def travel(u: float, tape: wp.Tape | None):
        cmds = [
            wp.array(np.array([[0, 0, u, u, 0, 0]], np.float32), dtype=float, device=sim.device, requires_grad=True)
            for _ in range(horizon)
        ]
        loss = wp.zeros(1, dtype=float, device=sim.device, requires_grad=True)
        if tape is None:
            states = sim.rollout(cmds)
            wp.launch(_base_x, 1, inputs=[states[-1].physics.body_q, base], outputs=[loss], device=sim.device)
        else:
            with tape:
                states = sim.rollout(cmds)
                wp.launch(_base_x, 1, inputs=[states[-1].physics.body_q, base], outputs=[loss], device=sim.device)
        return loss, cmds

    started = time.perf_counter()
    tape = wp.Tape()
    loss, cmds = travel(args.wheel_speed, tape)
    tape.backward(loss)
    grad = float(sum(c.grad.numpy()[0, 2] + c.grad.numpy()[0, 3] for c in cmds))
    cost = time.perf_counter() - started
    plus, _ = travel(args.wheel_speed + args.fd_step, None)
    minus, _ = travel(args.wheel_speed - args.fd_step, None)
    fd = float((plus.numpy()[0] - minus.numpy()[0]) / (2 * args.fd_step))
    rel = abs(grad - fd) / max(abs(fd), 1e-12) if np.isfinite(grad) else float("inf")
    return {
        "solver": solver,
        "physics_dt": dt,
        "horizon_s": horizon * sim.control_dt,
        "tape_gradient": grad,
        "fd_gradient": fd,
        "relative_error": rel,
        "forward_backward_s": cost,
    }


def main(args: Args) -> dict:
    wp.config.log_level = wp.LOG_WARNING  # no per-module load lines
    results = {
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(args).items()},
        "forward": [],
        "gradient": [],
    }
    for solver, dt in args.forward:
        row = forward_case(solver, dt, args)
        results["forward"].append(row)
        print(json.dumps(row), flush=True)
    for solver, dt in args.gradient:
        for horizon in args.gradient_horizons:
            row = gradient_case(solver, dt, horizon, args)
            results["gradient"].append(row)
            print(json.dumps(row), flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.json, json.dumps(results, indent=2))
    return results


def parse(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Args.json)
    parser.add_argument("--device", default=Args.device)
    parser.add_argument("--drive-steps", type=int, default=Args.drive_steps)
    parser.add_argument("--gradient-horizons", type=int, nargs="+", default=list(Args.gradient_horizons))
    parser.add_argument("--forward", nargs="*", type=_case, default=list(FORWARD), metavar="SOLVER:DT")
    parser.add_argument("--gradient", nargs="*", type=_case, default=list(GRADIENT), metavar="SOLVER:DT")
    parser.add_argument("--asset", type=Path, default=Args.asset, help="robot USD; default the shipped one")
    ns = parser.parse_args(argv)
    return Args(
        json=ns.json,
        device=ns.device,
        drive_steps=ns.drive_steps,
        gradient_horizons=tuple(ns.gradient_horizons),
        forward=tuple(ns.forward),
        gradient=tuple(ns.gradient),
        asset=ns.asset,
    )


def _case(text: str) -> tuple[str, float]:
    solver, sep, dt = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r}: expected SOLVER:DT, e.g. mujoco:1e-3")
    return solver, float(dt)


if __name__ == "__main__":
    main(parse())
