"""PPO on the stair task through rsl-rl-lib (observation normalisation, GAE, adaptive-KL learning rate,
time-out bootstrapping, gradient clipping), with dbee's own loop around it: a time budget, atomic
checkpoints, resume, divergence detection, progress lines, TensorBoard and a JSON-lines log.

rsl-rl's ``OnPolicyRunner.learn`` has no time budget and writes checkpoints in place; the loop below
runs the same three calls per iteration (``act``/``process_env_step`` over the rollout,
``compute_returns``, ``update``) and owns the bookkeeping.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from dbee.provenance import record


@dataclass(frozen=True)
class PPOConfig:
    """Every hyperparameter of a PPO run; saved with the run. Defaults follow rsl-rl's locomotion tasks."""

    steps_per_env: int = 24  # [control steps] rollout length per iteration
    learning_epochs: int = 5
    mini_batches: int = 4
    clip: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    learning_rate: float = 1.0e-3
    schedule: str = "adaptive"  # adaptive-KL learning rate
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0
    init_std: float = 1.0
    actor_hidden: tuple[int, ...] = (256, 128, 64)
    critic_hidden: tuple[int, ...] = (256, 128, 64)
    activation: str = "elu"

    def rsl_cfg(self) -> dict:
        """The runner configuration rsl-rl-lib 5.x reads."""
        return {
            "num_steps_per_env": self.steps_per_env,
            "save_interval": 10**9,  # checkpoints are written by this module
            "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
            "algorithm": {
                "class_name": "PPO",
                "num_learning_epochs": self.learning_epochs,
                "num_mini_batches": self.mini_batches,
                "clip_param": self.clip,
                "gamma": self.gamma,
                "lam": self.lam,
                "value_loss_coef": self.value_loss_coef,
                "entropy_coef": self.entropy_coef,
                "learning_rate": self.learning_rate,
                "max_grad_norm": self.max_grad_norm,
                "schedule": self.schedule,
                "desired_kl": self.desired_kl,
            },
            "actor": {
                "class_name": "MLPModel",
                "hidden_dims": list(self.actor_hidden),
                "activation": self.activation,
                "obs_normalization": True,
                "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": self.init_std},
            },
            "critic": {
                "class_name": "MLPModel",
                "hidden_dims": list(self.critic_hidden),
                "activation": self.activation,
                "obs_normalization": True,
            },
        }


@dataclass(frozen=True)
class TrainConfig:
    """A training run: PPO, the budget and where it all goes (the task comes from the caller)."""

    ppo: PPOConfig = field(default_factory=PPOConfig)
    seed: int = 0
    iterations: int = 1500
    time_budget_s: float = math.inf  # [s] stop (and checkpoint) before this much wall time
    checkpoint_every: int = 50  # [iterations]
    out: Path = Path("runs/ppo")
    resume: bool = False  # continue from out/checkpoint.pt
    tensorboard: bool = True

    def to_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        return d


class TrainingDivergedError(RuntimeError):
    """Losses or parameters went non-finite; the last good checkpoint is kept."""


def _atomic_torch_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def export_jit(alg, path: Path) -> None:
    """The deterministic policy (normaliser + MLP + mean action) as TorchScript, on the CPU."""
    model = alg.get_policy().as_jit().to("cpu").eval()
    scripted = torch.jit.script(model)
    tmp = path.with_suffix(".tmp.pt")
    scripted.save(str(tmp))
    os.replace(tmp, path)


