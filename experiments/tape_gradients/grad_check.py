"""Tape gradient of the differentiable stair-task rollout vs central finite differences (issue #5 §1, issue 37).

For each solver (``solver:physics_dt``), regime, contact stiffness and horizon (control steps of 20 ms) it
measures the directional derivative, along one action direction applied at every step, of

- the surrogate return sum_t r_t (dbee.learning.differentiable, kernels/surrogate.py), and
- a pure-dynamics quantity: a final base coordinate (x when driving or tilting forward, z for collective
  thrust), which has no direct action -> reward path (the energy term's is direct and easy),

by ``tape.backward`` and by central differences at two steps (``eps`` and ``eps * eps_ratio``: float32 rounding
and contact events crossed inside the step both show as the two disagreeing), and prints relative errors
|tape - FD| / |FD| against the first; ``--json OUT`` writes all rows with the full configuration and wall times.

Regimes. On flat ground: ``drive`` (from rest, wheels at 2 rad/s, direction both wheels, base x). On an 8 cm
riser (``dbee.terrain.gap8``, its face ``riser_distance`` ahead of the spawn), both starting in motion (base
velocity and wheel spin rolling without slip, wheel reference ``wheel_margin`` above the rolling speed):
``riser`` (rolling at 0.03 m/s, tread 1.5 mm from the face: the wheels strike it at about 35 ms, in the second
control step, and then push against it while the PI winds up; direction both wheels, base x) and ``climb``
(thrust-assisted: rotors at 0.95 of hover speed tilted 0.3 rad forward, rolling at 0.6 m/s, tread 5 mm from the
face: the wheels strike it at 9 ms, leave the floor, and the robot rises 18 mm in 0.16 s while it bounces 4 mm
back and strikes the face again at about 155 ms; eight control steps are too short to mount the riser; directions
collective rotor and both wheels, base z and x). In the air (no contact): ``flight_tilt`` (0.5 m up, rotors
above hover, direction both servos), ``flight_rotor`` (same, direction collective rotor speed). Flight runs at
the first stiffness only. Each row also carries the nominal run's base x, z per control step.

    python experiments/tape_gradients/grad_check.py --solvers semi_implicit:5e-5 fused:1e-3 \\
        --regimes drive riser climb --horizons 1 2 4 8 --json runs/grad_check_ground.json
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import newton
import numpy as np
import warp as wp

from dbee.actuation import ActionMapping, rotor_speed_for_pwm
from dbee.learning.differentiable import OpenLoopRewards, SurrogateReward, set_contact_stiffness
from dbee.sim import SimConfig, Simulator
from dbee.terrain import gap8, write_usd

REGIMES = ("drive", "riser", "climb", "flight_tilt", "flight_rotor")
GROUND = ("drive", "riser", "climb")  # contact regimes: run at every stiffness
ON_RISER = ("riser", "climb")  # regimes on the riser terrain
AXES = "xyz"


@dataclass(frozen=True)
class Args:
    horizons: tuple[int, ...] = (1, 2, 4, 8)
    regimes: tuple[str, ...] = REGIMES
    solvers: tuple[str, ...] = ("semi_implicit:5e-5",)  # solver:physics_dt [s]
    stiffness: tuple[float, ...] = ()  # [N/m]; empty: the asset's own (1e5 on the paper's robot)
    device: str = "cpu"
    # [-] wheel action: x 500 rad/s = 2 rad/s. The paper's robot's PI (kp 0.15 N*m*s/rad) meets its 0.51 N*m clamp
    # above a 3.4 rad/s error: from rest at 20 rad/s the torque sits on the clamp and slew limit, x does not depend
    # on the reference (tape = FD = 0 over 1-2 steps), and FD steps straddle the clamp's switching times.
    drive_action: float = 0.004
    rotor_margin: float = 0.02  # [-] rotor action above hover (x 500 rad/s = 10 rad/s)
    flight_height: float = 0.5  # [m]
    goal_distance: float = 2.0  # [m] ahead (+x) of the start
    riser_distance: float = 0.5  # [m] the riser's face ahead (+x) of the spawn
    riser_gap: float = 1.5e-3  # [m] wheel tread to riser face at the start of ``riser``
    riser_speed: float = 0.03  # [m/s] rolling toward the riser at the start
    # [rad/s] the wheel reference above the rolling speed: at exactly the rolling speed the PI's error starts at 0,
    # where the slew limit switches on for either sign of a perturbation (a kink at the nominal: the tape takes
    # the unclamped slope, FD the clamped one); 1 rad/s keeps the FD steps (0.5 rad/s) on one side
    wheel_margin: float = 1.0
    climb_gap: float = 5.0e-3  # [m] wheel tread to riser face at the start of ``climb``
    climb_speed: float = 0.6  # [m/s] rolling toward the riser at the start
    climb_rotor_fraction: float = 0.95  # [-] of hover rotor speed
    climb_tilt: float = 0.3  # [rad] both servos, forward (thrust toward +x, into the riser)
    eps_drive: float = 1.0e-3  # [-] FD step in wheel action (0.5 rad/s)
    eps_tilt: float = 1.0e-2  # [-] FD step in servo action (16 mrad)
    eps_rotor: float = 1.0e-2  # [-] FD step in rotor action (5 rad/s)
    eps_ratio: float = 0.25  # the second FD step is eps * eps_ratio
    smooth_torque_slew: bool = False  # SimConfig.smooth_torque_slew (the differentiable task's setting: True)
    json: Path | None = None


def parse(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    d = Args()
    p.add_argument("--horizons", type=int, nargs="+", default=list(d.horizons))
    p.add_argument("--regimes", nargs="+", choices=REGIMES, default=list(d.regimes))
    p.add_argument("--solvers", nargs="+", default=list(d.solvers), help="entries solver:physics_dt, e.g. fused:1e-3")
    p.add_argument("--stiffness", type=float, nargs="+", default=list(d.stiffness), help="[N/m] default: the asset's")
    p.add_argument("--device", default=d.device)
    p.add_argument("--drive-action", type=float, default=d.drive_action)
    p.add_argument("--riser-distance", type=float, default=d.riser_distance)
    p.add_argument("--eps-ratio", type=float, default=d.eps_ratio)
    p.add_argument("--smooth-torque-slew", action="store_true",
                   help="the wheel torque slew limit as the differentiable task has it (smooth)")  # fmt: skip
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    for entry in a.solvers:
        _solver_entry(entry)  # fail before any simulator is built
    return Args(
        horizons=tuple(a.horizons), regimes=tuple(a.regimes), solvers=tuple(a.solvers), stiffness=tuple(a.stiffness),
        device=a.device, drive_action=a.drive_action, riser_distance=a.riser_distance, eps_ratio=a.eps_ratio,
        smooth_torque_slew=a.smooth_torque_slew, json=a.json,
    )  # fmt: skip


def _solver_entry(entry: str) -> tuple[str, float]:
    """``"fused:1e-3"`` -> ("fused", 1e-3)."""
    name, _, dt = entry.partition(":")
    try:
        return name, float(dt)
    except ValueError:
        raise SystemExit(
            f"--solvers {entry!r}: write solver:physics_dt, e.g. semi_implicit:5e-5 or fused:1e-3"
        ) from None


@wp.kernel
def _seed_coordinate(base_body: wp.array(dtype=int), axis: int, seed: wp.array(dtype=wp.transform)):
    """d(loss)/d(body_q) for loss = sum over worlds of the base's coordinate ``axis``."""
    w = wp.tid()
    p = wp.vec3(0.0, 0.0, 0.0)
    p[axis] = 1.0
    seed[base_body[w]] = wp.transform(p, wp.quat(0.0, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class Probe:
    """One directional derivative: along ``vector`` (6,) in action space, FD step ``eps``, of base ``axes``."""

    name: str
    vector: np.ndarray
    eps: float
    axes: tuple[int, ...]


def _setup(sim: Simulator, args: Args, regime: str) -> tuple[np.ndarray, list[Probe]]:
    """Reset ``sim`` for ``regime``; returns the nominal action (6,) and the regime's probes."""
    mapping = ActionMapping()
    action = np.zeros(6)
    wheels, servos, rotors = np.zeros(6), np.zeros(6), np.zeros(6)
    wheels[0:2], servos[2:4], rotors[4:6] = 1.0, 1.0, 1.0
    hover = float(rotor_speed_for_pwm(sim.robot.hover_pwm(), sim.robot)) / mapping.rotor_scale
    if regime == "drive":
        sim.reset()
        action[0:2] = args.drive_action
        return action, [Probe("wheels", wheels, args.eps_drive, (0,))]
    if regime in ON_RISER:
        gap, speed = (args.riser_gap, args.riser_speed) if regime == "riser" else (args.climb_gap, args.climb_speed)
        radius = max(sim.robot.wheel_radius)
        rest = sim.reset().physics.body_q.numpy()[sim.index.base_body.numpy()[0], :3]
        start = (args.riser_distance - radius - gap, 0.0, float(rest[2]))
        action[0:2] = (speed / radius + args.wheel_margin) / mapping.wheel_scale
        if regime == "climb":
            action[2:4] = args.climb_tilt / mapping.tilt_scale
            action[4:6] = args.climb_rotor_fraction * hover
        # rotors spun up, arms tilted, rolling toward the riser
        sim.reset(base_position=start, base_velocity=(speed, 0.0, 0.0), command=mapping.command(action))
        _roll_wheels(sim, speed / radius)
        if regime == "riser":
            return action, [Probe("wheels", wheels, args.eps_drive, (0,))]
        return action, [Probe("rotor", rotors, args.eps_rotor, (2, 0)), Probe("wheels", wheels, args.eps_drive, (2, 0))]
    action[4:6] = hover + args.rotor_margin
    sim.reset(base_position=(0.0, 0.0, args.flight_height), command=mapping.command(action))
    if regime == "flight_tilt":
        return action, [Probe("servos", servos, args.eps_tilt, (0,))]
    return action, [Probe("rotor", rotors, args.eps_rotor, (2,))]


def _roll_wheels(sim: Simulator, rate: float) -> None:
    """Spin both wheels of the start state at ``rate`` [rad/s] about their axles (rolling without slip with the
    base velocity that ``sim.reset`` set), so a rolling start does not begin with the wheels skidding."""
    labels, qd_start = list(sim.model.joint_label), sim.model.joint_qd_start.numpy()
    phys = sim.state.physics
    qd = phys.joint_qd.numpy()
    for side in ("left", "right"):
        qd[[qd_start[j] for j, label in enumerate(labels) if label.endswith(f"/{side}_wheel_joint")]] = rate
    phys.joint_qd.assign(qd)
    newton.eval_fk(sim.model, phys.joint_q, phys.joint_qd, phys)


def measure(sim: Simulator, rollout: OpenLoopRewards, args: Args, regime: str, steps: int) -> list[dict]:
    """Rows of one regime and horizon, one per probe and coordinate: tape and FD derivatives of the return and of
    the final base coordinate, with the base's x, z trajectory (one value per control step) of the nominal run."""
    action, probes = _setup(sim, args, regime)
    n, dev = sim.world_count, sim.device
    base = sim.index.base_body.numpy()

    def actions(a: np.ndarray) -> wp.array:
        return wp.array(np.tile(a.astype(np.float32), (steps, n, 1)), dtype=float, device=dev, requires_grad=True)

    def forward(a: np.ndarray) -> tuple[float, np.ndarray]:
        _, rewards = rollout.record(actions(a))
        last = rollout.last_states[-1].physics.body_q.numpy()[base]
        return float(rewards.numpy().sum()), last[:, :3].sum(axis=0)

    def tape_gradient(quantity: int | None) -> tuple[np.ndarray, float, np.ndarray]:
        """d(quantity)/d(action) (6,), summed over steps and worlds, on a tape of its own: the return
        (``None``) or the final base coordinate ``quantity``. One backward per tape: Warp 1.19 replays an
        ``atomic_add`` inside a ``@wp.func`` in the adjoint pass (kernels/drives.py ``apply_couple``), so each
        backward adds the wheel and servo couples to the recorded ``body_f`` once more and a second backward on
        the same tape differentiates doubled couples (an earlier riser start: 0.0241 first, -0.0300 second)."""
        a_wp = actions(action)
        tape, rewards = rollout.record(a_wp)
        states = rollout.last_states
        if quantity is None:
            tape.backward(grads={rewards: wp.ones_like(rewards)})
        else:
            final = states[-1].physics.body_q
            seed = wp.zeros_like(final)
            wp.launch(_seed_coordinate, dim=n, inputs=[sim.index.base_body, quantity], outputs=[seed], device=dev)
            tape.backward(grads={final: seed})
        trajectory = np.array(
            [states[t * sim.decimation].physics.body_q.numpy()[base[0], :3] for t in range(steps + 1)]
        )
        grad = a_wp.grad.numpy().sum(axis=(0, 1))
        tape.zero()  # the start state is shared by every tape: its body_f.grad would carry into the next backward
        return grad, float(rewards.numpy().sum()), trajectory

    t0 = time.perf_counter()
    g_return, value, trajectory = tape_gradient(None)
    g_axis = {axis: tape_gradient(axis)[0] for axis in sorted({a for p in probes for a in p.axes})}
    t_tape = time.perf_counter() - t0

    def rel(g: float, f: float) -> float:
        return abs(g - f) / max(abs(f), 1e-12)

    rows = []
    for probe in probes:
        t1 = time.perf_counter()
        fd = []
        for eps in (probe.eps, probe.eps * args.eps_ratio):
            (r_p, q_p), (r_m, q_m) = forward(action + eps * probe.vector), forward(action - eps * probe.vector)
            fd.append(((r_p - r_m) / (2 * eps), (q_p - q_m) / (2 * eps)))
        t_fd = time.perf_counter() - t1
        tape_return = float(g_return @ probe.vector)
        for axis in probe.axes:
            tape_dyn = float(g_axis[axis] @ probe.vector)
            fd_return, fd_dyn = fd[0][0], float(fd[0][1][axis])
            fd2_return, fd2_dyn = fd[1][0], float(fd[1][1][axis])
            rows.append(dict(
                regime=regime, direction=probe.name, steps=steps, horizon_s=steps * sim.control_dt,
                ke=float(sim.model.shape_material_ke.numpy()[0]), value=value,
                tape_return=tape_return, fd_return=fd_return, rel_err_return=rel(tape_return, fd_return),
                fd2_return=fd2_return, rel_err_return_eps2=rel(tape_return, fd2_return),
                axis=AXES[axis], tape_dynamics=tape_dyn, fd_dynamics=fd_dyn, rel_err_dynamics=rel(tape_dyn, fd_dyn),
                fd2_dynamics=fd2_dyn, rel_err_dynamics_eps2=rel(tape_dyn, fd2_dyn),
                fd_spread_dynamics=rel(fd2_dyn, fd_dyn), fd_spread_return=rel(fd2_return, fd_return),
                eps=probe.eps, eps2=probe.eps * args.eps_ratio,
                finite=bool(np.isfinite([tape_return, tape_dyn, fd_return, fd_dyn]).all()),
                tape_cpu_s=t_tape, fd_cpu_s=t_fd, base_x=trajectory[:, 0].tolist(), base_z=trajectory[:, 2].tolist(),
            ))  # fmt: skip
    _setup(sim, args, regime)  # leave the start state as it was
    return rows


def _terrain(args: Args, folder: Path) -> Path:
    path = folder / f"gap8_{args.riser_distance:.3f}.usda"
    if not path.is_file():
        write_usd(gap8(args.riser_distance), path)
    return path


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True)
        return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(args: Args) -> int:
    goal = np.array([args.goal_distance, 0.0, 0.0])
    rows, sims = [], []
    header = (
        f"{'solver':13s} {'dt':>6s} {'regime':12s} {'dir':6s} {'ke':>7s} {'T':>2s} {'tape dR':>10s} {'FD dR':>10s} "
    )
    header += f"{'err R':>6s} {'err2 R':>6s} {'q':1s} {'tape dq':>10s} {'FD dq':>10s} {'FD2 dq':>10s} {'err q':>6s} "
    header += f"{'err2 q':>6s} {'tape s':>6s} {'FD s':>6s}"
    print(header)
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        for entry in args.solvers:
            solver, dt = _solver_entry(entry)
            by_terrain: dict[bool, Simulator] = {}
            for regime in args.regimes:
                riser = regime in ON_RISER
                if riser not in by_terrain:
                    terrain = _terrain(args, Path(folder)) if riser else None
                    config = SimConfig.for_gradients(
                        world_count=1,
                        device=args.device,
                        solver=solver,
                        physics_dt=dt,
                        terrain=terrain,
                        smooth_torque_slew=args.smooth_torque_slew,
                    )
                    by_terrain[riser] = Simulator(config)
                    sims.append(dict(solver=solver, physics_dt=dt, world_count=1, terrain="gap8" if riser else "flat"))
                sim = by_terrain[riser]
                asset_ke = sim.model.shape_material_ke.numpy().copy()
                stiffness = args.stiffness or (None,)
                for ke in stiffness if regime in GROUND else stiffness[:1]:
                    if ke is None:
                        sim.model.shape_material_ke.assign(asset_ke)
                    else:
                        set_contact_stiffness(sim, ke)
                    _setup(sim, args, regime)
                    start = sim.state.physics.body_q.numpy()[sim.index.base_body.numpy(), :3] * [1.0, 1.0, 0.0]
                    rollout = OpenLoopRewards(sim, goal=goal + start)
                    for steps in args.horizons:
                        for r in measure(sim, rollout, args, regime, steps):
                            r.update(solver=solver, physics_dt=dt)
                            rows.append(r)
                            print(
                                f"{solver:13s} {dt:6.0e} {regime:12s} {r['direction']:6s} {r['ke']:7.0e} {steps:2d} "
                                f"{r['tape_return']:10.3e} {r['fd_return']:10.3e} {r['rel_err_return']:6.3f} "
                                f"{r['rel_err_return_eps2']:6.3f} {r['axis']:1s} {r['tape_dynamics']:10.3e} "
                                f"{r['fd_dynamics']:10.3e} {r['fd2_dynamics']:10.3e} {r['rel_err_dynamics']:6.3f} "
                                f"{r['rel_err_dynamics_eps2']:6.3f} {r['tape_cpu_s']:6.1f} {r['fd_cpu_s']:6.1f}",
                                flush=True,
                            )
                    sim.model.shape_material_ke.assign(asset_ke)
    print(f"total {time.perf_counter() - t_start:.0f} s")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        record = dict(
            args={k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()},
            sims=sims,
            reward=asdict(SurrogateReward()),
            platform=platform.platform(),
            warp=wp.__version__,
            commit=_commit(),
            date=time.strftime("%Y-%m-%d"),
            rows=rows,
        )
        args.json.write_text(json.dumps(record, indent=2))
    return 0 if all(r["finite"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main(parse()))
