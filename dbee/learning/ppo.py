"""PPO on the stair task through rsl-rl-lib (observation normalisation, GAE, adaptive-KL learning rate,
time-out bootstrapping, gradient clipping), with dbee's own loop around it: a time budget, atomic
checkpoints, resume, divergence detection, progress lines, TensorBoard and a JSON-lines log.

rsl-rl's ``OnPolicyRunner.learn`` has no time budget and writes checkpoints in place; the loop below
runs the same three calls per iteration (``act``/``process_env_step`` over the rollout,
``compute_returns``, ``update``) and owns the bookkeeping.

Under torchrun (:mod:`dbee.learning.distributed`; the caller starts the process group) each rank steps its own
``make_env(seed + rank)``; rsl-rl all-reduces gradients and KL and merges normaliser statistics, this loop
normalises advantages over the global batch, agrees on the stop decisions, counts env steps over all ranks and
logs statistics gathered from all ranks; only rank 0 prints and writes files. One process runs as before.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from dbee.atomic import copy_atomic, save_torchscript_atomic, write_text_atomic
from dbee.learning import distributed
from dbee.learning.resume import CheckpointError, check_resumed_config, load_checkpoint, save_checkpoint, truncate_log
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

    def __post_init__(self) -> None:
        for name, flag in (("steps_per_env", "--steps-per-env"), ("learning_epochs", None), ("mini_batches", None)):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):  # 0 control steps: an empty rollout, no batch to learn
                raise ValueError(f"{flag or 'PPOConfig.' + name} {value}: give at least 1 (PPOConfig.{name})")
        if not (0.0 < self.gamma < 1.0 and 0.0 <= self.lam <= 1.0):
            raise ValueError(f"PPOConfig.gamma = {self.gamma}, lam = {self.lam}: need gamma in (0, 1) (e.g. 0.995 "
                             "for a longer horizon) and lam in [0, 1]")  # fmt: skip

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
    init: Path | None = None  # warm start: a TorchScript policy.pt whose normaliser and actor MLP start the run
    critic_warmup: int = 0  # [iterations] actor frozen while the fresh critic learns the (new) reward's values
    # Warm start: action indices whose outputs start at exactly 0 (their output-layer rows zeroed). For a policy
    # whose own run held those actuators at their neutral (a wheels-only policy continued as hybrid: a
    # ground-first curriculum), whatever it outputs there was never trained; 0 is that neutral (rotors off,
    # tilts level). scripts/train.py derives them from the policy's run (dbee.actuation.newly_enabled_actions).
    init_neutral_actions: tuple[int, ...] = ()
    # the entry point's arguments as plain data (scripts/train.py's Args), recorded in config.json so that a
    # resumed run can keep them; not part of the training configuration
    arguments: dict | None = None

    def __post_init__(self) -> None:
        if self.critic_warmup < 0:
            raise ValueError(f"critic_warmup {self.critic_warmup}: must be >= 0 iterations")
        check_neutral_actions(self.init_neutral_actions, self.init, "a warm start")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        d["init"] = None if self.init is None else str(self.init)
        return d


RESUME_CHANGEABLE = ("iterations", "time_budget_s", "checkpoint_every", "resume", "tensorboard", "out", "arguments",
                     "distributed", "task.device", "task.terrain_dir")  # fmt: skip
"""The settings of a run's configuration that a resume may change: its budget, bookkeeping and device."""


def over_time_budget(elapsed_s: float, iteration_s: float, first_of_process: bool, time_budget_s: float) -> bool:
    """Whether another iteration would end past ``time_budget_s`` [s], ``elapsed_s`` [s] into this process, its
    last iteration having taken ``iteration_s`` [s]. A process's first iteration also pays the kernel compilation
    and graph capture (on a fresh GPU machine with four runs at once: 202 s for an iteration that then takes a
    few seconds, 2026-12-25), so it predicts nothing: after it, stop only once the budget is spent."""
    return elapsed_s + (0.0 if first_of_process else iteration_s) > time_budget_s


