"""Short-horizon actor-critic through the differentiable dynamics (SHAC, Xu et al. 2022), and gradient-assisted
refinement of a trained policy with the same machinery.

One iteration: from the current states (the graph cut at the window's start), roll the policy ``horizon``
control steps through a differentiable environment (``dbee.tasks.differentiable.DifferentiableStairTask``),
maximise the discounted surrogate return plus the (target) critic's value of the last observation by the
analytic gradient (clipped to ``max_grad_norm``), then fit the critic to TD(lambda) targets of the window and
soft-update the target critic. Episode ends inside a window mask later rewards and the bootstrap; restarts
happen at window boundaries (the gradient is cut there anyway).

Refinement (``init`` = a trained policy's TorchScript file, e.g. PPO's ``policy.pt``): the same loop starting
from that policy's mean action, its observation normaliser frozen, with ``anchor_weight`` pulling the mean
actions towards the initial policy's on the visited observations (a trust region that keeps what PPO learned
while the gradient trades the reward terms, energy among them; both clipped to [-1, 1], as the task executes
them), and ``critic_warmup`` iterations that fit the
critic before the actor moves (a fresh critic's bootstrap gradient is noise).

Every iteration logs the gradient norm before and after clipping, the fraction of non-finite gradient entries
and whether the norm exploded (above ``explode_norm``); an iteration with a non-finite gradient is skipped
(its count is logged); non-finite parameters stop the run with :class:`TrainingDivergedError`. The
differentiable task cuts a single world's gradient where its adjoint turns non-finite (``grad/world_cuts``,
tasks/differentiable.py ``backward_finite``), so one world no longer costs the whole iteration.
"""

from __future__ import annotations

import copy
import io
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn

from dbee.atomic import save_torchscript_atomic, write_text_atomic
from dbee.learning.gains import PAIRED, ContactGains
from dbee.learning.ppo import (
    TrainingDivergedError,
    announce_truncation,
    check_budget,
    check_neutral_actions,
    check_resume_iteration,
    keep_policy,
    over_time_budget,
    zero_outputs,
)
from dbee.learning.resume import CheckpointError, check_resumed_config, load_checkpoint, save_checkpoint
from dbee.learning.runlog import read_log, success_drop
from dbee.provenance import record

REFINE_PARAMETERS = ("policy", "gains", "paired_gains")


