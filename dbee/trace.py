"""A trace of what a controller does in the stair task, step by step, for plots of its behaviour (the paper's
Fig. sim_run): body-frame velocity, pitch, thrust against body weight, servo tilt, power, and the height scan
that :mod:`dbee.behaviour` reads the behaviour sequence from."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
import warp as wp

from dbee.baseline import pitch_from_gravity
from dbee.behaviour import BehaviourConfig, EpisodeBehaviour, episode_behaviour
from dbee.bridge import to_torch
from dbee.evaluation import Controller, end_reason
from dbee.kernels.contact import wheel_riser_rise

if TYPE_CHECKING:  # the task is passed in: dbee never imports dbee.tasks at run time
    from dbee.tasks.stair import StairTask

# [m] beyond the wheel radius, where the riser ray lands ahead of each wheel: the micro-geometry moves step edges by
# up to 1 cm (dbee.terrain.MicroGeometry.edge_jitter), and 1 cm is about one control step's travel at 0.5 m/s
RISER_REACH_MARGIN = 0.01


@dataclass
class Trace:
    """One episode per world, arrays of shape (steps, world_count) unless noted; SI units."""

    time: np.ndarray  # (steps,) [s]
    forward_velocity: np.ndarray  # body-frame v_x [m/s]
    vertical_velocity: np.ndarray  # body-frame v_z [m/s]
    pitch: np.ndarray  # [rad], positive leans forward
    thrust: np.ndarray  # both rotors together [N]
    tilt: np.ndarray  # (steps, world_count, 2) measured servo angles [rad]
    rotor_power: np.ndarray  # both rotors, P_poly(pwm) [W], at the end of the control step from this row's state
    wheel_power: np.ndarray  # both wheels, P_rpm(|wheel speed reference|) [W], likewise
    height: np.ndarray  # base z [m]
    wheel_speed: np.ndarray  # (steps, world_count, 2) encoder speed [rad/s] at the step's start (unclamped)
    wheel_contact: np.ndarray  # (steps, world_count, 2) bool: the wheel's contact flag at the step's start
    goal_distance: np.ndarray  # horizontal distance from the base to the goal [m]
    weight: float  # robot weight m g [N]
    active: np.ndarray  # bool: the world's first episode is still running at this step
    end_reason: list[str]  # per world; "running" if the episode outlasted the recording
    # (steps, world_count, rays) the 6x6 height scan at the step's start, base height minus terrain height [m]
    scan: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    scan_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (rays, 2) [m] yaw frame
    step_height: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (world_count,) [m] each world's riser
    # (steps, world_count, 2) [m] terrain one wheel radius + 1 cm ahead of each wheel minus the terrain under it
    # (kernels/contact.py::wheel_riser_rise), at the step's start
    wheel_rise: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))
    # (steps, world_count, 3) [rad/s] body-frame angular velocity (roll, pitch, yaw rates) as observed (clamped at
    # the gyro's range, dbee.observation.SENSOR_LIMITS), at the step's start
    body_rate: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))

    def rate_statistics(self) -> dict:
        """Quantiles (p50, p90, p99, max) over the active steps of |roll|, |pitch| and |yaw rate| [rad/s] and of the
        servos' |tilt rate| [rad/s] (finite differences of the measured tilt over a control step): the rates across
        a rotor's spin axis that its gyroscopic torque would scale with (docs/design.md, stated deviations)."""
        dt = float(self.time[1] - self.time[0]) if self.time.size > 1 else 0.02
        out = {}
        for k, name in enumerate(("roll", "pitch", "yaw")):
            values = np.abs(self.body_rate[..., k][self.active])
            out[f"{name}_rate_abs"] = [round(float(q), 2) for q in np.quantile(values, (0.5, 0.9, 0.99, 1.0))]
        both = self.active[1:] & self.active[:-1]
        values = (np.abs(np.diff(self.tilt, axis=0)) / dt)[both]
        out["tilt_rate_abs"] = [round(float(q), 2) for q in np.quantile(values, (0.5, 0.9, 0.99, 1.0))]
        return out

    def behaviour(self, config: BehaviourConfig | None = None) -> list[EpisodeBehaviour]:
        """The paper's behaviour sequence per world (:func:`dbee.behaviour.episode_behaviour`)."""
        dt = float(self.time[1] - self.time[0]) if self.time.size > 1 else 0.02
        return episode_behaviour(self.scan, self.scan_offsets, self.wheel_rise, self.pitch, self.forward_velocity,
                                 self.tilt, self.thrust, self.active, self.step_height, self.weight, dt,
                                 config)  # fmt: skip

    @property
    def power(self) -> np.ndarray:
        """Electrical power, rotors + wheels [W], shape (steps, world_count)."""
        return self.rotor_power + self.wheel_power

    def final_goal_distance(self) -> np.ndarray:
        """Horizontal distance to the goal at each world's last recorded step of its first episode [m],
        shape (world_count,): how far short of the goal a timed-out episode stopped."""
        last = np.maximum(self.active.sum(axis=0) - 1, 0)  # active rows are a prefix of each column
        return self.goal_distance[last, np.arange(self.goal_distance.shape[1])]

    def wheel_speed_statistics(self, limit: float) -> dict:
        """|encoder wheel speed| [rad/s] over the active wheel-steps: quantiles (p50, p90, p99, max) and the
        fraction above ``limit`` [rad/s], for all wheels, those off the ground and those in contact."""
        active = np.repeat(self.active[..., None], 2, axis=2)
        speed = np.abs(self.wheel_speed)
        out = {}
        for name, mask in (("all", active), ("off_ground", active & ~self.wheel_contact),
                           ("in_contact", active & self.wheel_contact)):  # fmt: skip
            s = speed[mask]
            quantiles = [round(float(q), 1) for q in np.quantile(s, (0.5, 0.9, 0.99, 1.0))] if s.size else None
            fraction = float((s > limit).mean()) if s.size else None
            out[name] = {"wheel_steps": int(s.size), "quantiles_rad_s": quantiles, "fraction_above_limit": fraction}
        return {"limit_rad_s": limit, **out}

    def slowest_episodes(self, count: int = 5, last_s: float = 1.0) -> list[dict]:
        """The ``count`` worlds whose first episode ran longest, longest first: its duration [s], end reason,
        final goal distance [m], the fraction of its steps with both wheels off the ground, and over its last
        ``last_s`` seconds the base height [m] (mean), the goal distance [m] (min, max) and the spread of the
        servo tilt [deg] (standard deviation over both servos): where a slow episode spent its time."""
        steps = self.active.sum(axis=0)
        dt = float(self.time[1] - self.time[0]) if self.time.size > 1 else 0.0
        window = max(int(round(last_s / dt)), 1) if dt > 0 else 1
        final = self.final_goal_distance()
        out = []
        for w in np.argsort(-steps, kind="stable")[:count]:
            n = int(steps[w])
            if n == 0:
                continue
            last = slice(max(n - window, 0), n)
            out.append({"world": int(w), "duration_s": round(n * dt, 3), "end_reason": self.end_reason[w],
                        "final_goal_distance_m": round(float(final[w]), 3),
                        "airborne_fraction": round(float((~self.wheel_contact[:n, w]).all(axis=1).mean()), 3),
                        "height_m_last_s": round(float(self.height[last, w].mean()), 3),
                        "goal_distance_m_last_s": [round(float(self.goal_distance[last, w].min()), 3),
                                                   round(float(self.goal_distance[last, w].max()), 3)],
                        "tilt_deg_std_last_s": round(float(np.degrees(self.tilt[last, w]).std()), 1)})  # fmt: skip
        return out

    def thrust_over_weight_fraction(self) -> float:
        """Fraction of active steps with total thrust above the robot's weight."""
        over = (self.thrust > self.weight) & self.active
        return float(over.sum() / max(self.active.sum(), 1))