def check_budget(iterations: int, checkpoint_every: int, time_budget_s: float) -> None:
    """A run's budget: at least one iteration, a checkpoint interval of at least one, a positive time budget [s]."""
    if not (isinstance(iterations, int) and iterations >= 1):  # 0 would write a summary of a run that did nothing
        raise ValueError(f"--iterations {iterations}: give at least 1 (the iteration to stop at; with --resume "
                         "the run's total)")  # fmt: skip
    if not (isinstance(checkpoint_every, int) and checkpoint_every >= 1):
        raise ValueError(f"--checkpoint-every {checkpoint_every}: give at least 1 iteration")
    if not time_budget_s > 0.0:  # NaN too
        raise ValueError(f"--time-budget {time_budget_s}: give a positive time in s (default: none)")


def check_resume_iteration(done: int, iterations: int, source: Path) -> None:
    """A resumed run must have iterations left: the checkpoint ``source`` is at iteration ``done``."""
    if done >= iterations:
        raise ValueError(f"--iterations {iterations}: the run is at iteration {done} already ({source}); give a "
                         "larger --iterations to continue it")  # fmt: skip


def announce_truncation(log_path: Path, iteration: int) -> None:
    """Cut a resumed run's log back to its checkpoint's ``iteration`` (:func:`truncate_log`): the iterations
    after it run again, and their rows (or a torn last line) would stand twice. Prints what went."""
    dropped = truncate_log(log_path, iteration)
    if dropped:
        print(f"resume: {log_path} cut back to its checkpoint's iteration {iteration} ({dropped} lines after it "
              "dropped)", flush=True)  # fmt: skip


class TrainingDivergedError(RuntimeError):
    """Losses or parameters went non-finite; the last good checkpoint is kept."""


def export_jit(alg, path: Path) -> None:
    """The deterministic policy (normaliser + MLP + mean action) as TorchScript, on the CPU."""
    model = alg.get_policy().as_jit().to("cpu").eval()
    save_torchscript_atomic(torch.jit.script(model), path)


def pick_best(out: Path, progress: bool = True) -> dict | None:
    """Every run ends on its best policy as well as its last: the kept policy with the best training success over
    the 10 iterations before it (dbee.learning.runlog.best_checkpoint, scripts/runs.py pick-checkpoint's pick), copied
    atomically to ``out/policy_best.pt``. SPEC's reward can pass its best and loiter (docs/notebook/2026-12-24.md,
    "A PPO hybrid run that learned to loiter"): the last policy is then not the one to use. None (and nothing
    written) where no kept policy has a success in its window."""
    from dbee.learning.runlog import best_checkpoint, read_log, success_drop

    rows = read_log(out)
    try:
        path, iteration, score = best_checkpoint(out, rows)
    except ValueError:
        return None
    copy_atomic(path, out / "policy_best.pt")
    drop = success_drop(rows)
    if progress:
        print(f"best kept policy: iteration {iteration}, training success {score:.3f} -> {out / 'policy_best.pt'}"
              + (f"; {drop}" if drop else ""), flush=True)  # fmt: skip
    return {"policy": str(out / "policy_best.pt"), "kept": str(path), "iteration": iteration,
            "success_rate_window_mean": score, "warning": drop}  # fmt: skip


def keep_policy(out: Path, iteration: int) -> Path:
    """Copy ``out/policy.pt`` to ``out/checkpoints/policy_ITERATION.pt`` (atomically): a run's late policy can
    be worse than an earlier one (a reward optimum that loiters short of the goal; docs/notebook/2026-12-24.md), so
    every checkpointed policy stays evaluable with ``scripts/evaluate.py --controller``."""
    kept = out / "checkpoints" / f"policy_{iteration:05d}.pt"
    kept.parent.mkdir(exist_ok=True)
    copy_atomic(out / "policy.pt", kept)
    return kept


