"""PPO: GAE and time-out bootstrapping against hand computations; the training loop's files, resume and
divergence handling on a tiny CPU run."""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from dbee.tasks.rsl import train_stair
from dbee.tasks.stair import StairTaskConfig
from tensordict import TensorDict

from dbee.learning.ppo import PPOConfig, TrainConfig, TrainingDivergedError, over_time_budget

GAMMA, LAM = 0.9, 0.8


def tiny_ppo(num_envs: int, steps: int):
    from rsl_rl.algorithms import PPO

    obs = TensorDict({"policy": torch.zeros(num_envs, 3), "critic": torch.zeros(num_envs, 3)}, batch_size=[num_envs])
    cfg = replace(PPOConfig(), steps_per_env=steps, gamma=GAMMA, lam=LAM, actor_hidden=(4,), critic_hidden=(4,))
    rsl = cfg.rsl_cfg()
    rsl["multi_gpu"] = None
    env = SimpleNamespace(num_envs=num_envs, num_actions=1)
    return PPO.construct_algorithm(obs, env, rsl, "cpu"), obs


class ConstantCritic(torch.nn.Module):
    """Stands in for the critic's last-value forward pass: returns fixed values."""

    def __init__(self, values):
        super().__init__()
        self.values = values

    def forward(self, obs):
        return self.values

    def get_hidden_state(self):
        return None

    def reset(self, dones=None, hidden_state=None):
        pass


def test_gae_matches_the_hand_computation():
    alg, obs = tiny_ppo(num_envs=1, steps=3)
    st = alg.storage
    st.rewards[:, 0, 0] = torch.tensor([1.0, 0.0, 2.0])
    st.values[:, 0, 0] = torch.tensor([0.5, 1.0, 1.5])
    st.dones[:, 0, 0] = torch.tensor([0, 1, 0], dtype=torch.uint8)  # the episode ends after step 1
    alg.critic = ConstantCritic(torch.tensor([[3.0]]))  # V(s_3)
    alg.normalize_advantage_per_mini_batch = True  # keep the raw advantages
    alg.compute_returns(obs)
    # By hand, backwards: delta_t = r_t + gamma (1 - done_t) V_{t+1} - V_t,
    # A_t = delta_t + gamma lam (1 - done_t) A_{t+1}
    d2 = 2.0 + 0.9 * 3.0 - 1.5  # 3.2
    a2 = d2
    d1 = 0.0 - 1.0  # done: no bootstrap
    a1 = d1
    d0 = 1.0 + 0.9 * 1.0 - 0.5  # 1.4
    a0 = d0 + 0.9 * 0.8 * a1  # 0.68
    expected_returns = torch.tensor([a0 + 0.5, a1 + 1.0, a2 + 1.5])
    torch.testing.assert_close(st.returns[:, 0, 0], expected_returns)
    torch.testing.assert_close(st.advantages[:, 0, 0], torch.tensor([a0, a1, a2]))


def test_time_outs_are_bootstrapped_with_the_value():
    alg, obs = tiny_ppo(num_envs=2, steps=1)
    alg.act(obs)
    alg.transition.values = torch.tensor([[2.0], [5.0]])
    rewards = torch.tensor([1.0, 1.0])
    alg.process_env_step(obs, rewards, torch.tensor([1, 1]), {"time_outs": torch.tensor([True, False])})
    # A time-out is not a terminal state: r + gamma V(s) stands in for the cut-off tail.
    torch.testing.assert_close(alg.storage.rewards[0, :, 0], torch.tensor([1.0 + GAMMA * 2.0, 1.0]))


def tiny_run(tmp_path, **overrides) -> tuple[StairTaskConfig, TrainConfig]:
    task = StairTaskConfig(world_count=4, device="cpu", terrain="flat", episode_length_s=0.2,
                           terrain_dir=tmp_path / "terrain")  # fmt: skip
    ppo = replace(PPOConfig(), steps_per_env=4, actor_hidden=(8,), critic_hidden=(8,), mini_batches=1)
    values = dict(ppo=ppo, iterations=2, checkpoint_every=1, out=tmp_path / "run", tensorboard=False)
    values.update(overrides)
    return task, TrainConfig(**values)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ppo")
    task, cfg = tiny_run(tmp)
    return task, cfg, train_stair(task, cfg, progress=False)


