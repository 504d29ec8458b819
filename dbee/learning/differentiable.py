"""A differentiable rollout of the stair task's dynamics and reward, for gradient-assisted policy refinement.

:class:`OpenLoopRewards` runs ``T`` control steps of a :class:`dbee.sim.Simulator` built with
``SimConfig.for_gradients()`` on one ``wp.Tape``: action -> command (``kernels/actuation.py``'s
``action_to_command``, the task's own mapping), the actuator, power/energy and SemiImplicit contact
dynamics (``Simulator.rollout``), the goal command (``kernels/goal.py``) and the surrogate reward
(``kernels/surrogate.py``, how it differs from the task's is stated there). A ``torch.autograd.Function``
makes it a torch op: actions (T, N, 6) in, per-step rewards (T, N) out, d(rewards)/d(actions) by
``tape.backward``. One Warp<->torch crossing each way per rollout, zero-copy through :mod:`dbee.bridge`
(float32 contiguous actions are shared, not copied; float64 ones, e.g. under ``gradcheck``, are cast).

Open loop: the actions are given for the whole horizon, so d(return)/d(theta) of a policy reaches theta
only through the actions torch produced (e.g. from observations treated as constants). A closed-loop
policy (obs_t from the state on the tape, a_t = pi(obs_t) in torch) needs one autograd.Function per
control step (state in, state out): 2 crossings per step, ``2 T`` per rollout; not built yet (issue #5 §2).
The height scan's ``wp.mesh_query_ray`` has an adjoint in Warp 1.19 (``adj_mesh_query_ray``), so a
closed-loop scan could stay on the tape.

Cost: SemiImplicit at 5e-5 s is 400 physics steps per 20 ms control step, each with its own state and
contact buffer on the tape; on a CPU about 1 s forward per control step and world, backward ~2x that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from dbee.actuation import ActionMapping
from dbee.bridge import from_torch, to_torch
from dbee.kernels.actuation import action_to_command
from dbee.kernels.goal import goal_command
from dbee.kernels.reward import TARGET_LEVEL, TARGET_PROGRESS
from dbee.kernels.surrogate import surrogate_reward
from dbee.sim import COMMAND_SIZE, Simulator

# The task's reward weights (tasks/stair.py RewardWeights; dbee.learning may not import dbee.tasks).
TASK_WEIGHTS = (0.2, 1.0, 0.05, 0.3, 0.3, 0.1, 1.0)  # align, target, energy, heading, tilt, speed, terminal


@dataclass(frozen=True)
class SurrogateReward:
    """Settings of the surrogate reward; the task's values (StairTaskConfig) unless a comment says otherwise."""

    weights: tuple[float, ...] = TASK_WEIGHTS
    goal_radius: float = 0.2  # [m]
    terminal_reward: float = 10.0
    proximity_width: float = 0.05  # [m] surrogate only: sigmoid width of the goal-proximity bonus
    align_speed: float = 2.0  # [m/s]
    energy_scale: float = 20.0  # [J]
    speed_limit: float = 3.0  # [m/s]
    tilt_gains: tuple[float, float] = (3.0, 7.0)
    tilt_eps: float = 1.0e-3  # [-] surrogate only: smoothing of sqrt|g| (value within sqrt(eps) = 0.03)
    target_form: int = TARGET_LEVEL  # kernels/reward.py: SPEC's level term, or TARGET_PROGRESS
    progress_step: float = 0.04  # [m] progress form: distance per control step that earns 1 (2 m/s at 0.02 s)

    def __post_init__(self) -> None:
        if len(self.weights) != 7:
            raise ValueError(f"SurrogateReward.weights has {len(self.weights)} entries; expected 7 (task order)")
        if self.proximity_width <= 0.0 or self.tilt_eps <= 0.0:
            raise ValueError("SurrogateReward.proximity_width and tilt_eps must be positive")
        if self.target_form not in (TARGET_LEVEL, TARGET_PROGRESS) or self.progress_step <= 0.0:
            raise ValueError(f"SurrogateReward.target_form = {self.target_form} (TARGET_LEVEL or TARGET_PROGRESS) "
                             f"and progress_step = {self.progress_step} m (> 0)")  # fmt: skip


def set_contact_stiffness(sim: Simulator, ke: float) -> None:
    """Set every shape's contact stiffness ``ke`` [N/m] (robot and ground alike, so the pair's average is ke).

    The asset's ``newton:contactStiffness`` is 1e4 N/m; SemiImplicit reads ``model.shape_material_ke`` each step.
    """
    if ke <= 0.0:
        raise ValueError(f"contact stiffness {ke} N/m: must be positive")
    sim.model.shape_material_ke.assign(np.full(sim.model.shape_count, ke, dtype=np.float32))