@dataclass(frozen=True)
class ShacConfig:
    """Every hyperparameter of a SHAC or refinement run; saved with the run."""

    horizon: int = (
        8  # [control steps] window; tape gradients on the ground hold to 2-4 steps (docs/notebook/2026-12-24.md)
    )
    gamma: float = 0.99
    lam: float = 0.95  # TD(lambda) of the critic targets
    actor_learning_rate: float = 1.0e-3
    critic_learning_rate: float = 1.0e-3
    critic_iterations: int = 8  # passes over the window's samples per iteration
    critic_minibatches: int = 4
    target_critic_alpha: float = 0.2  # SHAC's soft update: target <- alpha target + (1 - alpha) critic
    max_grad_norm: float = 1.0
    explode_norm: float = 1.0e3  # a pre-clip gradient norm above this counts as exploding
    init_std: float = 0.3  # [-] exploration noise of the actions (reparameterised)
    min_std: float = 0.02
    actor_hidden: tuple[int, ...] = (256, 128, 64)
    critic_hidden: tuple[int, ...] = (256, 128, 64)
    anchor_weight: float = 0.0  # refinement: weight of |clip(mean) - clip(initial mean)|^2 (anchor_penalty)
    # pulls means into [-1, 1], where the (clipped) dynamics have a gradient. Under Adam its size hardly matters
    # where it is a parameter's only gradient: it alone moved refined rotor gains from 1 to 0.46 in 125
    # iterations (docs/notebook/2026-12-24.md, 2026-12-24)
    action_bound_weight: float = 0.01
    critic_warmup: int = 0  # [iterations] critic-only iterations before the actor moves
    # action indices (dbee.actuation.ACTION_GROUPS) whose analytic gradient reaches the actor; None: all. The
    # others still act but are detached from the return, so they move only through shared layers, where the
    # anchor holds them: one actuator group (e.g. the wheel references) refined, the rest held
    # (docs/notebook/2026-12-24.md)
    gradient_actions: tuple[int, ...] | None = None
    # refinement: "policy" trains every weight of the initial policy; "gains" freezes it and trains per-action
    # output gains, one set with a wheel on the ground and one with both off it (dbee.learning.gains);
    # "paired_gains" the same with left and right sharing a gain (six)
    refine_parameters: str = "policy"
    # (low, high) [-]: gain refinement projected into this box after every step, a trust region around the trained
    # policy (gain 1) for a model that agrees with the judging one only near it; None: unbounded. The gradient
    # took the airborne wheel gain to 0.24 where MuJoCo's robots lose episodes, and a hand factor of 0.5 kept them
    # (docs/notebook/2026-12-24.md, 2026-12-24, third session): (0.5, 2.0) is a factor of two either way
    gain_bounds: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"ShacConfig.horizon = {self.horizon}: need at least one control step")
        if not 0.0 < self.gamma <= 1.0 or not 0.0 <= self.lam <= 1.0:
            raise ValueError("ShacConfig.gamma must lie in (0, 1] and lam in [0, 1]")
        if self.action_bound_weight < 0.0 or self.anchor_weight < 0.0:
            raise ValueError("ShacConfig.action_bound_weight and anchor_weight must be >= 0")
        if self.refine_parameters not in REFINE_PARAMETERS:
            raise ValueError(f"ShacConfig.refine_parameters = {self.refine_parameters!r}: choose one of "
                             f"{', '.join(REFINE_PARAMETERS)}")  # fmt: skip
        if self.gain_bounds is not None:
            if self.refine_parameters == "policy":
                raise ValueError("ShacConfig.gain_bounds bound output gains: give refine_parameters gains or "
                                 "paired_gains too")  # fmt: skip
            low, high = self.gain_bounds
            if not (math.isfinite(low) and math.isfinite(high) and 0.0 <= low <= 1.0 <= high):
                raise ValueError(f"ShacConfig.gain_bounds = {self.gain_bounds}: give 0 <= low <= 1 <= high (the "
                                 "gains start at 1)")  # fmt: skip
        if self.gradient_actions is not None and (
            not self.gradient_actions or any(not 0 <= i < 6 for i in self.gradient_actions)
        ):
            raise ValueError(f"ShacConfig.gradient_actions = {self.gradient_actions}: give action indices in 0..5 "
                             "(ACTION_GROUPS: wheels 0 1, servos 2 3, rotors 4 5), or None for all")  # fmt: skip


@dataclass(frozen=True)
class ShacTrainConfig:
    """A SHAC/refinement run: the algorithm, the budget, where it goes, and the policy it starts from."""

    shac: ShacConfig = field(default_factory=ShacConfig)
    seed: int = 0
    iterations: int = 500
    time_budget_s: float = math.inf  # [s]
    checkpoint_every: int = 25  # [iterations]
    out: Path = Path("runs/shac")
    resume: bool = False
    init: Path | None = None  # TorchScript policy (obs -> mean action) to refine; None: train from scratch
    # refinement from a policy whose run held some actuators at their neutral (e.g. wheels-only refined as
    # hybrid): those outputs were never trained, so they start at 0 (rotors off, tilts level) in both the actor
    # and the anchor it is pulled towards, as in PPO's TrainConfig.init_neutral_actions
    init_neutral_actions: tuple[int, ...] = ()
    arguments: dict | None = None  # the entry point's arguments, recorded (as TrainConfig.arguments)

    def __post_init__(self) -> None:
        check_neutral_actions(self.init_neutral_actions, self.init, "refinement")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        d["init"] = None if self.init is None else str(self.init)
        return d


# --------------------------------------------------------------------------------------------------------
# the losses (pure functions: the tests check them on hand examples)


