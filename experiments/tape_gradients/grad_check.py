"""Tape gradient of the differentiable stair-task rollout vs central finite differences (issue #5 §1).

For each regime, contact stiffness and horizon (control steps of 20 ms) it measures the directional
derivative, along one action direction applied at every step, of

- the surrogate return sum_t r_t (dbee.learning.differentiable, kernels/surrogate.py), and
- a pure-dynamics quantity: the final base coordinate (x when driving or tilting forward, z for collective
  thrust), which has no direct action -> reward path (the energy term's is direct and easy),

by ``tape.backward`` and by central differences, and prints relative errors; ``--json OUT`` writes all rows
with the full configuration. Regimes: ``drive`` (flat ground, wheels at 20 rad/s from rest, direction both
wheels), ``flight_tilt`` (0.5 m up, rotors above hover, direction both servos), ``flight_rotor`` (same,
direction collective rotor speed). Flight has no contact, so it runs at the first stiffness only.

    python experiments/tape_gradients/grad_check.py --horizons 1 2 4 8 --stiffness 3e3 1e4 3e4 \\
        --json runs/grad_check.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import warp as wp

from dbee.actuation import ActionMapping, rotor_speed_for_pwm
from dbee.learning.differentiable import OpenLoopRewards, SurrogateReward, set_contact_stiffness
from dbee.sim import SimConfig, Simulator

REGIMES = ("drive", "flight_tilt", "flight_rotor")


@dataclass(frozen=True)
class Args:
    horizons: tuple[int, ...] = (1, 2, 4, 8)
    regimes: tuple[str, ...] = REGIMES
    stiffness: tuple[float, ...] = (1.0e4, 3.0e3, 3.0e4)  # [N/m]; the asset's is 1e4
    device: str = "cpu"
    drive_action: float = 0.04  # [-] wheel action (x 500 rad/s = 20 rad/s)
    rotor_margin: float = 0.02  # [-] rotor action above hover (x 500 rad/s = 10 rad/s)
    flight_height: float = 0.5  # [m]
    goal_distance: float = 2.0  # [m] ahead (+x) of the start
    eps_drive: float = 1.0e-3  # [-] FD step in wheel action (0.5 rad/s)
    eps_tilt: float = 1.0e-2  # [-] FD step in servo action (16 mrad)
    eps_rotor: float = 1.0e-2  # [-] FD step in rotor action (5 rad/s)
    json: Path | None = None


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    d = Args()
    p.add_argument("--horizons", type=int, nargs="+", default=list(d.horizons))
    p.add_argument("--regimes", nargs="+", choices=REGIMES, default=list(d.regimes))
    p.add_argument("--stiffness", type=float, nargs="+", default=list(d.stiffness))
    p.add_argument("--device", default=d.device)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    return Args(
        horizons=tuple(a.horizons), regimes=tuple(a.regimes), stiffness=tuple(a.stiffness), device=a.device, json=a.json
    )


@wp.kernel
def _seed_coordinate(base_body: wp.array(dtype=int), axis: int, seed: wp.array(dtype=wp.transform)):
    """d(loss)/d(body_q) for loss = sum over worlds of the base's coordinate ``axis``."""
    w = wp.tid()
    p = wp.vec3(0.0, 0.0, 0.0)
    p[axis] = 1.0
    seed[base_body[w]] = wp.transform(p, wp.quat(0.0, 0.0, 0.0, 0.0))