def load_actor(alg, path: Path, neutral_actions: tuple[int, ...] = ()) -> None:
    """Warm start: copy a TorchScript policy's observation normaliser and MLP (as :func:`export_jit` writes
    them) into ``alg``'s actor. The critic and the action std stay as constructed: the critic has to learn the
    values of this run's reward, which may differ from the one the policy was trained on. The outputs listed in
    ``neutral_actions`` then start at 0 for every observation (their rows of the last linear layer zeroed)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--init {path}: no such policy file (a run's policy.pt)")
    try:
        source = torch.jit.load(str(path), map_location="cpu").state_dict()
    except RuntimeError as error:
        raise ValueError(f"--init {path}: not a TorchScript policy ({error.__class__.__name__})") from error
    actor = alg.actor
    for part in ("obs_normalizer", "mlp"):
        target = getattr(actor, part).state_dict()
        given = {k[len(part) + 1 :]: v for k, v in source.items() if k.startswith(part + ".")}
        if set(given) != set(target):
            raise ValueError(f"--init {path}: its {part} has parameters {sorted(given)}, this run's actor "
                             f"{sorted(target)}; use the PPO network sizes of the policy's run")  # fmt: skip
        for key, value in given.items():
            if tuple(value.shape) != tuple(target[key].shape):
                raise ValueError(f"--init {path}: {part}.{key} has shape {tuple(value.shape)}, this run's actor "
                                 f"{tuple(target[key].shape)}; the policy was trained with another observation "
                                 f"(--observation) or actuation, or other network sizes")  # fmt: skip
        getattr(actor, part).load_state_dict({k: v.to(target[k].device) for k, v in given.items()})
    zero_outputs(actor.mlp, neutral_actions)


def check_neutral_actions(neutral_actions: tuple[int, ...], init: Path | None, purpose: str) -> None:
    """A run's ``init_neutral_actions``: only with a policy to start from, and only the 6 action indices."""
    if neutral_actions and init is None:
        raise ValueError(f"init_neutral_actions is for {purpose}: give init (--init POLICY.pt) too")
    bad = [i for i in neutral_actions if not 0 <= i < 6]
    if bad:
        raise ValueError(f"init_neutral_actions {bad}: action indices are 0..5 (dbee.actuation.ACTION_GROUPS)")


def zero_outputs(mlp: torch.nn.Module, outputs: tuple[int, ...]) -> None:
    """Make ``mlp``'s listed outputs 0 for every input: their rows of the last linear layer (weight and bias)
    zeroed. Works on a plain module and on a TorchScript one (:func:`export_jit`'s ``mlp``) alike."""
    if not outputs:
        return
    named = list(mlp.named_parameters())
    weights = [p for n, p in named if n.endswith("weight") and p.dim() == 2]
    biases = [p for n, p in named if n.endswith("bias") and p.dim() == 1]
    if not weights or not biases or weights[-1].shape[0] != biases[-1].shape[0]:
        raise ValueError("zero_outputs: the network's last layer is not a linear layer with a bias")
    bad = [i for i in outputs if not 0 <= i < weights[-1].shape[0]]
    if bad:
        raise ValueError(f"outputs {bad}: the network has {weights[-1].shape[0]} outputs")
    with torch.no_grad():
        weights[-1][list(outputs)] = 0.0
        biases[-1][list(outputs)] = 0.0


def _gather_ranks(ctx: distributed.DistContext, losses: dict, episode_logs: list[dict], ret_sum: torch.Tensor,
                  ret_count: torch.Tensor) -> tuple[dict, list[dict], torch.Tensor, torch.Tensor]:  # fmt: skip
    """Every rank's iteration statistics for the log: losses averaged over ranks (each rank's are over its own
    batch), every rank's episode-log events (the log averages them), the finished-episode returns summed."""
    mine = {"losses": {k: float(v) for k, v in losses.items()}, "logs": episode_logs,
            "ret": (float(ret_sum.item()), float(ret_count.item()))}  # fmt: skip
    parts = ctx.all_gather(mine)
    merged = {k: sum(p["losses"][k] for p in parts) / len(parts) for k in mine["losses"]}
    logs = [log for p in parts for log in p["logs"]]
    total = torch.tensor(sum(p["ret"][0] for p in parts), dtype=torch.float64)
    count = torch.tensor(sum(p["ret"][1] for p in parts), dtype=torch.float64)
    return merged, logs, total, count