def window_return(rewards: torch.Tensor, alive: torch.Tensor, final_value: torch.Tensor, bootstrap: torch.Tensor,
                  gamma: float) -> torch.Tensor:  # fmt: skip
    """The actor's objective per world, (N,): sum_t gamma^t alive_t r_t + gamma^T bootstrap V(o_T).

    ``rewards`` and ``alive`` (T, N): the reward of step t and whether the episode had not ended before it;
    ``final_value`` (N,) the critic's value of the window's last observation; ``bootstrap`` (N,) bool: the
    episode continues past the window (time-outs included), else the tail is 0.
    """
    steps = rewards.shape[0]
    factors = gamma ** torch.arange(steps, dtype=rewards.dtype, device=rewards.device)
    ret = (factors[:, None] * rewards * alive.to(rewards.dtype)).sum(dim=0)
    return ret + gamma**steps * bootstrap.to(rewards.dtype) * final_value


def anchor_penalty(mean: torch.Tensor, reference: torch.Tensor, weight: float) -> torch.Tensor:
    """Refinement's trust region per world, (N,): ``weight * sum_i (clip(mean_i) - clip(reference_i))^2`` over
    the (N, 6) mean actions, clipped to [-1, 1] as the task executes them. A saturated mean moved towards the
    bound acts the same, so the anchor does not hold it out there; the bound pull (``action_bound_weight``)
    brings it back where the clipped dynamics have a gradient."""
    return weight * (mean.clamp(-1.0, 1.0) - reference.clamp(-1.0, 1.0)).square().sum(dim=1)


def td_lambda_targets(rewards: torch.Tensor, values: torch.Tensor, alive: torch.Tensor, bootstrap: torch.Tensor,
                      gamma: float, lam: float) -> torch.Tensor:  # fmt: skip
    """TD(lambda) value targets (T, N) of a window.

    ``rewards`` (T, N); ``values`` (T + 1, N) the (target) critic at o_0 .. o_T; ``alive`` (T, N) as in
    :func:`window_return`; ``bootstrap`` (N,) bool. G_T = V_T, and backwards
    G_t = r_t + gamma c_{t+1} ((1 - lambda) V_{t+1} + lambda G_{t+1}), where c_{t+1} = 1 while the episode
    continues after step t (alive_{t+1}, or ``bootstrap`` for the last step) and 0 once it ended.
    Targets where ``alive_t`` is false are meaningless (the caller drops them).
    """
    steps = rewards.shape[0]
    cont = torch.cat([alive[1:], bootstrap[None]], dim=0).to(rewards.dtype)
    targets = torch.empty_like(rewards)
    g = values[steps]
    for t in reversed(range(steps)):
        g = rewards[t] + gamma * cont[t] * ((1.0 - lam) * values[t + 1] + lam * g)
        targets[t] = g
    return targets


# --------------------------------------------------------------------------------------------------------
# networks


class Normalizer(nn.Module):
    """Running mean and variance of the observations (updated outside the graph); (obs - mean) / std."""

    def __init__(self, size: int, eps: float = 1.0e-2):
        super().__init__()
        self.eps = eps
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("var", torch.ones(size))
        self.register_buffer("count", torch.zeros(()))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.mean) / torch.sqrt(self.var + self.eps)

    @torch.no_grad()
    def update(self, obs: torch.Tensor) -> None:
        batch = obs.reshape(-1, obs.shape[-1])
        n, total = batch.shape[0], self.count + batch.shape[0]
        mean, var = batch.mean(dim=0), batch.var(dim=0, unbiased=False)
        delta = mean - self.mean
        self.mean += delta * n / total
        self.var.copy_((self.var * self.count + var * n + delta**2 * self.count * n / total) / total)
        self.count.copy_(total)


def mlp(inputs: int, hidden: tuple[int, ...], outputs: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(inputs, h), nn.ELU()]
        inputs = h
    layers.append(nn.Linear(inputs, outputs))
    return nn.Sequential(*layers)


class MlpActor(nn.Module):
    """Normaliser + MLP -> mean action (N, 6); the same interface as PPO's exported ``policy.pt``."""

    def __init__(self, obs_size: int, action_size: int, hidden: tuple[int, ...]):
        super().__init__()
        self.normalizer = Normalizer(obs_size)
        self.net = mlp(obs_size, hidden, action_size)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.normalizer(obs))


