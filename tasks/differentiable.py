"""The stair task, closed loop and differentiable: observations, dynamics and reward on Warp tapes.

:class:`DifferentiableStairTask` runs the task's fixed-goal terrains (single stair, 8 cm gap, flat) on a
differentiable simulator: the fused solver at 1e-3 s (``dbee.articulated``, the default) or SemiImplicit at
5e-5 s (``DifferentiableTaskConfig.solver``). One control step is one
``torch.autograd.Function`` (:class:`_ControlStep`): the action (N, 6) and the control-step state in, the
surrogate reward (N,), the next observation (N, size) and the next state out. Its forward records the
action mapping, the ``decimation`` physics steps, the goal command, the 6x6 height scan
(``wp.mesh_query_ray`` has an adjoint), the observation and the surrogate reward
(``dbee.kernels.surrogate``) on a tape of its own; its backward seeds that tape with torch's output
gradients and hands back the gradients of the action and the incoming state. Torch chains the steps, so a
policy ``a_t = pi(o_t)`` receives d(return)/d(theta) through every observation it saw: two Warp<->torch
crossings per control step, all zero-copy.

The state that links two control steps is what the next physics step reads: the bodies' poses and twists
(``body_q``, ``body_qd``; the fused solver's joint coordinates ``joint_q``, ``joint_qd`` too), the rotor speeds,
servo setpoints, wheel PI integrals and torques, the energy meter, and the previous command (the rotor and servo
command delays read it).

What differs from :class:`dbee.tasks.stair.StairTask` (the MuJoCo task that PPO trains on and evaluation
uses), and why:

- solver: the fused reduced-coordinate dynamics with implicit penalty contacts at 1e-3 s (``docs/design.md``, "The
  fused solver": within millimetres of MuJoCo's trajectories on the same commands), or Newton's SemiImplicit at
  5e-5 s; MuJoCo's contacts are not differentiable in Newton 1.8; the wheel motors' torque slew limit is smooth
  (``smooth_torque_slew``);
- reward: the surrogate of ``kernels/surrogate.py`` (smooth tilt and goal terms; the collision penalty as a
  smooth propeller-clearance penalty, ``clearance_width``);
- episode ends are checked per step (goal within ``goal_radius``, a propeller strike, out of bounds: the
  world's later rewards are masked out) but worlds restart only at window boundaries (:meth:`cut`), where
  the gradient is cut anyway; time-outs are detected there too, so they always fall on a boundary;
- domain randomisation as the MuJoCo task's (``task.randomization``, :mod:`dbee.tasks.randomization`: mass,
  inertia, friction, thrust, servo speed per world and episode), drawn from its own stream, so the same
  distribution of robots but not the same robots, except that the wheels keep their nominal mass and inertia
  (SemiImplicit's stability); the spawn is the stair tiles' fixed point unless
  ``spawn_jitter``/``yaw_jitter`` ask for more (until 2026-12-22 the task had no randomisation and jittered
  the spawn by 5 cm and 0.1 rad instead, a start the MuJoCo task never gives on these tiles);
- terrains: fixed-goal tiles only (the pyramid's curriculum and random goals are not built here).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import warp as wp
from dbee.kernels.actuation import action_to_command
from dbee.kernels.contact import propeller_strike, wheel_contact
from dbee.kernels.goal import goal_command
from dbee.kernels.height_scan import height_scan
from dbee.kernels.observation import assemble_observation
from dbee.kernels.surrogate import propeller_clearance, surrogate_reward
from dbee.tasks.randomization import DomainRandomization
from dbee.tasks.stair import TARGET_TERMS, StairTaskConfig, build_terrain

from dbee import terrain as terrains
from dbee.actuation import ActionMapping
from dbee.bridge import from_torch, to_torch
from dbee.capture import CapturedCall
from dbee.learning.differentiable import SurrogateReward, set_contact_stiffness
from dbee.observation import ObservationLayout
from dbee.sensors import HeightScanner
from dbee.sim import COMMAND_SIZE, STATIC_SHAPE_FRICTION, SimConfig, Simulator

DIFFERENTIABLE_SOLVER_DT = {"fused": 1.0e-3, "semi_implicit": 5.0e-5}
"""[s] each differentiable solver's physics step: the largest whose trajectories and gradients were measured to hold
(docs/results.md, "Gradients through ground contact"; SemiImplicit: docs/design.md's solver decision)."""

LINK_FIELDS = ("rotor_speed", "servo_setpoint", "wheel_integral", "wheel_torque", "energy")
"""Actuator states the next physics step reads (besides the physics state and the previous command)."""

PHYSICS_FIELDS = {"semi_implicit": ("body_q", "body_qd"), "fused": ("body_q", "body_qd", "joint_q", "joint_qd")}
"""The physics arrays that link two control steps, per solver: what it integrates (SemiImplicit the bodies, the
fused solver the joint coordinates) and the bodies' poses and twists the actuators read at the next step."""


@dataclass(frozen=True)
class DifferentiableTaskConfig:
    """Settings of the differentiable task; terrain, observation, actuation and reward constants come from
    ``task`` (the MuJoCo task's config), so both see the same stair and the same reward weights."""

    # Its observations are exact (the gradient model's): task.sensing is read only by the MuJoCo task that judges it.
    task: StairTaskConfig = field(default_factory=lambda: StairTaskConfig(terrain="single_stair", world_count=64))
    episode_length_s: float = 4.0  # [s] the single stair takes ~1 s; shorter than the MuJoCo task's 20 s
    # The MuJoCo task spawns on the stair tiles at one point, heading +x (StairTask.spawn_half_width 0); the
    # randomised robots (task.randomization) make the worlds differ. A jitter widens the starts beyond it.
    spawn_jitter: float = 0.0  # [m] half-width of the uniform spawn offset in x and y
    # [m] spawn height above resting on the wheels; None: the MuJoCo task's (task.spawn_clearance, 15 mm, clear of
    # micro-geometry bumps). A drop lands within the first window, and the landing's impacts make the return's tape
    # gradient jump from point to point: over 40 ms from a 15 mm drop, d(base x)/d(wheel action) read 0.0047 to
    # 0.0116 (once -0.0065) across +-1e-3, against 0.218 to 0.279, smooth, from rest (2026-12-25, fused, CPU).
    spawn_clearance: float | None = None
    yaw_jitter: float = 0.0  # [rad] half-width of the uniform spawn yaw
    contact_stiffness: float | None = None  # [N/m]; None: the asset's (1e5 on the paper's robot, 1e4 on the 5-inch)
    # [-] every contact friction coefficient times this (before randomisation), a calibration knob against
    # MuJoCo: SemiImplicit's penalty friction grips less than MuJoCo's soft-constraint friction at the same
    # coefficient. Replaying one MuJoCo rollout's actions open loop, the landed wheel spins at 48-66 rad/s
    # under SemiImplicit with the asset's 0.8 and at -13 to 14 rad/s with 2x, against -11 to 25 under MuJoCo;
    # closed loop, 16 worlds could not tell 2x from 1x (docs/notebook/2026-12-24.md, 2026-12-22), so 1.
    friction_scale: float = 1.0
    # "fused" (dbee.articulated: the robot's reduced-coordinate dynamics, one launch per physics step, implicit
    # contacts, stable at 1e-3 s) or "semi_implicit" (Newton's, whose joint springs need 5e-5 s: the task before
    # 2026-12-25's third session). physics_dt None: the solver's own (DIFFERENTIABLE_SOLVER_DT).
    solver: str = "fused"
    physics_dt: float | None = None  # [s]
    # The wheel motors' torque slew limit as a smooth saturation (SimConfig.smooth_torque_slew): the hard clamp
    # made the closed-loop tape gradient jump from point to point (dbee.kernels.drives.slew_limited)
    smooth_torque_slew: bool = True
    proximity_width: float = 0.05  # [m] sigmoid width of the smooth goal bonus (kernels/surrogate.py)
    tilt_eps: float = 1.0e-3  # [-] smoothing of sqrt|g| in the tilt term
    # [m] sigmoid width of the smooth propeller-strike penalty (kernels/surrogate.py propeller_clearance); None:
    # no such penalty (the surrogate before 2026-12-15, whose refinement traded strikes for energy). 5 mm: the
    # penalty and its gradient act within ~3 cm of the terrain (-0.045 per point and step at 3 cm), where a
    # tilted arm at 1 m/s is one or two control steps (2 cm each) from a strike, and are < 0.001 beyond 5 cm.
    clearance_width: float | None = 0.005
    energy_weight: float | None = None  # None: the task's weight; refinement may stress energy (stated with runs)
    capture_graphs: bool = True  # replay each window step's forward, backward and zeroing as graphs (CPU and CUDA)

    def __post_init__(self) -> None:
        if self.solver not in DIFFERENTIABLE_SOLVER_DT:
            raise ValueError(f"DifferentiableTaskConfig.solver = {self.solver!r}: choose one of "
                             f"{tuple(DIFFERENTIABLE_SOLVER_DT)}")  # fmt: skip
        if self.task.terrain not in ("single_stair", "gap8", "flat"):
            raise ValueError(
                f"DifferentiableTaskConfig.task.terrain = {self.task.terrain!r}: the differentiable task builds "
                "fixed-goal tiles only; use single_stair, gap8 or flat"
            )
        if self.episode_length_s <= 0.0:
            raise ValueError(f"DifferentiableTaskConfig.episode_length_s = {self.episode_length_s}: must be > 0")
        if not self.friction_scale > 0.0:
            raise ValueError(f"DifferentiableTaskConfig.friction_scale = {self.friction_scale}: must be > 0 "
                             "(1 keeps the asset's friction)")  # fmt: skip
        if self.clearance_width is not None and self.clearance_width <= 0.0:
            raise ValueError(f"DifferentiableTaskConfig.clearance_width = {self.clearance_width}: must be > 0 m "
                             "(None turns the propeller-clearance penalty off)")  # fmt: skip

    @property
    def step_dt(self) -> float:
        """[s] the physics step: ``physics_dt``, or the solver's own."""
        return DIFFERENTIABLE_SOLVER_DT[self.solver] if self.physics_dt is None else self.physics_dt

    def surrogate(self, control_dt: float) -> SurrogateReward:
        """The surrogate's settings from the task's; ``control_dt`` [s] turns the progress speed into a step."""
        t = self.task
        weights = list(t.weights.as_array().tolist())
        if self.energy_weight is not None:
            weights[2] = float(self.energy_weight)
        return SurrogateReward(
            weights=tuple(weights), goal_radius=t.goal_radius, terminal_reward=t.terminal_reward,
            proximity_width=self.proximity_width, align_speed=t.align_speed, energy_scale=t.energy_scale,
            speed_limit=t.speed_limit, tilt_gains=t.tilt_gains, tilt_eps=self.tilt_eps,
            target_form=TARGET_TERMS.index(t.target_term), progress_step=t.progress_speed * control_dt,
        )  # fmt: skip


@dataclass
class _Link:
    """One control step's boundary: the Warp arrays and their zero-copy torch views (same order)."""

    arrays: list[wp.array]
    views: list[torch.Tensor]


class DifferentiableStairTask:
    """The task in ``world_count`` worlds, differentiable from actions (and through observations) to rewards.

    Use: ``obs = task.reset()``; per window: ``task.cut()``, then ``obs, reward, alive = task.step(action)``
    up to the horizon (``reward`` carries the graph; ``alive`` (N,) bool marks worlds whose episode had
    not ended before this step), then ``task.window_end()`` for the bootstrap masks. Shapes: obs
    (N, layout.size), reward (N,) [-], actions (N, 6) [-] in [-1, 1] (clipped inside, as the task does).
    """

    def __init__(self, cfg: DifferentiableTaskConfig = DifferentiableTaskConfig()):
        self.cfg = cfg
        t = cfg.task
        self.layout = ObservationLayout(t.observation, saturate=t.saturate_observation)
        self.mapping = ActionMapping(mode=t.actuation)
        self.terrain, _, _ = build_terrain(t)
        folder = Path(t.terrain_dir) if t.terrain_dir is not None else Path(tempfile.mkdtemp(prefix="dbee-dterrain-"))
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{self.terrain.name}.usda"
        terrains.write_usd(self.terrain, path)
        # The task's robot and accounting: before 2026-12-25 the asset was dropped here, so SHAC and refinement ran
        # the shipped robot whatever override StairTaskConfig.asset named.
        asset = {} if t.asset is None else {"asset": Path(t.asset)}
        self.sim = Simulator(
            SimConfig.for_gradients(
                world_count=t.world_count, device=t.device, solver=cfg.solver, physics_dt=cfg.step_dt, terrain=path,
                smooth_torque_slew=cfg.smooth_torque_slew,
                wheel_power=t.wheel_power, friction_combination=t.friction_combination, **asset,
            )
        )  # fmt: skip
        if cfg.contact_stiffness is not None:
            set_contact_stiffness(self.sim, cfg.contact_stiffness)
        if cfg.friction_scale != 1.0:  # the pair's value times the scale: both solvers average robot and ground
            model = self.sim.model
            mu, robot = model.shape_material_mu.numpy(), model.shape_body.numpy() >= 0
            mu[robot] = (mu[robot] + STATIC_SHAPE_FRICTION) * cfg.friction_scale - STATIC_SHAPE_FRICTION
            model.shape_material_mu.assign(mu)
        # An offset keeps its robots apart from the MuJoCo task's of the same seed: the same distribution.
        # On SemiImplicit the wheels keep their nominal mass and inertia: lighter ones break it
        # (tasks/randomization.py); the fused solver randomises them as the MuJoCo task does.
        fixed = self.sim.index.wheel_body.numpy().ravel() if cfg.solver == "semi_implicit" else ()
        self.randomizer = DomainRandomization(self.sim, t.randomization, t.seed + 1, fixed)
        self.episode_starts = wp.zeros(1, dtype=int, device=self.sim.device)  # restarts so far: the stream's index
        sim, n, dev = self.sim, t.world_count, self.sim.device
        self.world_count, self.device = n, dev
        self.torch_device = to_torch(sim.command).device
        self.control_dt = sim.control_dt
        self.reward_cfg = cfg.surrogate(sim.control_dt)
        self.max_episode_steps = int(round(cfg.episode_length_s / sim.control_dt))
        self.scanner = HeightScanner(self.terrain, n, dev, t.scan)
        q0 = sim.index.free_q_start[0]
        clearance = t.spawn_clearance if cfg.spawn_clearance is None else cfg.spawn_clearance
        rest = float(sim.model.joint_q.numpy()[q0 + 2]) + clearance
        goal_distance = t.goal_distance if t.goal_distance is not None else 2.0
        self.spawn = np.array([self.terrain.spawn[0], self.terrain.spawn[1], rest], np.float32)
        self.goal_np = self.spawn + np.array([goal_distance, 0.0, 0.0], np.float32)
        self.goal_np[2] = 0.0
        self.goal = wp.array(np.tile(self.goal_np, (n, 1)), dtype=wp.vec3, device=dev)
        self.start_distance = wp.array(np.full(n, goal_distance, np.float32), device=dev)
        self.weights = wp.array(np.asarray(self.reward_cfg.weights, np.float32), dtype=float, device=dev)
        self.wheel_radius = wp.array(np.asarray(sim.robot.wheel_radius, np.float32), dtype=float, device=dev)
        self.propeller_radius = wp.array(np.asarray(sim.robot.propeller_radius, np.float32), dtype=float, device=dev)
        self.contact_bits = wp.zeros((n, 2), dtype=int, device=dev)
        self.wheel_flag = wp.zeros((n, 2), dtype=float, device=dev)
        self.strike = wp.zeros(n, dtype=int, device=dev)
        self.rng = np.random.default_rng(t.seed)
        tdev = self.torch_device
        self.episode_step = torch.zeros(n, dtype=torch.long, device=tdev)
        self.alive = torch.ones(n, dtype=torch.bool, device=tdev)
        self.reached = torch.zeros(n, dtype=torch.bool, device=tdev)
        self.episode_energy = torch.zeros(n, device=tdev)
        self.last_action = torch.zeros(n, COMMAND_SIZE, device=tdev)
        self.finished: list[dict] = []  # per finished episode: world, success, energy [J], length [steps]
        self.base = sim.index.base_body.numpy()
        self.base_t = torch.as_tensor(self.base, dtype=torch.long, device=tdev)
        self.physics_fields = PHYSICS_FIELDS[cfg.solver]
        # (world, control step) gradients cut for a non-finite adjoint (backward_finite) since the last
        # statistics(); a device tensor, read there
        self.gradient_cuts = torch.zeros((), dtype=torch.long, device=tdev)
        self.goal_t = torch.as_tensor(self.goal_np, device=tdev)
        self._restart = wp.zeros(n, dtype=bool, device=dev)
        self._window_start = self._allocate_link()  # fixed addresses: the first step's graph reads them
        self.link: _Link | None = None
        self.obs: torch.Tensor | None = None
        # Buffers per control step of a window, reused window after window: allocating 400 states and
        # contact sets per control step costs as much as the launches, and fixed addresses let each step's
        # launches replay as graphs. A window's autograd graph must therefore be backpropagated (or dropped)
        # before the next cut(); _ControlStep.backward checks the window id.
        self._steps: list[_WindowStep] = []
        self._window_step = 0
        self.window_id = 0

    # ------------------------------------------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        return self.layout.size

    def reset(self) -> torch.Tensor:
        """Start an episode in every world; returns the first observation (N, size), no graph."""
        self.sim.reset()
        self.obs = None
        self.window_id += 1
        self._window_step = 0
        self._restart_worlds(np.ones(self.world_count, bool))
        return self.obs

    def cut(self) -> torch.Tensor:
        """Start a window: restart the worlds whose episode ended or timed out, cut the graph; returns the
        window's first observation (N, size) without a graph."""
        self.window_id += 1
        self._window_step = 0
        ended = (~self.alive) | (self.episode_step >= self.max_episode_steps)
        mask = ended.cpu().numpy()
        self._record_finished(mask)
        self.sim.states[0].assign(self._state_of(self.link))
        self.sim.previous_command.assign(self.link.arrays[-1])
        if mask.any():
            self._restart_worlds(mask)
        else:
            self.link = self._detached_link()
            self.obs = self.obs.detach()
        return self.obs

    def step(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One control step; returns ``(obs, reward, alive)``: the next observation (N, size) and the
        surrogate reward (N,), both differentiable, and ``alive`` (N,) bool (the episode had not ended
        before this step: the caller masks rewards with it)."""
        n = self.world_count
        if action.shape != (n, COMMAND_SIZE):
            raise ValueError(f"action has shape {tuple(action.shape)}; expected ({n}, {COMMAND_SIZE})")
        if not bool(torch.isfinite(action).all()):
            raise ValueError("action holds NaN or inf: the policy diverged; lower the learning rate")
        alive = self.alive.clone()
        if self._window_step == len(self._steps):
            self._steps.append(_WindowStep(self, self.link))
        step = self._steps[self._window_step]
        outputs = _ControlStep.apply(step, self.link, action, *self.link.views)
        self._window_step += 1
        reward, obs = outputs[0], outputs[1]
        # A world whose physics blew up (SemiImplicit's penalty contacts under a violent impact; seen with a
        # tumbling robot hitting the ground at 1.2 m/s and 18 rad/s) ends its episode here as a failure
        # (_update_ends), and nothing of it may reach the policy: its observation and reward become zeros, and
        # its gradients through this and later steps are dropped (step.grad_mask), since adjoints through a
        # non-finite state are NaN even under a zero seed.
        finite = torch.isfinite(obs).all(dim=1) & torch.isfinite(reward)
        step.grad_mask = alive & finite
        if not bool(finite.all()):
            obs = torch.where(finite[:, None], obs, torch.zeros_like(obs))
            reward = torch.where(finite, reward, torch.zeros_like(reward))
        self.link = self._pending
        self.obs = obs
        self.last_action = action.detach().clone()
        self.episode_step += alive.long()
        self._update_ends()
        return obs, reward, alive

    def window_end(self) -> tuple[torch.Tensor, torch.Tensor]:
        """After a window: ``(bootstrap, terminal)`` (N,) bool: worlds whose return continues past the window
        (alive, time-outs included: bootstrap V) and worlds whose episode ended by a terminal event."""
        return self.alive.clone(), ~self.alive

    def take_finished(self) -> list[dict]:
        """The episodes recorded since the last take (at window starts, :meth:`cut`), each ``{"world", "success",
        "energy" [J], "length" [control steps]}``, and forget them (``statistics`` sees them no more)."""
        taken, self.finished = self.finished, []
        return taken

    def graph_setup_seconds(self) -> float:
        """[s] spent so far running each window step's forward, backward and zeroing for the first time and
        capturing them (:attr:`dbee.capture.CapturedCall.setup_seconds`): the task's start-up beyond replays."""
        calls = [call for step in self._steps for call in (step.forward, step.backward, step.zero)]
        return sum(call.setup_seconds for call in calls)

    def statistics(self, clear: bool = True) -> dict:
        """Means over the episodes finished since the last clear: success rate, energy [J], length [s]; and
        ``gradient_cuts``: (world, control step) gradients cut for a non-finite adjoint (:func:`backward_finite`)."""
        eps = self.finished
        cuts = int(self.gradient_cuts)
        if clear:
            self.finished = []
            self.gradient_cuts.zero_()
        if not eps:
            return {"gradient_cuts": cuts} if cuts else {}
        return {
            "gradient_cuts": cuts,
            "episodes": len(eps),
            "success_rate": float(np.mean([e["success"] for e in eps])),
            "energy_j": float(np.mean([e["energy"] for e in eps])),
            "length_s": float(np.mean([e["length"] for e in eps])) * self.control_dt,
        }

    # ------------------------------------------------------------------------------------------------

    def _restart_worlds(self, mask: np.ndarray) -> None:
        """New episodes in the worlds of ``mask`` (N,) bool: spawn, zero the actuators, observe (no graph)."""
        sim, n, dev = self.sim, self.world_count, self.device
        count = int(mask.sum())
        pos = np.tile(self.spawn, (n, 1))
        jitter = self.cfg.spawn_jitter
        pos[mask, :2] += self.rng.uniform(-jitter, jitter, (count, 2)).astype(np.float32)
        yaw = np.zeros(n, np.float32)
        yaw[mask] = self.rng.uniform(-self.cfg.yaw_jitter, self.cfg.yaw_jitter, count)
        quat = np.zeros((n, 4), np.float32)
        quat[:, 2], quat[:, 3] = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
        mask_wp = wp.array(mask, dtype=bool, device=dev)
        self.randomizer.apply(mask_wp, self.episode_starts)
        self.episode_starts.assign(self.episode_starts.numpy() + 1)
        sim.reset_worlds(
            mask_wp, wp.array(pos, dtype=wp.vec3, device=dev), wp.array(quat, dtype=wp.quat, device=dev)
        )  # fmt: skip
        m = torch.as_tensor(mask, device=self.torch_device)
        self.episode_step[m] = 0
        self.alive[m] = True
        self.reached[m] = False
        self.episode_energy[m] = 0.0
        self.last_action[m] = 0.0
        # Observe the restarted worlds; the others keep their observation and contact history.
        bits, flags = wp.clone(self.contact_bits), wp.clone(self.wheel_flag)
        self._restart.assign(mask)
        self._contact_flags(sim.states[0])
        fresh = to_torch(self._observe(sim.states[0], from_torch(self.last_action.contiguous()), [])).clone()
        keep = ~m[:, None]
        to_torch(self.contact_bits).copy_(torch.where(keep, to_torch(bits), to_torch(self.contact_bits)))
        to_torch(self.wheel_flag).copy_(torch.where(keep, to_torch(flags), to_torch(self.wheel_flag)))
        self._restart.zero_()
        self.obs = fresh if self.obs is None else torch.where(keep, self.obs.detach(), fresh)
        self.link = self._detached_link()

    def _allocate_link(self) -> _Link:
        arrays = [wp.zeros_like(a, requires_grad=True) for a in self._link_sources(self.sim.states[0])]
        return _Link(arrays, [to_torch(a) for a in arrays])

    def _detached_link(self) -> _Link:
        """The simulator's current state copied into the window-start buffers (no graph): a window starts
        from constants."""
        link = self._window_start
        for dst, src in zip(link.arrays, self._link_sources(self.sim.states[0]), strict=True):
            wp.copy(dst, src)
        return _Link(link.arrays, [to_torch(a) for a in link.arrays])

    def _link_sources(self, state, command: wp.array | None = None) -> list[wp.array]:
        """``state``'s arrays in link order: the physics fields, LINK_FIELDS, then the command (default: the
        simulator's previous command)."""
        sources = [getattr(state.physics, name) for name in self.physics_fields]
        sources += [getattr(state.actuators, name) for name in LINK_FIELDS]
        return sources + [self.sim.previous_command if command is None else command]

    def link_index(self, name: str) -> int:
        """Position of actuator field ``name`` in a link."""
        return len(self.physics_fields) + LINK_FIELDS.index(name)

    def _state_of(self, link: _Link):
        """A SimState whose arrays are ``link``'s (the first physics step of the next control step reads it)."""
        state = self.sim.new_state()
        count = len(self.physics_fields)
        for name, a in zip(self.physics_fields, link.arrays[:count], strict=True):
            setattr(state.physics, name, a)
        for name, a in zip(LINK_FIELDS, link.arrays[count:-1], strict=True):
            setattr(state.actuators, name, a)
        return state

    def _observe_buffers(self) -> tuple[wp.array, wp.array, wp.array]:
        """Goal command (N, 3), heights and observation (N, size) arrays for :meth:`_observe`."""
        n, dev = self.world_count, self.device
        shape = self.scanner.values.shape if self.layout.variant == "scan6x6" else self.scanner.ahead_values.shape
        return (
            wp.zeros((n, 3), dtype=float, device=dev, requires_grad=True),
            wp.zeros(shape, dtype=float, device=dev, requires_grad=True),
            wp.zeros((n, self.layout.size), dtype=float, device=dev, requires_grad=True),
        )

    def _observe(self, state, action: wp.array, tape_outputs: list, out=None) -> wp.array:
        """Goal command, height scan and observation of ``state`` (recorded on the active tape, if any),
        written into ``out`` (from :meth:`_observe_buffers`; default: new arrays)."""
        n, dev, sim = self.world_count, self.device, self.sim
        phys = state.physics
        goal_cmd, heights, obs = out if out is not None else self._observe_buffers()
        wp.launch(goal_command, dim=n, inputs=[phys.body_q, sim.index.base_body, self.goal, 1e-6], outputs=[goal_cmd],
                  device=dev)  # fmt: skip
        c = self.scanner.config
        if self.layout.variant == "scan6x6":
            wp.launch(
                height_scan, dim=heights.shape,
                inputs=[self.scanner.mesh.id, phys.body_q, sim.index.base_body, self.scanner.offsets,
                        c.ray_start_height, c.max_distance, c.miss_value],
                outputs=[heights], device=dev,
            )  # fmt: skip
        else:
            wp.copy(heights, self.scanner.ahead(phys.body_q, phys.body_qd, sim.index.base_body))
        wp.launch(
            assemble_observation, dim=n,
            inputs=[phys.body_q, phys.body_qd, sim.index.base_body, state.actuators.wheel_speed, self.wheel_flag,
                    goal_cmd, heights, action, *self.layout.limits_args()],
            outputs=[obs], device=dev,
        )  # fmt: skip
        tape_outputs.extend([goal_cmd, heights])
        return obs

    def _contact_flags(self, state) -> None:
        """Wheel contact flags (not differentiable: a flag has no gradient), launched off the tapes."""
        wp.launch(
            wheel_contact, dim=(self.world_count, 2),
            inputs=[self.scanner.mesh.id, state.physics.body_q, self.sim.index.wheel_body, self.wheel_radius,
                    self._restart, self.cfg.task.contact_margin, self.cfg.task.contact_history],
            outputs=[self.contact_bits, self.wheel_flag], device=self.device,
        )  # fmt: skip

    def _update_ends(self) -> None:
        """Per-step episode ends from the new state (torch ops on zero-copy views, no host copy)."""
        t = self.cfg.task
        p = self.link.views[0][self.base_t, :3].detach()
        d = torch.linalg.norm(p[:, :2] - self.goal_t[:2], dim=1)
        wp.launch(
            propeller_strike, dim=self.world_count,
            inputs=[self.scanner.mesh.id, self.link.arrays[0], self.sim.index.arm_body, self.sim.params.rotor_position,
                    self.propeller_radius, t.propeller_rim_points, t.propeller_margin, t.propeller_ray_height],
            outputs=[self.strike], device=self.device,
        )  # fmt: skip
        strike = to_torch(self.strike).bool()
        spawn = torch.as_tensor(self.spawn, device=self.torch_device)
        out = (p[:, 2] > t.out_of_bounds_height) | ((p[:, :2] - spawn[:2]).abs() > t.out_of_bounds_extent).any(dim=1)
        out |= ~torch.isfinite(p).all(dim=1)
        goal = d < t.goal_radius
        energy = self.link.views[self.link_index("energy")].detach()
        self.episode_energy = torch.where(self.alive, energy, self.episode_energy)
        self.reached |= goal & self.alive
        self.alive &= ~(goal | strike | out)

    def _record_finished(self, mask: np.ndarray) -> None:
        if not mask.any():
            return
        idx = np.flatnonzero(mask)
        reached = self.reached.cpu().numpy()
        energy = self.episode_energy.cpu().numpy()
        steps = self.episode_step.cpu().numpy()
        for i in idx:
            self.finished.append(
                {"world": int(i), "success": bool(reached[i]), "energy": float(energy[i]), "length": int(steps[i])}
            )


class _WindowStep:
    """Everything one control step of a window reads and writes, at addresses fixed for the task's life.

    Its arrays: the action (N, 6) [-], the command (N, 6), the physics buffers of ``decimation`` steps, the
    goal command, heights and observation (N, size), the reward (1, N) [-]. Two tapes record a forward:
    the dynamics (action -> command -> physics steps) and the read-out (goal command, height scan,
    observation, reward) of the new state; the wheel contact flags, which have no gradient, are launched
    between them, off both tapes. Forward, backward and zeroing each replay as a graph from their second
    call on (:class:`dbee.capture.CapturedCall`): a control step is ~10 launches per physics step, 400
    physics steps, so launch overhead dominates eager runs. The incoming link is the previous window
    step's outgoing arrays (or the task's window-start buffers), the same every window.
    """

    def __init__(self, task: DifferentiableStairTask, link: _Link) -> None:
        sim, n, dev = task.sim, task.world_count, task.device
        self.task, self.link_arrays = task, list(link.arrays)
        self.action = wp.zeros((n, COMMAND_SIZE), dtype=float, device=dev, requires_grad=True)
        self.command = wp.zeros((n, COMMAND_SIZE), dtype=float, device=dev, requires_grad=True)
        self.reward = wp.zeros((1, n), dtype=float, device=dev, requires_grad=True)
        self.observed = task._observe_buffers()
        self.buffers = sim.rollout_buffers(1)
        self.start = task._state_of(link)
        after = self.buffers[-1][0]
        self.out_arrays = task._link_sources(after, self.command)
        self.dynamics, self.readout = wp.Tape(), wp.Tape()
        # (N,) bool, set by DifferentiableStairTask.step after each forward: worlds alive before this step with a
        # finite result; the others' gradients are zeroed in backward
        self.grad_mask = torch.ones(n, dtype=torch.bool, device=task.torch_device)
        enabled = task.cfg.capture_graphs
        self.forward = CapturedCall(self._forward, dev, enabled, "differentiable control step (forward)")
        self.backward = CapturedCall(self._backward, dev, enabled, "differentiable control step (backward)")
        self.zero = CapturedCall(self._zero, dev, enabled, "differentiable control step (zeroing)")

    def check_link(self, link: _Link) -> None:
        if any(a.ptr != b.ptr for a, b in zip(link.arrays, self.link_arrays, strict=True)):
            raise RuntimeError("a window step started from other arrays than its graphs were captured on")

    def _forward(self) -> None:
        task, sim, n, dev, r, m = self.task, self.task.sim, self.task.world_count, self.task.device, \
            self.task.reward_cfg, self.task.mapping  # fmt: skip
        wheels, servos, rotors = m.enabled
        self.dynamics, self.readout = wp.Tape(), wp.Tape()
        with self.dynamics:
            wp.launch(action_to_command, dim=n,
                      inputs=[self.action, m.wheel_scale, m.tilt_scale, m.rotor_scale, wheels, servos, rotors],
                      outputs=[self.command], device=dev)  # fmt: skip
            sim.rollout([self.command], start=self.start, previous=self.link_arrays[-1], buffers=self.buffers)
        after = self.buffers[-1][0]
        task._contact_flags(after)
        with self.readout:
            task._observe(after, self.action, [], out=self.observed)
            wp.launch(
                surrogate_reward, dim=n,
                inputs=[after.physics.body_q, self.start.physics.body_q, after.physics.body_qd,
                        sim.index.base_body, task.goal, task.start_distance, self.observed[0],
                        after.actuators.energy, self.start.actuators.energy, task.weights, 0, r.goal_radius,
                        r.terminal_reward, r.proximity_width, r.align_speed, r.energy_scale, r.speed_limit,
                        *r.tilt_gains, r.tilt_eps, r.target_form, r.progress_step],
                outputs=[self.reward], device=dev,
            )  # fmt: skip
            if task.cfg.clearance_width is not None:
                t = task.cfg.task
                wp.launch(
                    propeller_clearance, dim=(n, 2 * (t.propeller_rim_points + 1)),
                    inputs=[task.scanner.mesh.id, after.physics.body_q, sim.index.arm_body, sim.params.rotor_position,
                            task.propeller_radius, 0, t.propeller_rim_points, t.propeller_margin,
                            task.cfg.clearance_width, -r.terminal_reward * r.weights[6]],
                    outputs=[self.reward], device=dev,
                )  # fmt: skip

    def _backward(self) -> None:
        # The seeds (reward, observation, outgoing link) are in place; the read-out tape adds its share to the
        # outgoing state's gradient, then the dynamics tape carries the sum back to the action and the link.
        self.readout.backward()
        self.dynamics.backward()

    def _zero(self) -> None:
        self.readout.zero()
        self.dynamics.zero()


class _ControlStep(torch.autograd.Function):
    """(action, link_t views) -> (reward_t, obs_{t+1}, link_{t+1} views), through one :class:`_WindowStep`."""

    @staticmethod
    def forward(ctx, step: _WindowStep, link: _Link, action: torch.Tensor, *views: torch.Tensor):
        task = step.task
        step.check_link(link)
        to_torch(step.action).copy_(action.detach())
        step.forward()
        task._pending = _Link(step.out_arrays, [to_torch(x) for x in step.out_arrays])
        ctx.step = step
        ctx.window = task.window_id
        return (to_torch(step.reward)[0].clone(), to_torch(step.observed[2]).clone(), *task._pending.views)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_reward, grad_obs, *grad_link):
        step = ctx.step
        if step.task.window_id != ctx.window:
            raise RuntimeError("backward of a window whose physics buffers a later cut() reused: call backward "
                               "(or drop the graph) before the next window")  # fmt: skip
        for arr, g in zip(step.out_arrays, grad_link, strict=True):
            to_torch(arr.grad).copy_(g)
        to_torch(step.reward.grad)[0].copy_(grad_reward)
        to_torch(step.observed[2].grad).copy_(grad_obs)
        step.backward()
        task = step.task
        action_grad = to_torch(step.action.grad)
        link_grads = [to_torch(x.grad) for x in step.link_arrays]  # each world's rows contiguous (per_world)
        keep = step.grad_mask & backward_finite(action_grad, link_grads)
        task.gradient_cuts += (step.grad_mask & ~keep).sum()  # a device counter: no sync here
        grad_action = torch.where(keep[:, None], action_grad, 0.0)
        grad_in = [torch.where(keep[:, None], per_world(g, keep.shape[0]), 0.0).reshape(g.shape) for g in link_grads]
        step.zero()
        return (None, None, grad_action, *grad_in)


def per_world(values: torch.Tensor, world_count: int) -> torch.Tensor:
    """``values`` as (world_count, -1): every link array holds each world's rows contiguously (bodies and joint
    coordinates replicated world by world, which ``Simulator`` checks; actuators (N, ...))."""
    return values.reshape(world_count, -1)


def backward_finite(action_grad: torch.Tensor, link_grads: list[torch.Tensor]) -> torch.Tensor:
    """(N,) bool: the worlds whose adjoints out of one control step are all finite.

    ``action_grad`` (N, 6); ``link_grads``: the link arrays' gradients, each world's rows contiguous (bodies (5 N, 7
    / 6), joint coordinates (11 N,) / (10 N,), actuators (N, ...)). A world with a finite forward can still overflow
    its adjoint through a stiff penalty contact; one NaN in any world would make the whole parameter gradient NaN
    (the iteration is then skipped: 122 of 137 actor iterations of a 1024-world refinement on 2026-12-21, H100).
    Cutting only that world's gradient at this step keeps the rest: its earlier steps still contribute, as if its
    window ended here."""
    finite = torch.isfinite(action_grad).all(dim=1)
    for g in link_grads:
        finite = finite & torch.isfinite(per_world(g, finite.shape[0])).all(dim=1)
    return finite
