"""Where the models part: one MuJoCo rollout of a controller, its actions replayed open loop on the
differentiable task's models (its solvers: fused, semi_implicit), control step by control step. Writes
OUT/replay_gap.json.

    python experiments/model_gap/replay_gap.py runs/ppo_hybrid/policy.pt --steps 16 --solvers fused semi_implicit \\
        --friction-scales 1 --out runs/replay_gap

Both run the nominal robot (no randomisation) from the single stair's fixed spawn, world 0. Per control step
and model: base x and z [m], pitch [deg] (positive leans forward), the left wheel's absolute rate about its
axle [rad/s] (rolling without slip on flat ground: v_x / r), the rotor speeds [rad/s] and the servo angles
[deg]. The same actions drive both, so a column that parts shows an effect the two models disagree on; once
the states differ, the policy's actions no longer fit the replayed model, so read the first rows.
Refinement's gradients come from the second model and MuJoCo judges the result (docs/notebook/2026-12-24.md).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import warp as wp
from dbee.tasks.differentiable import DIFFERENTIABLE_SOLVER_DT, DifferentiableStairTask, DifferentiableTaskConfig
from dbee.tasks.stair import StairTask, StairTaskConfig

from dbee.deploy.frames import quat_to_matrix
from dbee.evaluation import PolicyLoadError, make_controller, write_json_atomic
from dbee.provenance import record
from dbee.viewing.frames import pitch_from_quaternion

COLUMNS = ("x_m", "z_m", "pitch_deg", "left_wheel_rate_rad_s", "rotor_speed_rad_s", "servo_deg")


@dataclass(frozen=True)
class Args:
    controller: str = "decoupled"
    steps: int = 16  # control steps (0.32 s: spawn drop, landing, take-off)
    seed: int = 0  # the terrain's micro-geometry (both models build the same tile)
    friction_scales: tuple[float, ...] = field(default=(1.0,))  # DifferentiableTaskConfig.friction_scale values
    solvers: tuple[str, ...] = ("fused", "semi_implicit")  # DifferentiableTaskConfig.solver values
    out: Path = Path("runs/replay_gap")


def state_row(body_q: np.ndarray, body_qd: np.ndarray, index, rotor: np.ndarray) -> dict:
    """One control step's comparison columns of world 0 (``body_q`` (bodies, 7), ``body_qd`` (bodies, 6), the
    simulator's body ``index``, ``rotor`` (2,) speeds [rad/s]); both models' servo angles from the body poses."""
    base, wheel = int(index.base_body.numpy()[0]), int(index.wheel_body.numpy()[0, 0])
    frame = quat_to_matrix(body_q[base, 3:])
    servo = []
    for arm in index.arm_body.numpy()[0]:
        relative = frame.T @ quat_to_matrix(body_q[int(arm), 3:])  # the arm in the base frame
        servo.append(np.arctan2(relative[0, 2], relative[2, 2]))  # its rotation about the base's y axis
    return {
        "x_m": float(body_q[base, 0]),
        "z_m": float(body_q[base, 2]),
        "pitch_deg": float(np.degrees(pitch_from_quaternion(body_q[base, 3:]))),
        "left_wheel_rate_rad_s": float(body_qd[wheel, 4]),  # angular y (the axle, heading +x) in the world frame
        "rotor_speed_rad_s": [round(float(v), 1) for v in rotor],
        "servo_deg": [round(float(np.degrees(v)), 2) for v in servo],
    }


def mujoco_rollout(args: Args, folder: Path) -> tuple[list[dict], np.ndarray]:
    cfg = StairTaskConfig(world_count=1, device="cpu", terrain="single_stair", terrain_curriculum=False,
                          randomization=0.0, seed=args.seed, terrain_dir=folder)  # fmt: skip
    task = StairTask(cfg)
    controller, _ = make_controller(args.controller, task.layout, 1, task.obs_t.device)
    controller.reset(None)
    obs, _ = task.reset()
    views = task.sim.views
    rows, actions = [], []
    for _ in range(args.steps):
        with torch.inference_mode():
            action = controller(obs)
        actions.append(action.cpu().numpy().copy())
        obs, _, terminated, truncated, _ = task.step(action)
        if bool((terminated | truncated)[0]):
            raise RuntimeError(f"the MuJoCo episode ended within --steps {args.steps}: give fewer steps")
        rows.append(state_row(views.body_q.cpu().numpy(), views.body_qd.cpu().numpy(), task.sim.index,
                              views.rotor_speed.cpu().numpy()[0]))  # fmt: skip
    return rows, np.stack(actions)


def replay(actions: np.ndarray, solver: str, friction_scale: float, seed: int, folder: Path) -> list[dict]:
    """The actions (steps, 1, 6) on the differentiable task on ``solver``, up to its episode's end (a strike, out
    of bounds)."""
    task_cfg = StairTaskConfig(terrain="single_stair", world_count=1, device="cpu", randomization=0.0, seed=seed,
                               terrain_dir=folder)  # fmt: skip
    task = DifferentiableStairTask(
        DifferentiableTaskConfig(task=task_cfg, friction_scale=friction_scale, solver=solver)
    )
    rotor = task.link_index("rotor_speed")
    task.reset()
    rows = []
    with torch.no_grad():
        for t, action in enumerate(actions):
            if t % 8 == 0:  # windows of 8 steps, as evaluation runs them; the graph is not needed here
                task.cut()
            task.step(torch.as_tensor(action))
            q, qd = task.link.views[0].cpu().numpy(), task.link.views[1].cpu().numpy()
            rows.append(state_row(q, qd, task.sim.index, task.link.views[rotor].cpu().numpy()[0]))
            if not bool(task.alive[0]):  # the next cut would restart it: the replay ends with its episode
                break
    return rows


def main(args: Args) -> int:
    if args.steps < 1 or not args.friction_scales or min(args.friction_scales) <= 0.0:
        print("replay_gap.py: error: --steps must be at least 1 and every --friction-scales value > 0",
              file=sys.stderr)  # fmt: skip
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        reference, actions = mujoco_rollout(args, args.out / "terrain")
    except (PolicyLoadError, ValueError, RuntimeError) as error:
        print(f"replay_gap.py: error: {error}", file=sys.stderr)
        return 2
    replays = {
        f"{solver} friction x{s}": replay(actions, solver, s, args.seed, args.out / "terrain_diff")
        for solver in args.solvers
        for s in args.friction_scales
    }
    print("step  t[s] | mujoco: x z pitch wheel | " + " | ".join(replays))
    for t in range(args.steps):
        cells = [reference[t]] + [rows[t] if t < len(rows) else None for rows in replays.values()]
        text = " | ".join("(episode ended)" if c is None else
                          f"{c['x_m']:.4f} {c['z_m']:.4f} {c['pitch_deg']:6.1f} {c['left_wheel_rate_rad_s']:6.1f}"
                          for c in cells)  # fmt: skip
        print(f"{t + 1:4d} {0.02 * (t + 1):5.2f} | {text}")
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
    report = {**record("cpu"), "args": config, "columns": COLUMNS, "mujoco": reference,
              "replays": replays, "actions": actions[:, 0].round(4).tolist()}  # fmt: skip
    write_json_atomic(args.out / "replay_gap.json", report)
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("controller", nargs="?", default=d.controller,
                   help="decoupled, constant:a1,...,a6 or a TorchScript policy")  # fmt: skip
    p.add_argument("--steps", type=int, default=d.steps, help="control steps to record and replay")
    p.add_argument("--seed", type=int, default=d.seed, help="terrain micro-geometry seed (both models)")
    p.add_argument("--friction-scales", type=float, nargs="+", default=list(d.friction_scales),
                   help="SemiImplicit contact friction x these, one replay each")  # fmt: skip
    p.add_argument("--solvers", nargs="+", default=list(d.solvers), choices=tuple(DIFFERENTIABLE_SOLVER_DT),
                   help="the differentiable task's solvers, one replay each")  # fmt: skip
    p.add_argument("--out", type=Path, default=d.out)
    a = vars(p.parse_args(argv))
    a["friction_scales"] = tuple(a["friction_scales"])
    a["solvers"] = tuple(a["solvers"])
    return Args(**a)


if __name__ == "__main__":
    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