class Critic(nn.Module):
    """Normaliser + MLP -> value (N,)."""

    def __init__(self, obs_size: int, hidden: tuple[int, ...]):
        super().__init__()
        self.normalizer = Normalizer(obs_size)
        self.net = mlp(obs_size, hidden, 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.normalizer(obs)).squeeze(-1)


# --------------------------------------------------------------------------------------------------------
# training


class ShacLearner:
    """Actor, critic, target critic and optimisers; :meth:`iteration` runs one window (see the module doc)."""

    def __init__(self, cfg: ShacConfig, obs_size: int, action_size: int, device: torch.device, init: Path | None,
                 neutral_actions: tuple[int, ...] = (), contact: tuple[int, int] | None = None):  # fmt: skip
        self.cfg, self.device = cfg, device
        if init is not None:
            init = Path(init)
            if not init.is_file():
                raise FileNotFoundError(f"--init {init}: no such policy file (give a TorchScript policy.pt)")
            self.actor = torch.jit.load(str(init), map_location=device)
            self.anchor = torch.jit.load(str(init), map_location=device).eval()
            for p in self.anchor.parameters():
                p.requires_grad_(False)
            probe = self.actor(torch.zeros(2, obs_size, device=device))
            if probe.shape != (2, action_size):
                raise ValueError(f"--init {init}: maps {obs_size} observations to {tuple(probe.shape[1:])}, "
                                 f"expected ({action_size},); was it trained on this observation layout?")  # fmt: skip
            for policy in (self.actor, self.anchor):  # export_jit's layout: obs_normalizer, then mlp
                zero_outputs(getattr(policy, "mlp", policy), neutral_actions)
            self.update_actor_normalizer = False  # the policy's own statistics stay as trained
            if cfg.refine_parameters != "policy":
                if contact is None:
                    raise ValueError(f"refine_parameters={cfg.refine_parameters!r} needs the observation's "
                                     "wheel-contact slice")  # fmt: skip
                tie = PAIRED if cfg.refine_parameters == "paired_gains" else None
                self.actor = ContactGains(self.actor, action_size, contact, tie).to(device)
        elif cfg.refine_parameters != "policy":
            raise ValueError(f"refine_parameters={cfg.refine_parameters!r} is for refinement: give init too")
        elif neutral_actions:
            raise ValueError("neutral_actions is for refinement: give init (a TorchScript policy.pt) too")
        else:
            self.actor = MlpActor(obs_size, action_size, cfg.actor_hidden).to(device)
            self.anchor = None
            self.update_actor_normalizer = True
        trained = [self.actor.gains] if isinstance(self.actor, ContactGains) else list(self.actor.parameters())
        for p in trained:
            p.requires_grad_(True)
        self.log_std = nn.Parameter(torch.full((action_size,), math.log(cfg.init_std), device=device))
        self.critic = Critic(obs_size, cfg.critic_hidden).to(device)
        self.target_critic = copy.deepcopy(self.critic)
        for p in self.target_critic.parameters():
            p.requires_grad_(False)
        self.actor_params = [*trained, self.log_std]
        self.actor_optim = torch.optim.Adam(self.actor_params, lr=cfg.actor_learning_rate)
        self.critic_optim = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_learning_rate)
        self.iterations_done = 0
        self.skipped = 0

    def state_dict(self) -> dict:
        return {"actor": self.actor.state_dict(), "log_std": self.log_std.detach(), "critic": self.critic.state_dict(),
                "target_critic": self.target_critic.state_dict(), "actor_optim": self.actor_optim.state_dict(),
                "critic_optim": self.critic_optim.state_dict(), "iterations_done": self.iterations_done,
                "skipped": self.skipped}  # fmt: skip

    def load_state_dict(self, d: dict) -> None:
        self.actor.load_state_dict(d["actor"])
        with torch.no_grad():
            self.log_std.copy_(d["log_std"])
        self.critic.load_state_dict(d["critic"])
        self.target_critic.load_state_dict(d["target_critic"])
        self.actor_optim.load_state_dict(d["actor_optim"])
        self.critic_optim.load_state_dict(d["critic_optim"])
        self.iterations_done, self.skipped = d["iterations_done"], d["skipped"]

    def iteration(self, env) -> dict:
        """One window on ``env`` (a ``DifferentiableStairTask``): actor step, critic fit; returns the log row."""
        cfg = self.cfg
        obs = env.cut()
        train_actor = self.iterations_done >= cfg.critic_warmup
        std = torch.exp(self.log_std).clamp_min(cfg.min_std)
        passes = None  # (6,) bool: the actions whose gradient reaches the actor
        if cfg.gradient_actions is not None:
            passes = torch.zeros(self.log_std.shape[0], dtype=torch.bool, device=self.device)
            passes[list(cfg.gradient_actions)] = True
        observations, rewards, alive_list, penalties = [obs.detach()], [], [], []
        for _ in range(cfg.horizon):
            mean = self.actor(obs)
            action = mean + std * torch.randn_like(mean)
            if passes is not None:
                action = torch.where(passes, action, action.detach())
            if not train_actor:
                action = action.detach()
            obs, reward, alive = env.step(action)
            rewards.append(reward)
            alive_list.append(alive)
            observations.append(obs.detach())
            penalty = cfg.action_bound_weight * torch.relu(mean.abs() - 1.0).square().sum(dim=1)
            if self.anchor is not None and cfg.anchor_weight > 0.0:
                with torch.no_grad():
                    reference = self.anchor(observations[-2])
                penalty = penalty + anchor_penalty(mean, reference, cfg.anchor_weight)
            penalties.append(penalty)
        bootstrap, _ = env.window_end()
        r = torch.stack(rewards)
        alive_t = torch.stack(alive_list)
        final_value = self.target_critic(obs)
        ret = window_return(r, alive_t, final_value, bootstrap, cfg.gamma)
        penalty = (torch.stack(penalties) * alive_t).sum(dim=0)
        loss = -(ret - penalty).mean() / cfg.horizon
        row = {"actor_loss": float(loss.detach()), "window_return": float(ret.detach().mean()),
               "reward_mean": float((r.detach() * alive_t).sum() / alive_t.sum().clamp_min(1)),
               "action_std": float(std.detach().mean())}  # fmt: skip
        self.actor_optim.zero_grad(set_to_none=True)
        if train_actor:
            loss.backward()
            grads = [p.grad for p in self.actor_params if p.grad is not None]
            flat = torch.cat([g.reshape(-1) for g in grads]) if grads else torch.zeros(1, device=self.device)
            finite = torch.isfinite(flat)
            norm = float(torch.linalg.vector_norm(flat[finite])) if bool(finite.any()) else math.nan
            row["grad/nonfinite_fraction"] = float(1.0 - finite.float().mean())
            row["grad/norm_before_clip"] = norm
            row["grad/exploding"] = float(not math.isfinite(norm) or norm > cfg.explode_norm)
            if bool(finite.all()):
                torch.nn.utils.clip_grad_norm_(self.actor_params, cfg.max_grad_norm)
                row["grad/norm_after_clip"] = float(
                    torch.linalg.vector_norm(torch.cat([p.grad.reshape(-1) for p in self.actor_params
                                                        if p.grad is not None]))
                )  # fmt: skip
                self.actor_optim.step()
                if cfg.gain_bounds is not None:  # projected gradient: the step, then back into the box
                    with torch.no_grad():
                        self.actor.gains.clamp_(*cfg.gain_bounds)
            else:
                self.skipped += 1
                row["grad/norm_after_clip"] = 0.0
        else:
            del loss
        row["grad/skipped_total"] = self.skipped
        if isinstance(self.actor, ContactGains):  # the refined quantities themselves, per phase and action
            per_action = self.actor.gains.detach()[:, self.actor.tie].cpu().tolist()
            for phase, values in zip(("contact", "airborne"), per_action, strict=True):
                row.update({f"gains/{phase}_{i}": round(v, 5) for i, v in enumerate(values)})
        self._fit_critic(observations, r.detach(), alive_t, bootstrap)
        seen = torch.stack(observations).reshape(-1, observations[0].shape[-1])
        seen = seen[torch.isfinite(seen).all(dim=1)]
        if seen.shape[0] > 0:
            if self.update_actor_normalizer:
                self.actor.normalizer.update(seen)
            self.critic.normalizer.update(seen)
        self.target_critic.normalizer.load_state_dict(self.critic.normalizer.state_dict())
        self.iterations_done += 1
        if not all(bool(torch.isfinite(p).all()) for p in self.actor_params):
            raise TrainingDivergedError(f"actor parameters non-finite after iteration {self.iterations_done}")
        return row

    def _fit_critic(self, observations: list[torch.Tensor], rewards: torch.Tensor, alive: torch.Tensor,
                    bootstrap: torch.Tensor) -> None:  # fmt: skip
        cfg = self.cfg
        obs = torch.stack(observations)  # (T + 1, N, size)
        with torch.no_grad():
            values = self.target_critic(obs)
            targets = td_lambda_targets(rewards, values, alive, bootstrap, cfg.gamma, cfg.lam)
        keep = alive & torch.isfinite(targets) & torch.isfinite(obs[:-1]).all(dim=-1)  # a NaN window teaches nothing
        x, y = obs[:-1][keep], targets[keep]
        count = x.shape[0]
        if count == 0:
            return
        batch = max(1, count // cfg.critic_minibatches)
        for _ in range(cfg.critic_iterations):
            order = torch.randperm(count, device=x.device)
            for start in range(0, count, batch):
                idx = order[start : start + batch]
                loss = (self.critic(x[idx]) - y[idx]).square().mean()
                self.critic_optim.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
                self.critic_optim.step()
        self._critic_loss = float(loss.detach())
        with torch.no_grad():
            a = cfg.target_critic_alpha
            for target, source in zip(self.target_critic.parameters(), self.critic.parameters(), strict=True):
                target.mul_(a).add_((1.0 - a) * source)

    def export(self, path: Path) -> None:
        """The deterministic policy (obs -> mean action) as TorchScript on the CPU, written atomically."""
        if isinstance(self.actor, torch.jit.ScriptModule):
            # A TorchScript actor (refinement's --init) goes through its own serialisation: deepcopy + .to() of
            # one whose parameters carry autograd history warns about reading a non-leaf tensor's .grad.
            buffer = io.BytesIO()
            torch.jit.save(self.actor, buffer)
            buffer.seek(0)
            scripted = torch.jit.load(buffer, map_location="cpu").eval()
        else:
            scripted = torch.jit.script(copy.deepcopy(self.actor).to("cpu").eval())
        save_torchscript_atomic(scripted, path)


SHAC_RESUME_CHANGEABLE = ("iterations", "time_budget_s", "checkpoint_every", "resume", "out", "arguments",
                          "task.task.device", "task.task.terrain_dir")  # fmt: skip
"""The settings of a SHAC/refinement run's configuration that a resume may change (as PPO's RESUME_CHANGEABLE)."""


def train_shac(cfg: ShacTrainConfig, env, task_config: dict, progress: bool = True) -> dict:
    """Run SHAC (or refinement, with ``cfg.init``) on ``env``; writes OUT like PPO's :func:`dbee.learning.ppo.train`
    (config.json, log.jsonl, checkpoint.pt, policy.pt, summary.json) and returns the summary."""
    check_budget(cfg.iterations, cfg.checkpoint_every, cfg.time_budget_s)  # before anything is written
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    algo = "refine" if cfg.init is not None else "shac"
    head = {**record(getattr(env, "device", None)), "config": {**cfg.to_dict(), "algo": algo, "task": task_config}}
    saved = None
    if cfg.resume:
        saved, source = load_checkpoint(out, ("learner", "env_steps", "wall_s"), announce=progress)
        check_resumed_config(saved.get("config"), head["config"], source, SHAC_RESUME_CHANGEABLE)
        done = saved["learner"].get("iterations_done") if isinstance(saved["learner"], dict) else None
        if not isinstance(done, int):
            raise CheckpointError(f"--resume: {source} holds no learner state (iterations_done); start a new --out")
        check_resume_iteration(done, cfg.iterations, source)
        announce_truncation(out / "log.jsonl", done)
    device = env.torch_device
    contact = env.layout.slices()["wheel_contact"] if hasattr(env, "layout") else None
    learner = ShacLearner(cfg.shac, env.observation_size, 6, device, cfg.init, cfg.init_neutral_actions,
                          None if contact is None else (contact.start, contact.stop))  # fmt: skip
    env_steps, wall_before = 0, 0.0
    if saved is not None:
        try:
            learner.load_state_dict(saved["learner"])
        except (RuntimeError, KeyError, ValueError) as error:  # the configuration check passed: an older record
            raise CheckpointError(f"--resume: {source} holds networks that do not fit this run's ({error!s:.200}); "
                                  "resume with the run's own settings (its config.json)") from error  # fmt: skip
        env_steps, wall_before = saved["env_steps"], saved["wall_s"]
    write_text_atomic(out / "config.json", json.dumps(head, indent=2))
    log_path = out / "log.jsonl"
    env.reset()
    started = time.perf_counter()
    status, last = "completed", {}
    start_iteration = learner.iterations_done
    for it in range(start_iteration, cfg.iterations):
        t0 = time.perf_counter()
        try:
            row = learner.iteration(env)
        except TrainingDivergedError:
            status = "diverged"
            break
        it_time = time.perf_counter() - t0
        env_steps += cfg.shac.horizon * env.world_count
        row.update({"iteration": it, "env_steps": env_steps, "wall_s": wall_before + time.perf_counter() - started,
                    "steps_per_s": cfg.shac.horizon * env.world_count / it_time,
                    "critic_loss": getattr(learner, "_critic_loss", math.nan)})  # fmt: skip
        stats = env.statistics()
        if "gradient_cuts" in stats:  # (world, control step) adjoints cut for non-finite entries this iteration
            row["grad/world_cuts"] = stats.pop("gradient_cuts")
        row.update({f"episode/{k}": v for k, v in stats.items()})
        if hasattr(env, "graph_setup_seconds"):  # cumulative: where a slow first iteration went
            row["time/graph_setup_s"] = env.graph_setup_seconds()
        last = row
        with log_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if progress:
            elapsed = time.perf_counter() - started
            nan = float("nan")
            print(f"{algo} it {it:4d} | {row['steps_per_s']:8.0f} steps/s | window return {row['window_return']:8.3f} "
                  f"| grad {row.get('grad/norm_before_clip', nan):9.3g} | success "
                  f"{row.get('episode/success_rate', nan):.3f} | energy {row.get('episode/energy_j', nan):7.1f} J "
                  f"| {elapsed:6.0f} s", flush=True)  # fmt: skip
        done = it + 1 >= cfg.iterations
        over = over_time_budget(time.perf_counter() - started, it_time, it == start_iteration, cfg.time_budget_s)
        if done or over or (it + 1) % cfg.checkpoint_every == 0:
            save_checkpoint({"learner": learner.state_dict(), "env_steps": env_steps,
                             "wall_s": wall_before + time.perf_counter() - started, "config": head["config"]},
                            out)  # fmt: skip
            learner.export(out / "policy.pt")
            keep_policy(out, learner.iterations_done)
        if over and not done:
            status = "time_budget"
            break
    summary = {**head, "status": status, "iterations_done": learner.iterations_done, "env_steps": env_steps,
               "wall_s": wall_before + time.perf_counter() - started, "last": last}  # fmt: skip
    drop = success_drop(read_log(out)) if log_path.is_file() else None
    if drop is not None:
        summary["warnings"] = [drop]
        print(f"{algo}: warning: {drop}", flush=True)
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2))
    if status == "diverged":
        raise TrainingDivergedError(f"{algo} diverged at iteration {learner.iterations_done}; see {log_path}")
    return summary