class OpenLoopRewards:
    """``T`` control steps of ``sim`` from its current state, differentiable w.r.t. the actions.

    ``sim`` must be built with ``SimConfig.for_gradients(...)``; put it in the start state with
    ``sim.reset(...)`` first. ``goal`` (N, 3) or (3,) [m]; ``start_distance`` (N,) [m] is sigma of the target
    term (default: the start's horizontal distance to the goal, as the task sets it at an episode's start).
    """

    def __init__(
        self,
        sim: Simulator,
        goal: np.ndarray,
        start_distance: np.ndarray | None = None,
        mapping: ActionMapping | None = None,
        reward: SurrogateReward | None = None,
    ) -> None:
        mapping = mapping if mapping is not None else ActionMapping()  # the task's default mapping
        reward = reward if reward is not None else SurrogateReward()
        if not sim.config.requires_grad or sim.config.solver not in ("semi_implicit", "fused"):
            raise ValueError("OpenLoopRewards needs a Simulator(SimConfig.for_gradients(...))")
        self.sim, self.mapping, self.reward = sim, mapping, reward
        n, dev = sim.world_count, sim.device
        goal = np.ascontiguousarray(np.broadcast_to(np.asarray(goal, np.float32), (n, 3)))
        if start_distance is None:
            base = sim.index.base_body.numpy()
            p = sim.state.physics.body_q.numpy()[base, :2]
            start_distance = np.linalg.norm(p - goal[:, :2], axis=1)
        self.goal = wp.array(goal, dtype=wp.vec3, device=dev)
        self.start_distance = wp.array(np.broadcast_to(np.asarray(start_distance, np.float32), (n,)), device=dev)
        self.weights = wp.array(np.asarray(reward.weights, np.float32), dtype=float, device=dev)

    def record(self, actions: wp.array) -> tuple[wp.Tape, wp.array]:
        """Run the rollout for ``actions`` (T, N, 6) [-] on a new tape; returns it and the rewards (T, N)."""
        sim, r, m, dev = self.sim, self.reward, self.mapping, self.sim.device
        steps, n = actions.shape[0], sim.world_count
        if actions.shape[1:] != (n, COMMAND_SIZE):
            raise ValueError(f"actions have shape {actions.shape}; expected (T, {n}, {COMMAND_SIZE})")
        if actions.device != dev:  # a launch reads the pointer on the simulator's device: an illegal access on CUDA
            raise ValueError(f"actions live on {actions.device}, the simulator on {dev}: move them there first")
        rewards = wp.zeros((steps, n), dtype=float, device=dev, requires_grad=True)
        commands = [wp.zeros((n, COMMAND_SIZE), dtype=float, device=dev, requires_grad=True) for _ in range(steps)]
        heading = [wp.zeros((n, 3), dtype=float, device=dev, requires_grad=True) for _ in range(steps)]
        wheels, servos, rotors = m.enabled
        tape = wp.Tape()
        with tape:
            for t in range(steps):
                wp.launch(
                    action_to_command,
                    dim=n,
                    inputs=[actions[t], m.wheel_scale, m.tilt_scale, m.rotor_scale, wheels, servos, rotors],
                    outputs=[commands[t]],
                    device=dev,
                )
            states = sim.rollout(commands)
            for t in range(steps):
                before, after = states[t * sim.decimation], states[(t + 1) * sim.decimation]
                phys = after.physics
                wp.launch(
                    goal_command, dim=n, inputs=[phys.body_q, sim.index.base_body, self.goal, 1e-6],
                    outputs=[heading[t]], device=dev,
                )  # fmt: skip
                wp.launch(
                    surrogate_reward,
                    dim=n,
                    inputs=[
                        phys.body_q, before.physics.body_q, phys.body_qd, sim.index.base_body, self.goal,
                        self.start_distance, heading[t], after.actuators.energy, before.actuators.energy,
                        self.weights, t, r.goal_radius, r.terminal_reward, r.proximity_width, r.align_speed,
                        r.energy_scale, r.speed_limit, *r.tilt_gains, r.tilt_eps, r.target_form, r.progress_step,
                    ],
                    outputs=[rewards],
                    device=dev,
                )  # fmt: skip
        self.last_states = states  # for callers that read the trajectory (host copies only)
        return tape, rewards

    def rewards(self, actions: torch.Tensor) -> torch.Tensor:
        """Per-step surrogate rewards (T, N) [-] of ``actions`` (T, N, 6), differentiable in torch."""
        return _OpenLoopRewardsFunction.apply(actions, self)

    def returns(self, actions: torch.Tensor, discount: float = 1.0) -> torch.Tensor:
        """Discounted surrogate return per world, (N,) [-]: sum_t discount^t r_t."""
        r = self.rewards(actions)
        factors = discount ** torch.arange(r.shape[0], dtype=r.dtype, device=r.device)
        return (factors[:, None] * r).sum(dim=0)

    __call__ = returns


class _OpenLoopRewardsFunction(torch.autograd.Function):
    """actions (T, N, 6) -> rewards (T, N); backward = ``tape.backward`` seeded with d(loss)/d(rewards)."""

    @staticmethod
    def forward(ctx, actions: torch.Tensor, rollout: OpenLoopRewards) -> torch.Tensor:
        # On the simulator's device (a CPU tensor for a CUDA simulator is copied there); a no-op, shared memory,
        # for a float32 contiguous tensor already there.
        a = actions.detach().to(device=to_torch(rollout.sim.command).device, dtype=torch.float32).contiguous()
        a_wp = from_torch(a)
        a_wp.requires_grad = True  # allocates the Warp-side gradient the tape accumulates into
        tape, rewards = rollout.record(a_wp)
        ctx.rollout_tape = (tape, rewards, a_wp, a)
        ctx.input_dtype, ctx.input_device = actions.dtype, actions.device
        # torch owns its output (the tape keeps its own buffer), in the input's dtype (for gradcheck's sake) and
        # on the input's device
        return to_torch(rewards).clone().to(device=actions.device, dtype=actions.dtype)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_rewards: torch.Tensor):
        tape, rewards, a_wp, _ = ctx.rollout_tape
        seed = grad_rewards.detach().to(device=to_torch(rewards).device, dtype=torch.float32).contiguous()
        tape.backward(grads={rewards: from_torch(seed)})
        grad = to_torch(a_wp.grad).clone()
        # Zeroed, not freed: a retained graph (gradcheck, retain_graph=True) may call backward again; the
        # per-physics-step states go when torch frees the graph and with it ctx.
        tape.zero()
        return grad.to(device=ctx.input_device, dtype=ctx.input_dtype), None