def test_training_writes_its_files(trained):
    _, cfg, summary = trained
    out = cfg.out
    assert summary["status"] == "completed" and summary["iterations_done"] == 2
    assert summary["env_steps"] == 2 * 4 * 4
    for name in ("config.json", "log.jsonl", "checkpoint.pt", "policy.pt", "summary.json"):
        assert (out / name).is_file(), name
    assert not list(out.glob("**/*.tmp*"))  # atomic writes leave no temporaries
    # every checkpoint's policy is kept (checkpoint_every=1), the last one identical to policy.pt
    kept = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert kept == ["policy_00001.pt", "policy_00002.pt"]
    assert (out / "checkpoints" / "policy_00002.pt").read_bytes() == (out / "policy.pt").read_bytes()
    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1] and all(r["steps_per_s"] > 0 for r in rows)
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["task"]["world_count"] == 4 and config["config"]["ppo"]["gamma"] == 0.99
    policy = torch.jit.load(str(out / "policy.pt"))
    obs = torch.randn(5, 58)
    action = policy(obs)
    assert action.shape == (5, 6) and torch.equal(action, policy(obs))  # deterministic


def test_resume_continues_the_run(trained):
    """The checkpoint carries the task's curriculum state (levels, episode counts, random counter), and the
    resumed run starts from it: episode counts planted in the checkpoint come back (a restart would put them
    back to 0) and only grow."""
    task, cfg, _ = trained
    checkpoint = cfg.out / "checkpoint.pt"
    saved = torch.load(checkpoint, weights_only=False)
    assert set(saved["curriculum"]) == {"level", "variation", "episode_count", "counter"}
    assert saved["curriculum"]["episode_count"].shape == (4,)
    planted = np.array([5, 6, 7, 8], dtype=np.int32)
    saved["curriculum"]["episode_count"] = planted
    torch.save(saved, checkpoint)
    summary = train_stair(task, replace(cfg, iterations=3, resume=True), progress=False)
    after = torch.load(checkpoint, weights_only=False)["curriculum"]["episode_count"]
    assert (after >= planted).all(), after
    assert summary["iterations_done"] == 3 and summary["env_steps"] == 3 * 4 * 4
    rows = [json.loads(line) for line in (cfg.out / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1, 2]


def test_resume_without_checkpoint_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train_stair(*tiny_run(tmp_path, resume=True), progress=False)


def test_divergence_stops_and_keeps_the_last_checkpoint(trained, monkeypatch):
    from rsl_rl.algorithms import PPO

    task, cfg, _ = trained
    before = (cfg.out / "checkpoint.pt").read_bytes()
    monkeypatch.setattr(PPO, "update", lambda self: {"value": float("nan"), "surrogate": 0.0})
    with pytest.raises(TrainingDivergedError, match="diverged"):
        train_stair(task, replace(cfg, iterations=10, resume=True), progress=False)
    assert (cfg.out / "checkpoint.pt").read_bytes() == before
    assert json.loads((cfg.out / "summary.json").read_text())["status"] == "diverged"


def test_warm_start_copies_the_actor_and_freezes_it_during_the_critic_warmup(trained, tmp_path):
    """``init``: the new run's actor starts as the given policy; during the critic warm-up it stays exactly so
    (parameters and normaliser statistics), while the critic learns; afterwards the actor trains again."""
    task, cfg, _ = trained
    source = torch.jit.load(str(cfg.out / "policy.pt"))
    obs = torch.randn(16, 58)
    _, warm = tiny_run(tmp_path / "warm", init=cfg.out / "policy.pt", critic_warmup=2)
    summary = train_stair(task, warm, progress=False)
    assert summary["iterations_done"] == 2
    frozen = torch.jit.load(str(warm.out / "policy.pt"))
    assert torch.equal(frozen(obs), source(obs))
    rows = [json.loads(line) for line in (warm.out / "log.jsonl").read_text().splitlines()]
    assert [r["critic_warmup"] for r in rows] == [True, True] and rows[-1]["loss/value"] > 0
    assert json.loads((warm.out / "config.json").read_text())["config"]["init"] == str(cfg.out / "policy.pt")
    train_stair(task, replace(warm, iterations=3, resume=True), progress=False)
    assert not torch.equal(torch.jit.load(str(warm.out / "policy.pt"))(obs), source(obs))


def test_warm_start_can_start_actions_at_their_neutral(trained, tmp_path):
    """``init_neutral_actions`` (a ground-first curriculum: a wheels-only policy continued as hybrid): those
    outputs start at exactly 0 for every observation, the others act as the source policy does."""
    task, cfg, _ = trained
    source = torch.jit.load(str(cfg.out / "policy.pt"))
    obs = torch.randn(16, 58)
    _, warm = tiny_run(tmp_path / "warm", init=cfg.out / "policy.pt", critic_warmup=1, iterations=1)
    warm = replace(warm, init_neutral_actions=(2, 3, 4, 5))
    train_stair(task, warm, progress=False)
    started = torch.jit.load(str(warm.out / "policy.pt"))(obs)
    assert torch.equal(started[:, 2:], torch.zeros(16, 4))
    assert torch.equal(started[:, :2], source(obs)[:, :2]) and source(obs)[:, 2:].abs().min() > 0
    assert json.loads((warm.out / "config.json").read_text())["config"]["init_neutral_actions"] == [2, 3, 4, 5]
    with pytest.raises(ValueError, match="init_neutral_actions is for a warm start"):
        TrainConfig(init_neutral_actions=(4,))
    with pytest.raises(ValueError, match=r"init_neutral_actions \[6\]"):
        TrainConfig(init=cfg.out / "policy.pt", init_neutral_actions=(6,))


def test_warm_start_refuses_a_policy_of_another_shape(trained, tmp_path):
    task, _, _ = trained
    other = torch.jit.script(torch.nn.Sequential(torch.nn.Linear(23, 6)))
    other.save(str(tmp_path / "other.pt"))
    with pytest.raises(ValueError, match="obs_normalizer"):
        train_stair(task, tiny_run(tmp_path / "run", init=tmp_path / "other.pt")[1], progress=False)
    with pytest.raises(FileNotFoundError, match="no such policy"):
        train_stair(task, tiny_run(tmp_path / "run", init=tmp_path / "missing.pt")[1], progress=False)


def test_a_budget_that_trains_nothing_is_refused_by_name(tmp_path):
    """0 iterations wrote a summary of a run that did nothing (exit 0), 0 steps per env failed inside rsl-rl:
    refused by name before an environment is built or a file written (PPO and SHAC alike)."""
    from dbee.learning.ppo import train
    from dbee.learning.shac import ShacTrainConfig, train_shac

    def no_env(seed):
        raise AssertionError("the environment was built")

    for bad, message in ((dict(iterations=0), "--iterations 0"), (dict(checkpoint_every=0), "--checkpoint-every 0"),
                         (dict(time_budget_s=0.0), "--time-budget 0.0"),
                         (dict(time_budget_s=float("nan")), "--time-budget nan")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            train(TrainConfig(out=tmp_path / "ppo", **bad), no_env, {}, progress=False)
        with pytest.raises(ValueError, match=message):
            train_shac(ShacTrainConfig(out=tmp_path / "shac", **bad), None, {}, progress=False)
    assert not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match="--steps-per-env 0: give at least 1"):
        PPOConfig(steps_per_env=0)
    with pytest.raises(ValueError, match="mini_batches 0"):
        PPOConfig(mini_batches=0)


def copied_run(cfg: TrainConfig, tmp_path) -> TrainConfig:
    """The trained run copied (other tests resume the original); the copy's config differs only in ``out``."""
    import shutil

    shutil.copytree(cfg.out, tmp_path / "copy")
    return replace(cfg, out=tmp_path / "copy")


def test_an_interrupted_run_resumes_from_the_previous_checkpoint_without_logging_twice(trained, tmp_path):
    """Killed after logging iterations its checkpoint does not hold, the last line torn, and checkpoint.pt
    damaged: the resume falls back to checkpoint_previous.pt and cuts the log back to that checkpoint's
    iteration, so every iteration is logged once."""
    task, cfg, _ = trained
    cfg = copied_run(cfg, tmp_path)
    previous = torch.load(cfg.out / "checkpoint_previous.pt", weights_only=False)["iteration"]
    log = cfg.out / "log.jsonl"
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(previous + 1))  # one more than the fallback holds
    with log.open("a") as f:  # the kill: one replayed row more and half of another
        f.write(json.dumps({**rows[-1], "iteration": previous + 1}) + "\n" + json.dumps(rows[-1])[:30])
    damaged = cfg.out / "checkpoint.pt"
    damaged.write_bytes(damaged.read_bytes()[:1000])
    summary = train_stair(task, replace(cfg, iterations=previous + 2, resume=True), progress=False)
    assert summary["iterations_done"] == previous + 2 and summary["env_steps"] == (previous + 2) * 4 * 4
    assert [json.loads(line)["iteration"] for line in log.read_text().splitlines()] == list(range(previous + 2))
    assert torch.load(damaged, weights_only=False)["iteration"] == previous + 2  # written anew


