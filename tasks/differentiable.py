"""The stair task, closed loop and differentiable: observations, dynamics and reward on Warp tapes.

:class:`DifferentiableStairTask` runs the task's fixed-goal terrains (single stair, 8 cm gap, flat) on a
``SimConfig.for_gradients()`` simulator (SemiImplicit, 5e-5 s). One control step is one
``torch.autograd.Function`` (:class:`_ControlStep`): the action (N, 6) and the control-step state in, the
surrogate reward (N,), the next observation (N, size) and the next state out. Its forward records the
action mapping, the ``decimation`` physics steps, the goal command, the 6x6 height scan
(``wp.mesh_query_ray`` has an adjoint), the observation and the surrogate reward
(``dbee.kernels.surrogate``) on a tape of its own; its backward seeds that tape with torch's output
gradients and hands back the gradients of the action and the incoming state. Torch chains the steps, so a
policy ``a_t = pi(o_t)`` receives d(return)/d(theta) through every observation it saw: two Warp<->torch
crossings per control step, all zero-copy.

The state that links two control steps is what the next physics step reads: base/body poses and twists
(``body_q``, ``body_qd``), the rotor speeds, servo setpoints, wheel PI integrals and torques, the energy
meter, and the previous command (the rotor and servo command delays read it).

What differs from :class:`dbee.tasks.stair.StairTask` (the MuJoCo task that PPO trains on and evaluation
uses), and why:

- solver: SemiImplicit penalty contacts at 5e-5 s (``docs/design.md``: the one Newton solver whose tape
  gradients agree with finite differences); MuJoCo's are not differentiable in Newton 1.8;
- reward: the surrogate of ``kernels/surrogate.py`` (smooth tilt and goal terms, no collision penalty);
- episode ends are checked per step (goal within ``goal_radius``, a propeller strike, out of bounds: the
  world's later rewards are masked out) but worlds restart only at window boundaries (:meth:`cut`), where
  the gradient is cut anyway; time-outs are detected there too, so they always fall on a boundary;
- no domain randomisation (a differentiable rollout of one nominal model); the spawn is jittered instead;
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
from dbee.kernels.surrogate import surrogate_reward
from dbee.tasks.stair import StairTaskConfig, build_terrain

from dbee import terrain as terrains
from dbee.actuation import ActionMapping
from dbee.bridge import from_torch, to_torch
from dbee.learning.differentiable import SurrogateReward, set_contact_stiffness
from dbee.observation import ObservationLayout
from dbee.sensors import HeightScanner
from dbee.sim import COMMAND_SIZE, SimConfig, Simulator

LINK_FIELDS = ("rotor_speed", "servo_setpoint", "wheel_integral", "wheel_torque", "energy")
"""Actuator states the next physics step reads (besides body_q, body_qd and the previous command)."""


@dataclass(frozen=True)
class DifferentiableTaskConfig:
    """Settings of the differentiable task; terrain, observation, actuation and reward constants come from
    ``task`` (the MuJoCo task's config), so both see the same stair and the same reward weights."""

    task: StairTaskConfig = field(default_factory=lambda: StairTaskConfig(terrain="single_stair", world_count=64))
    episode_length_s: float = 4.0  # [s] the single stair takes ~1 s; shorter than the MuJoCo task's 20 s
    spawn_jitter: float = 0.05  # [m] half-width of the uniform spawn offset in x and y
    yaw_jitter: float = 0.1  # [rad] half-width of the uniform spawn yaw
    contact_stiffness: float | None = None  # [N/m]; None: the asset's 1e4
    physics_dt: float = 5.0e-5  # [s] SemiImplicit's stable step (docs/design.md)
    proximity_width: float = 0.05  # [m] sigmoid width of the smooth goal bonus (kernels/surrogate.py)
    tilt_eps: float = 1.0e-3  # [-] smoothing of sqrt|g| in the tilt term
    energy_weight: float | None = None  # None: the task's weight; refinement may stress energy (stated with runs)

    def __post_init__(self) -> None:
        if self.task.terrain not in ("single_stair", "gap8", "flat"):
            raise ValueError(
                f"DifferentiableTaskConfig.task.terrain = {self.task.terrain!r}: the differentiable task builds "
                "fixed-goal tiles only; use single_stair, gap8 or flat"
            )
        if self.episode_length_s <= 0.0:
            raise ValueError(f"DifferentiableTaskConfig.episode_length_s = {self.episode_length_s}: must be > 0")

    def surrogate(self) -> SurrogateReward:
        t = self.task
        weights = list(t.weights.as_array().tolist())
        if self.energy_weight is not None:
            weights[2] = float(self.energy_weight)
        return SurrogateReward(
            weights=tuple(weights), goal_radius=t.goal_radius, terminal_reward=t.terminal_reward,
            proximity_width=self.proximity_width, align_speed=t.align_speed, energy_scale=t.energy_scale,
            speed_limit=t.speed_limit, tilt_gains=t.tilt_gains, tilt_eps=self.tilt_eps,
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
        self.layout = ObservationLayout(t.observation)
        self.mapping = ActionMapping(mode=t.actuation)
        self.reward_cfg = cfg.surrogate()
        self.terrain, _, _ = build_terrain(t)
        folder = Path(t.terrain_dir) if t.terrain_dir is not None else Path(tempfile.mkdtemp(prefix="dbee-dterrain-"))
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{self.terrain.name}.usda"
        terrains.write_usd(self.terrain, path)
        self.sim = Simulator(
            SimConfig.for_gradients(world_count=t.world_count, device=t.device, physics_dt=cfg.physics_dt, terrain=path)
        )
        if cfg.contact_stiffness is not None:
            set_contact_stiffness(self.sim, cfg.contact_stiffness)
        sim, n, dev = self.sim, t.world_count, self.sim.device
        self.world_count, self.device = n, dev
        self.torch_device = to_torch(sim.command).device
        self.control_dt = sim.control_dt
        self.max_episode_steps = int(round(cfg.episode_length_s / sim.control_dt))
        self.scanner = HeightScanner(self.terrain, n, dev, t.scan)
        q0 = sim.index.free_q_start[0]
        rest = float(sim.model.joint_q.numpy()[q0 + 2]) + t.spawn_clearance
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
        self.finished: list[dict] = []  # per finished episode: success, energy [J], length [steps]
        self.base = sim.index.base_body.numpy()
        self.base_t = torch.as_tensor(self.base, dtype=torch.long, device=tdev)
        self.goal_t = torch.as_tensor(self.goal_np, device=tdev)
        self._restart = wp.zeros(n, dtype=bool, device=dev)
        self.link: _Link | None = None
        self.obs: torch.Tensor | None = None
        # Physics buffers per control step of a window, reused window after window: allocating 400 states
        # and contact sets per control step costs as much as the launches. A window's graph must therefore be
        # backpropagated (or dropped) before the next cut(); _ControlStep.backward checks the window id.
        self._buffers: list[list] = []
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
        if self._window_step == len(self._buffers):
            self._buffers.append(self.sim.rollout_buffers(1))
        outputs = _ControlStep.apply(self, self.link, action, *self.link.views)
        self._window_step += 1
        reward, obs = outputs[0], outputs[1]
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

    def statistics(self, clear: bool = True) -> dict:
        """Means over the episodes finished since the last clear: success rate, energy [J], length [s]."""
        eps = self.finished
        if clear:
            self.finished = []
        if not eps:
            return {}
        return {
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

    def _detached_link(self) -> _Link:
        """Fresh (graph-free) copies of the simulator's current state: a window starts from constants."""
        state = self.sim.states[0]
        arrays = [wp.clone(state.physics.body_q), wp.clone(state.physics.body_qd)]
        arrays += [wp.clone(getattr(state.actuators, name)) for name in LINK_FIELDS]
        arrays.append(wp.clone(self.sim.previous_command))
        for a in arrays:
            a.requires_grad = True
        return _Link(arrays, [to_torch(a) for a in arrays])

    def _state_of(self, link: _Link):
        """A SimState whose arrays are ``link``'s (the first physics step of the next control step reads it)."""
        state = self.sim.new_state()
        state.physics.body_q, state.physics.body_qd = link.arrays[0], link.arrays[1]
        for name, a in zip(LINK_FIELDS, link.arrays[2:-1], strict=True):
            setattr(state.actuators, name, a)
        return state

    def _observe(self, state, action: wp.array, tape_outputs: list) -> wp.array:
        """Goal command, height scan and observation of ``state`` (recorded on the active tape, if any)."""
        n, dev, sim = self.world_count, self.device, self.sim
        phys = state.physics
        goal_cmd = wp.zeros((n, 3), dtype=float, device=dev, requires_grad=True)
        wp.launch(goal_command, dim=n, inputs=[phys.body_q, sim.index.base_body, self.goal, 1e-6], outputs=[goal_cmd],
                  device=dev)  # fmt: skip
        c = self.scanner.config
        if self.layout.variant == "scan6x6":
            heights = wp.zeros(self.scanner.values.shape, dtype=float, device=dev, requires_grad=True)
            wp.launch(
                height_scan, dim=heights.shape,
                inputs=[self.scanner.mesh.id, phys.body_q, sim.index.base_body, self.scanner.offsets,
                        c.ray_start_height, c.max_distance, c.miss_value],
                outputs=[heights], device=dev,
            )  # fmt: skip
        else:
            heights = wp.clone(self.scanner.ahead(phys.body_q, phys.body_qd, sim.index.base_body))
        obs = wp.zeros((n, self.layout.size), dtype=float, device=dev, requires_grad=True)
        wp.launch(
            assemble_observation, dim=n,
            inputs=[phys.body_q, phys.body_qd, sim.index.base_body, state.actuators.wheel_speed, self.wheel_flag,
                    goal_cmd, heights, action],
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
        energy = self.link.views[2 + LINK_FIELDS.index("energy")].detach()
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
            self.finished.append({"success": bool(reached[i]), "energy": float(energy[i]), "length": int(steps[i])})


class _ControlStep(torch.autograd.Function):
    """(action, link_t views) -> (reward_t, obs_{t+1}, link_{t+1} views).

    Two tapes per control step: the dynamics (action -> command -> physics steps) and the read-out (goal
    command, height scan, observation, reward) of the new state; the wheel contact flags, which have no
    gradient, are launched between them, off both tapes.
    """

    @staticmethod
    def forward(ctx, task: DifferentiableStairTask, link: _Link, action: torch.Tensor, *views: torch.Tensor):
        sim, n, dev, r, m = task.sim, task.world_count, task.device, task.reward_cfg, task.mapping
        a = action.detach().to(torch.float32).contiguous()
        a_wp = from_torch(a)
        a_wp.requires_grad = True
        start = task._state_of(link)
        command = wp.zeros((n, COMMAND_SIZE), dtype=float, device=dev, requires_grad=True)
        reward = wp.zeros((1, n), dtype=float, device=dev, requires_grad=True)
        wheels, servos, rotors = m.enabled
        dynamics = wp.Tape()
        with dynamics:
            wp.launch(action_to_command, dim=n,
                      inputs=[a_wp, m.wheel_scale, m.tilt_scale, m.rotor_scale, wheels, servos, rotors],
                      outputs=[command], device=dev)  # fmt: skip
            states = sim.rollout([command], start=start, previous=link.arrays[-1],
                                 buffers=task._buffers[task._window_step])  # fmt: skip
        after = states[-1]
        task._contact_flags(after)
        keep: list = []
        readout = wp.Tape()
        with readout:
            obs = task._observe(after, a_wp, keep)
            wp.launch(
                surrogate_reward, dim=n,
                inputs=[after.physics.body_q, after.physics.body_qd, sim.index.base_body, task.goal,
                        task.start_distance, keep[0], after.actuators.energy, start.actuators.energy, task.weights, 0,
                        r.goal_radius, r.terminal_reward, r.proximity_width, r.align_speed, r.energy_scale,
                        r.speed_limit, *r.tilt_gains, r.tilt_eps],
                outputs=[reward], device=dev,
            )  # fmt: skip
        out_arrays = [after.physics.body_q, after.physics.body_qd]
        out_arrays += [getattr(after.actuators, name) for name in LINK_FIELDS] + [command]
        task._pending = _Link(out_arrays, [to_torch(x) for x in out_arrays])
        ctx.saved = (dynamics, readout, link, a_wp, reward, obs, out_arrays, states, keep)
        ctx.window = (task, task.window_id)
        return (to_torch(reward)[0].clone(), to_torch(obs).clone(), *task._pending.views)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_reward, grad_obs, *grad_link):
        task, window = ctx.window
        if task.window_id != window:
            raise RuntimeError("backward of a window whose physics buffers a later cut() reused: call backward "
                               "(or drop the graph) before the next window")  # fmt: skip
        dynamics, readout, link, a_wp, reward, obs, out_arrays, _, _ = ctx.saved
        # The next step's gradient w.r.t. this step's outgoing state first (assigned), then the read-out
        # tape adds its share to the same buffers, then the dynamics tape carries the sum back.
        for arr, g in zip(out_arrays, grad_link, strict=True):
            arr.grad.assign(from_torch(g.to(torch.float32).contiguous(), dtype=arr.dtype))
        readout.backward(grads={reward: from_torch(grad_reward.to(torch.float32).reshape(1, -1).contiguous()),
                                obs: from_torch(grad_obs.to(torch.float32).contiguous())})  # fmt: skip
        dynamics.backward()
        grad_action = to_torch(a_wp.grad).clone()
        grad_in = [to_torch(x.grad).clone() for x in link.arrays]
        readout.zero()
        dynamics.zero()
        ctx.saved = None  # the per-physics-step buffers go with the tapes
        return (None, None, grad_action, *grad_in)