def advance(task: StairTask, controller: Controller, obs: torch.Tensor, running: np.ndarray, end: list[str]):
    """One control step of ``controller``; returns the next observation. Worlds whose first episode ends
    in it leave ``running`` (bool, (N,)) and get their end reason in ``end``, both updated in place."""
    with torch.inference_mode():
        action = controller(obs)
    obs, _, terminated, truncated, _ = task.step(action)
    done = (terminated | truncated).cpu().numpy() & running
    reasons, asymmetric = task.last_reason.numpy(), task.last_asymmetric.numpy()
    for w in np.flatnonzero(done):
        end[w] = end_reason(reasons[w], asymmetric[w])
    running &= ~done
    return obs


def record(task: StairTask, controller: Controller, max_steps: int) -> Trace:
    """Reset ``task`` and run ``controller`` until every world's first episode ends (or ``max_steps``)."""
    sim = task.sim
    slices = task.layout.slices()
    base = sim.index.base_body.numpy()
    views = sim.views
    controller.reset(None)
    obs, _ = task.reset()
    # The recorded signals are the physical state: the exact observation where the task adds sensing noise to what
    # the controller reads (its exact_observation), else the observation itself.
    exact = to_torch(getattr(task, "exact_observation", task.observation))
    n = task.world_count
    names = ("vx", "vz", "pitch", "thrust", "tilt", "rotor_power", "wheel_power", "height", "goal", "active",
             "wheel_speed", "wheel_contact", "scan", "wheel_rise", "body_rate")  # fmt: skip
    columns: dict[str, list] = {k: [] for k in names}
    running = np.ones(n, bool)
    end = ["running"] * n
    step_height = np.asarray(task.level_step_height, np.float64)[task.level.numpy()]  # the first episodes' risers
    rise = wp.zeros((n, 2), dtype=float, device=task.device)
    radius = wp.array(np.asarray(sim.robot.wheel_radius, np.float32), dtype=float, device=task.device)
    for _ in range(max_steps):
        v = exact[:, slices["base_linear_velocity"]]
        columns["vx"].append(v[:, 0].cpu().numpy().copy())
        columns["vz"].append(v[:, 2].cpu().numpy().copy())
        columns["body_rate"].append(exact[:, slices["base_angular_velocity"]].cpu().numpy().copy())
        columns["pitch"].append(pitch_from_gravity(exact[:, slices["projected_gravity"]]).cpu().numpy().copy())
        columns["thrust"].append(views.thrust.sum(dim=1).cpu().numpy().copy())
        columns["tilt"].append(views.tilt.cpu().numpy().copy())
        columns["height"].append(views.body_q[base, 2].cpu().numpy().copy())
        to_goal = task.goal.numpy()[:, :2] - views.body_q[base, :2].cpu().numpy()  # goals are reset per episode
        columns["goal"].append(np.hypot(to_goal[:, 0], to_goal[:, 1]))
        columns["active"].append(running.copy())
        columns["wheel_speed"].append(views.wheel_speed.cpu().numpy().copy())  # the observation's may be clamped
        columns["wheel_contact"].append(exact[:, slices["wheel_contact"]].cpu().numpy() > 0.5)
        if "height_scan" in slices:
            columns["scan"].append(exact[:, slices["height_scan"]].cpu().numpy().copy())
        else:  # the 23-value layout observes one ray: cast the grid for the record (same state, same kernel)
            columns["scan"].append(task.scanner.scan(sim.state.physics.body_q, sim.index.base_body).numpy().copy())
        wp.launch(wheel_riser_rise, dim=(n, 2),
                  inputs=[task.scanner.mesh.id, sim.state.physics.body_q, sim.index.wheel_body, sim.index.base_body,
                          radius, RISER_REACH_MARGIN, task.cfg.ground_ray_height, task.cfg.scan.max_distance],
                  outputs=[rise], device=task.device)  # fmt: skip
        columns["wheel_rise"].append(rise.numpy().copy())
        obs = advance(task, controller, obs, running, end)
        # The power this step drew (its last physics substep), read after it: an auto-reset at the step's end
        # clears thrust and energy, not these readings (Simulator.reset_worlds), so an episode's last step
        # keeps its own power, and the reset state's 0 W never counts.
        columns["rotor_power"].append(views.rotor_power.sum(dim=1).cpu().numpy().copy())
        columns["wheel_power"].append(views.wheel_power.sum(dim=1).cpu().numpy().copy())
        if not running.any():
            break
    steps = len(columns["vx"])
    return Trace(
        time=np.arange(steps) * task.control_dt,
        forward_velocity=np.array(columns["vx"]),
        vertical_velocity=np.array(columns["vz"]),
        pitch=np.array(columns["pitch"]),
        thrust=np.array(columns["thrust"]),
        tilt=np.array(columns["tilt"]),
        rotor_power=np.array(columns["rotor_power"]),
        wheel_power=np.array(columns["wheel_power"]),
        height=np.array(columns["height"]),
        wheel_speed=np.array(columns["wheel_speed"]),
        wheel_contact=np.array(columns["wheel_contact"]),
        goal_distance=np.array(columns["goal"]),
        weight=sim.robot.total_mass * sim.config.gravity,
        active=np.array(columns["active"]),
        end_reason=end,
        scan=np.array(columns["scan"]),
        scan_offsets=task.cfg.scan.offsets(),
        step_height=step_height,
        wheel_rise=np.array(columns["wheel_rise"]),
        body_rate=np.array(columns["body_rate"]),
    )