def train(cfg: TrainConfig, make_env: Callable[[int], object], task_config: dict, progress: bool = True) -> dict:
    """Run PPO on ``make_env(seed)``, an rsl-rl ``VecEnv`` (e.g. ``dbee.tasks.rsl.RslVecEnv``) whose task
    ``task_config`` describes (it is recorded with the run, under ``config["task"]``); returns the final
    summary, also written to ``out/summary.json``. ``dbee.tasks.rsl.train_stair`` wires the stair task."""
    from rsl_rl.runners import OnPolicyRunner

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    env = make_env(cfg.seed)
    world_device = env.device
    runner = OnPolicyRunner(env, cfg.ppo.rsl_cfg(), log_dir=None, device=env.device)
    alg = runner.alg
    start_iteration, env_steps, wall_before = 0, 0, 0.0
    checkpoint = out / "checkpoint.pt"
    if cfg.resume:
        if not checkpoint.is_file():
            raise FileNotFoundError(f"--resume: no checkpoint at {checkpoint}; start without --resume")
        saved = torch.load(checkpoint, weights_only=False, map_location=env.device)
        alg.load(saved["alg"], None, True)
        start_iteration, env_steps, wall_before = saved["iteration"], saved["env_steps"], saved["wall_s"]
    run_config = {**cfg.to_dict(), "task": task_config}
    head = {**record(world_device), "config": run_config}
    _atomic_write(out / "config.json", json.dumps(head, indent=2))
    writer = None
    if cfg.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "tensorboard"), purge_step=start_iteration)
    log_path = out / "log.jsonl"
    n = env.num_envs
    device = env.device
    ret = torch.zeros(n, device=device)
    ret_sum = torch.zeros((), device=device)
    ret_count = torch.zeros((), device=device)
    obs = env.get_observations().to(device)
    alg.train_mode()
    started = time.perf_counter()
    status, it = "completed", start_iteration
    last = {}
    for it in range(start_iteration, cfg.iterations):
        t0 = time.perf_counter()
        episode_logs: list[dict] = []
        with torch.inference_mode():
            for _ in range(cfg.ppo.steps_per_env):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
                ret += rewards
                finished = dones.to(torch.bool)
                ret_sum += (ret * finished).sum()
                ret_count += finished.sum()
                ret.mul_(~finished)  # a mask multiply: boolean indexing would sync with the host
                if "log" in extras:
                    episode_logs.append(extras["log"])
            alg.compute_returns(obs)
        collect = time.perf_counter() - t0
        losses = alg.update()
        env_steps += cfg.ppo.steps_per_env * n
        it_time = time.perf_counter() - t0
        if not all(math.isfinite(float(v)) for v in losses.values()) or not all(
            torch.isfinite(p).all() for p in alg.actor.parameters()
        ):
            status = "diverged"
            print(f"iteration {it}: losses or parameters non-finite ({losses}); stopping, last checkpoint kept")
            break
        row = {"iteration": it, "env_steps": env_steps, "wall_s": wall_before + time.perf_counter() - started,
               "steps_per_s": cfg.ppo.steps_per_env * n / it_time, "collect_s": collect,
               "learn_s": it_time - collect, "learning_rate": alg.learning_rate,
               "action_std": float(alg.get_policy().output_std.detach().mean())}  # fmt: skip
        row.update({f"loss/{k}": float(v) for k, v in losses.items()})
        if int(ret_count.item()) > 0:
            row["mean_return"] = float(ret_sum.item() / ret_count.item())
            ret_sum.zero_()
            ret_count.zero_()
        for key in {k for log in episode_logs for k in log}:
            values = [float(log[key]) for log in episode_logs if key in log]
            row[key.strip("/")] = sum(values) / len(values)
        last = row
        with log_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if writer is not None:
            for key, value in row.items():
                if key != "iteration":
                    writer.add_scalar(key, value, it)
        if progress:
            done_frac = (it + 1 - start_iteration) / max(cfg.iterations - start_iteration, 1)
            elapsed = time.perf_counter() - started
            eta = elapsed / done_frac - elapsed
            nan = float("nan")
            print(f"it {it:5d} | {row['steps_per_s']:9.0f} steps/s | return {row.get('mean_return', nan):8.2f} "
                  f"| success {row.get('episode/success_rate', nan):.3f} | energy "
                  f"{row.get('episode/energy_j', nan):7.1f} J | level {row.get('curriculum/level_mean', nan):.2f} "
                  f"| ETA {eta:6.0f} s", flush=True)  # fmt: skip
        finished_all = it + 1 >= cfg.iterations
        over_budget = time.perf_counter() - started + it_time > cfg.time_budget_s
        if finished_all or over_budget or (it + 1) % cfg.checkpoint_every == 0:
            _atomic_torch_save({"alg": alg.save(), "iteration": it + 1, "env_steps": env_steps,
                                "wall_s": wall_before + time.perf_counter() - started, "config": run_config},
                               checkpoint)  # fmt: skip
            export_jit(alg, out / "policy.pt")
        if over_budget and not finished_all:
            status = "time_budget"
            break
    if writer is not None:
        writer.close()
    summary = {**head, "status": status, "iterations_done": it + 1 if status != "diverged" else it,
               "env_steps": env_steps, "wall_s": wall_before + time.perf_counter() - started, "last": last}  # fmt: skip
    _atomic_write(out / "summary.json", json.dumps(summary, indent=2))
    if status == "diverged":
        raise TrainingDivergedError(f"training diverged at iteration {it}; see {log_path}")
    return summary