def _setup(sim: Simulator, args: Args, regime: str) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Reset ``sim`` for ``regime``; returns the nominal action (6,), the direction (6,), eps, coordinate axis."""
    mapping = ActionMapping()
    action, direction = np.zeros(6), np.zeros(6)
    if regime == "drive":
        sim.reset()
        action[0:2] = args.drive_action
        direction[0:2] = 1.0
        return action, direction, args.eps_drive, 0
    hover = float(rotor_speed_for_pwm(sim.robot.hover_pwm(), sim.robot)) / mapping.rotor_scale
    action[4:6] = hover + args.rotor_margin
    w = action[4] * mapping.rotor_scale
    sim.reset(base_position=(0.0, 0.0, args.flight_height), command=np.array([w, -w, 0.0, 0.0, 0.0, 0.0]))
    if regime == "flight_tilt":
        direction[2:4] = 1.0
        return action, direction, args.eps_tilt, 0
    direction[4:6] = 1.0
    return action, direction, args.eps_rotor, 2


def measure(sim: Simulator, rollout: OpenLoopRewards, args: Args, regime: str, steps: int) -> dict:
    """One row: tape and FD directional derivatives of the return and of the final base coordinate."""
    action, direction, eps, axis = _setup(sim, args, regime)
    n, dev = sim.world_count, sim.device

    def actions(a: np.ndarray) -> wp.array:
        return wp.array(np.tile(a.astype(np.float32), (steps, n, 1)), dtype=float, device=dev, requires_grad=True)

    def forward(a: np.ndarray) -> tuple[float, float]:
        _, rewards = rollout.record(actions(a))
        last = rollout.last_states[-1].physics.body_q.numpy()[sim.index.base_body.numpy()]
        return float(rewards.numpy().sum()), float(last[:, axis].sum())

    t0 = time.perf_counter()
    a_wp = actions(action)
    tape, rewards = rollout.record(a_wp)
    value = float(rewards.numpy().sum())
    final = rollout.last_states[-1].physics.body_q
    tape.backward(grads={rewards: wp.ones_like(rewards)})
    g_return = float((a_wp.grad.numpy() @ direction).sum())
    tape.zero()
    seed = wp.zeros_like(final)
    wp.launch(_seed_coordinate, dim=n, inputs=[sim.index.base_body, axis], outputs=[seed], device=dev)
    tape.backward(grads={final: seed})
    g_dyn = float((a_wp.grad.numpy() @ direction).sum())
    tape.zero()
    del tape
    t_tape = time.perf_counter() - t0
    plus, minus = forward(action + eps * direction), forward(action - eps * direction)
    fd_return = (plus[0] - minus[0]) / (2 * eps)
    fd_dyn = (plus[1] - minus[1]) / (2 * eps)
    _setup(sim, args, regime)  # leave the start state as it was

    def rel(g: float, f: float) -> float:
        return abs(g - f) / max(abs(f), 1e-12)

    return dict(
        regime=regime, steps=steps, horizon_s=steps * sim.control_dt, ke=float(sim.model.shape_material_ke.numpy()[0]),
        value=value, tape_return=g_return, fd_return=fd_return, rel_err_return=rel(g_return, fd_return),
        axis="xyz"[axis], tape_dynamics=g_dyn, fd_dynamics=fd_dyn, rel_err_dynamics=rel(g_dyn, fd_dyn),
        eps=eps, finite=bool(np.isfinite([g_return, g_dyn]).all()), tape_cpu_s=t_tape,
    )  # fmt: skip


def main(args: Args) -> int:
    sim = Simulator(SimConfig.for_gradients(world_count=1, device=args.device))
    goal = np.array([args.goal_distance, 0.0, 0.0])
    rows = []
    header = f"{'regime':13s} {'ke':>7s} {'T':>3s} {'t[s]':>5s} {'tape dR':>10s} {'FD dR':>10s} {'err R':>7s} "
    header += f"{'tape dq':>10s} {'FD dq':>10s} {'err q':>7s}"
    print(header)
    for regime in args.regimes:
        for ke in args.stiffness if regime == "drive" else args.stiffness[:1]:
            set_contact_stiffness(sim, ke)
            _setup(sim, args, regime)
            start = sim.state.physics.body_q.numpy()[sim.index.base_body.numpy(), :3] * [1.0, 1.0, 0.0]
            rollout = OpenLoopRewards(sim, goal=goal + start)
            for steps in args.horizons:
                r = measure(sim, rollout, args, regime, steps)
                rows.append(r)
                print(
                    f"{regime:13s} {ke:7.0e} {steps:3d} {r['horizon_s']:5.2f} {r['tape_return']:10.3e} "
                    f"{r['fd_return']:10.3e} {r['rel_err_return']:7.3f} {r['tape_dynamics']:10.3e} "
                    f"{r['fd_dynamics']:10.3e} {r['rel_err_dynamics']:7.3f}",
                    flush=True,
                )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        record = dict(
            args={k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()},
            sim=dict(solver=sim.config.solver, physics_dt=sim.config.physics_dt, world_count=sim.world_count),
            reward=asdict(SurrogateReward()),
            platform=platform.platform(),
            warp=wp.__version__,
            rows=rows,
        )
        args.json.write_text(json.dumps(record, indent=2))
    return 0 if all(r["finite"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main(parse()))