def train(cfg: TrainConfig, make_env: Callable[[int], object], task_config: dict, progress: bool = True) -> dict:
    """Run PPO on ``make_env(seed)``, an rsl-rl ``VecEnv`` (e.g. ``dbee.tasks.rsl.RslVecEnv``) whose task
    ``task_config`` describes (it is recorded with the run, under ``config["task"]``); returns the final
    summary, also written to ``out/summary.json``. ``dbee.tasks.rsl.train_stair`` wires the stair task.
    Under torchrun every rank calls this with the same arguments; each returns the summary."""
    from rsl_rl.algorithms import PPO

    check_budget(cfg.iterations, cfg.checkpoint_every, cfg.time_budget_s)  # before anything is built or written
    ctx = distributed.context()
    main = ctx.is_main
    out = Path(cfg.out)
    if main:
        out.mkdir(parents=True, exist_ok=True)
    seed = ctx.seed(cfg.seed)  # cfg.seed + rank: rank 0 (and a single process) keeps cfg.seed
    torch.manual_seed(seed)
    run_config = {**cfg.to_dict(), "task": task_config}
    saved = None
    if cfg.resume:  # before the environment is built: a run that cannot be resumed fails in a second
        saved, source = load_checkpoint(out, ("alg", "iteration", "env_steps", "wall_s"), announce=main)
        check_resumed_config(saved.get("config"), run_config, source, RESUME_CHANGEABLE)
        check_resume_iteration(saved["iteration"], cfg.iterations, source)
        if main:
            announce_truncation(out / "log.jsonl", saved["iteration"])
    env = make_env(seed)
    world_device = env.device
    # What OnPolicyRunner(env, cfg, log_dir=None) builds, without its multi-GPU set-up (which reads the
    # environment and accepts only NCCL on cuda:LOCAL_RANK): the process group is the caller's, gloo included.
    rsl = cfg.ppo.rsl_cfg()
    rsl["multi_gpu"] = ctx.rsl_multi_gpu()
    alg = PPO.construct_algorithm(env.get_observations(), env, rsl, env.device)
    start_iteration, env_steps, wall_before = 0, 0, 0.0
    log_path = out / "log.jsonl"
    if saved is not None:
        try:
            alg.load(saved["alg"], None, True)
        except (RuntimeError, KeyError, ValueError) as error:  # a configuration check passed: an older record
            raise CheckpointError(f"--resume: {source} holds networks that do not fit this run's ({error!s:.200}); "
                                  "resume with the run's own settings (its config.json)") from error  # fmt: skip
        start_iteration, env_steps, wall_before = saved["iteration"], saved["env_steps"], saved["wall_s"]
        state = saved.get("curriculum")
        if state is not None and hasattr(env, "load_curriculum_state") and not ctx.is_distributed:
            env.load_curriculum_state(state)
        elif main and hasattr(env, "load_curriculum_state"):
            print("resume: the checkpoint holds no curriculum state for this run (older checkpoint or several "
                  "ranks); every world restarts at level 0 with episode count 0")  # fmt: skip
    elif cfg.init is not None:
        load_actor(alg, cfg.init, cfg.init_neutral_actions)  # on every rank; broadcast below would copy rank 0's anyway
    if ctx.is_distributed:
        alg.broadcast_parameters()  # rank 0's networks and normalisers everywhere (initial draws differ per seed)
        run_config["distributed"] = {"world_size": ctx.world_size, "backend": ctx.backend,
                                     "worlds_per_rank": env.num_envs}  # fmt: skip
    head = {**record(world_device), "config": run_config}
    if main:
        write_text_atomic(out / "config.json", json.dumps(head, indent=2))
    writer = None
    if cfg.tensorboard and main:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(out / "tensorboard"), purge_step=start_iteration)
    n = env.num_envs
    device = env.device
    ret = torch.zeros(n, device=device)
    ret_sum = torch.zeros((), device=device)
    ret_count = torch.zeros((), device=device)
    obs = env.get_observations().to(device)
    alg.train_mode()
    trainable = [p for p in alg.actor.parameters() if p.requires_grad]
    started = time.perf_counter()
    status, it = "completed", start_iteration
    last = {}
    for it in range(start_iteration, cfg.iterations):
        t0 = time.perf_counter()
        episode_logs: list[dict] = []
        warming = cfg.init is not None and it < cfg.critic_warmup
        for p in trainable:  # frozen: zero KL, so the adaptive schedule keeps the learning rate
            p.requires_grad_(not warming)
        alg.actor.obs_normalizer.train(not warming)  # its statistics frozen too: the actor acts exactly as loaded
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
            distributed.normalize_advantages_(alg.storage, ctx)  # over all ranks' samples; no-op in one process
        collect = time.perf_counter() - t0
        losses = alg.update()
        env_steps += cfg.ppo.steps_per_env * n * ctx.world_size
        it_time = time.perf_counter() - t0
        bad = not all(math.isfinite(float(v)) for v in losses.values()) or not all(
            torch.isfinite(p).all() for p in alg.actor.parameters()
        )
        if ctx.any(bad):  # all ranks stop together, or the others would wait in the next all-reduce
            status = "diverged"
            if main:
                print(f"iteration {it}: losses or parameters non-finite ({losses}); stopping, last checkpoint kept")
            break
        row_ret_sum, row_ret_count = ret_sum, ret_count
        if ctx.is_distributed:
            losses, episode_logs, row_ret_sum, row_ret_count = _gather_ranks(ctx, losses, episode_logs, ret_sum,
                                                                             ret_count)  # fmt: skip
        row = {"iteration": it, "env_steps": env_steps, "wall_s": wall_before + time.perf_counter() - started,
               "steps_per_s": cfg.ppo.steps_per_env * n * ctx.world_size / it_time, "collect_s": collect,
               "learn_s": it_time - collect, "learning_rate": alg.learning_rate,
               "action_std": float(alg.get_policy().output_std.detach().mean()), "critic_warmup": warming}  # fmt: skip
        row.update({f"loss/{k}": float(v) for k, v in losses.items()})
        if int(row_ret_count.item()) > 0:
            row["mean_return"] = float(row_ret_sum.item() / row_ret_count.item())
            ret_sum.zero_()
            ret_count.zero_()
        for key in {k for log in episode_logs for k in log}:
            values = [float(log[key]) for log in episode_logs if key in log]
            row[key.strip("/")] = sum(values) / len(values)
        last = row
        if main:
            with log_path.open("a") as f:
                f.write(json.dumps(row) + "\n")
        if writer is not None:
            for key, value in row.items():
                if key != "iteration":
                    writer.add_scalar(key, value, it)
        if progress and main:
            done_frac = (it + 1 - start_iteration) / max(cfg.iterations - start_iteration, 1)
            elapsed = time.perf_counter() - started
            eta = min(elapsed / done_frac - elapsed, max(cfg.time_budget_s - elapsed, 0.0))  # whichever stops first
            nan = float("nan")
            print(f"it {it:5d} | {row['steps_per_s']:9.0f} steps/s | return {row.get('mean_return', nan):8.2f} "
                  f"| success {row.get('episode/success_rate', nan):.3f} | energy "
                  f"{row.get('episode/energy_j', nan):7.1f} J | level {row.get('curriculum/level_mean', nan):.2f} "
                  f"| ETA {eta:6.0f} s", flush=True)  # fmt: skip
        finished_all = it + 1 >= cfg.iterations
        over = over_time_budget(time.perf_counter() - started, it_time, it == start_iteration, cfg.time_budget_s)
        over_budget = ctx.any(over)  # the ranks' clocks differ: agree
        if main and (finished_all or over_budget or (it + 1) % cfg.checkpoint_every == 0):
            # Each rank's task has its own curriculum; only a single process's is carried over a resume.
            curriculum = env.curriculum_state() if hasattr(env, "curriculum_state") and not ctx.is_distributed else None
            save_checkpoint({"alg": alg.save(), "iteration": it + 1, "env_steps": env_steps,
                             "wall_s": wall_before + time.perf_counter() - started, "config": run_config,
                             "curriculum": curriculum}, out)  # fmt: skip
            export_jit(alg, out / "policy.pt")
            keep_policy(out, it + 1)
        if over_budget and not finished_all:
            status = "time_budget"
            break
    if writer is not None:
        writer.close()
    summary = {**head, "status": status, "iterations_done": it + 1 if status != "diverged" else it,
               "env_steps": env_steps, "wall_s": wall_before + time.perf_counter() - started, "last": last}  # fmt: skip
    if main and status != "diverged":
        summary["best"] = pick_best(out, progress)
    if main:
        write_text_atomic(out / "summary.json", json.dumps(summary, indent=2))
    if status == "diverged":
        raise TrainingDivergedError(f"training diverged at iteration {it}; see {log_path}")
    return summary