def test_resume_refuses_another_configuration_by_name(trained, tmp_path):
    """A changed observation crashed on the networks' shapes, a changed actuation rewrote config.json: both
    are refused before anything is built, naming the setting; so is a resume with no iterations left."""
    task, cfg, _ = trained
    cfg = copied_run(cfg, tmp_path)
    record = (cfg.out / "config.json").read_text()
    done = torch.load(cfg.out / "checkpoint.pt", weights_only=False)["iteration"]
    resume = replace(cfg, iterations=done + 1, resume=True)
    with pytest.raises(ValueError, match=r"task.observation = 'scan6x6', now 'paper23'"):
        train_stair(replace(task, observation="paper23"), resume, progress=False)
    with pytest.raises(ValueError, match=r"task.actuation = 'hybrid', now 'wheels_only'"):
        train_stair(replace(task, actuation="wheels_only"), resume, progress=False)
    with pytest.raises(ValueError, match=rf"--iterations {done}: the run is at iteration {done} already"):
        train_stair(task, replace(resume, iterations=done), progress=False)
    assert (cfg.out / "config.json").read_text() == record


def test_every_run_ends_on_its_best_kept_policy(tmp_path):
    """pick_best: the kept policy with the best training success over the 10 iterations before it is copied to
    policy_best.pt; a run whose success fell after its best says so (SPEC's reward can loiter)."""
    from dbee.learning.ppo import pick_best

    (tmp_path / "checkpoints").mkdir()
    for n in (20, 40, 60):
        (tmp_path / "checkpoints" / f"policy_{n:05d}.pt").write_bytes(f"policy {n}".encode())
    success = [0.1] * 10 + [0.3] * 10 + [0.9] * 20 + [0.2] * 20  # best in iterations 20-39, then a collapse
    rows = [{"iteration": i, "episode/success_rate": s} for i, s in enumerate(success)]
    (tmp_path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    best = pick_best(tmp_path, progress=False)
    assert best["iteration"] == 40 and best["success_rate_window_mean"] == pytest.approx(0.9)
    assert (tmp_path / "policy_best.pt").read_bytes() == b"policy 40"
    assert best["warning"] is not None and "fell" in best["warning"]
    # No episode ended in any kept policy's window: nothing to pick, nothing written.
    (tmp_path / "log.jsonl").write_text(json.dumps({"iteration": 0, "steps_per_s": 1.0}) + "\n")
    (tmp_path / "policy_best.pt").unlink()
    assert pick_best(tmp_path, progress=False) is None and not (tmp_path / "policy_best.pt").exists()


def test_the_first_iteration_of_a_process_does_not_end_a_time_budget():
    """A fresh machine's first iteration carries the kernel compilation (202 s for four runs at once, 2026-12-25):
    it must not predict the next, or a 300 s budget ends after one iteration."""
    assert not over_time_budget(202.0, 202.0, first_of_process=True, time_budget_s=300.0)
    assert over_time_budget(202.0, 202.0, first_of_process=False, time_budget_s=300.0)
    assert not over_time_budget(290.0, 5.0, first_of_process=False, time_budget_s=300.0)
    assert over_time_budget(296.0, 5.0, first_of_process=False, time_budget_s=300.0)
    assert over_time_budget(301.0, 0.0, first_of_process=True, time_budget_s=300.0)  # spent: stop whatever
