"""Data-parallel training (dbee.learning.distributed) on 2 gloo ranks on the CPU.

One PPO update on two ranks that each hold half of a fixed synthetic rollout must give the parameters (and
normaliser statistics) of one process updating on the whole rollout; the moment merges must give the
statistics of the concatenated data; ``torchrun`` must run scripts/train.py end to end with rank 0 alone
writing. Needs no GPU; the equivalence tests need no simulator.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import torch.distributed as tdist
from tensordict import TensorDict

from dbee.learning import distributed
from dbee.learning.ppo import PPOConfig

pytestmark = pytest.mark.skipif(
    not (tdist.is_available() and tdist.is_gloo_available()),
    reason="torch.distributed with the gloo backend is not in this torch build",
)

REPO = Path(__file__).resolve().parents[2]
WORLD = 2  # ranks
ENVS, STEPS, OBS_DIM, ACT_DIM = 8, 4, 5, 2  # ENVS over all ranks: ENVS // WORLD each
EPOCHS = (1, 2)  # learning epochs of the compared updates (one mini-batch each)
# float32: the two ranks sum their halves' losses, means and variances in another order than one process does,
# and a 4-sample forward pass may round differently from an 8-sample one (last bits, ~1e-7 relative); one
# Adam step at learning rate 1e-3 moves each parameter by about 1e-3, so agreement to 1e-6 is a tight check.
ATOL = 1e-6
SAMPLES = (5, 9)  # rows each rank holds in the moment tests: unequal on purpose


def _ppo(num_envs: int, epochs: int, multi_gpu: dict | None):
    """rsl-rl PPO on the CPU, small networks; the same initial parameters in every process."""
    from rsl_rl.algorithms import PPO

    torch.manual_seed(0)
    obs = TensorDict({"policy": torch.zeros(num_envs, OBS_DIM), "critic": torch.zeros(num_envs, OBS_DIM)},
                     batch_size=[num_envs])  # fmt: skip
    cfg = replace(PPOConfig(), steps_per_env=STEPS, learning_epochs=epochs, mini_batches=1, actor_hidden=(16,),
                  critic_hidden=(16,))  # fmt: skip
    rsl = cfg.rsl_cfg()
    rsl["multi_gpu"] = multi_gpu
    with contextlib.redirect_stdout(io.StringIO()):  # the model summaries
        return PPO.construct_algorithm(obs, SimpleNamespace(num_envs=num_envs, num_actions=ACT_DIM), rsl, "cpu")


def _rollout(alg) -> dict[str, torch.Tensor]:
    """A fixed rollout of all ENVS worlds (identical in every process): observations (STEPS + 1, ENVS, OBS_DIM)
    off-centre so the normaliser matters, random rewards, dones and values, and actions drawn from a Gaussian
    0.1 away from the policy's mean, with their log-probabilities, so the KL is clearly non-zero and the
    adaptive learning rate reacts the same way in both runs rather than on rounding noise near KL = 0."""
    g = torch.Generator().manual_seed(1)
    obs = 1.0 + 2.0 * torch.randn(STEPS + 1, ENVS, OBS_DIM, generator=g)
    flat = obs[:STEPS].reshape(-1, OBS_DIM)
    with torch.no_grad():
        alg.actor(TensorDict({"policy": flat, "critic": flat}, batch_size=[flat.shape[0]]), stochastic_output=True)
        mean, std = (p.reshape(STEPS, ENVS, ACT_DIM) for p in alg.actor.output_distribution_params)
    mean = mean + 0.1 * torch.randn(mean.shape, generator=g)
    std = std.expand_as(mean).clone()
    actions = mean + std * torch.randn(mean.shape, generator=g)
    log_prob = torch.distributions.Normal(mean, std).log_prob(actions).sum(-1)
    return {"obs": obs, "actions": actions, "mean": mean, "std": std, "log_prob": log_prob,
            "rewards": torch.randn(STEPS, ENVS, generator=g),
            "dones": (torch.rand(STEPS, ENVS, generator=g) < 0.25).long(),
            "values": torch.randn(STEPS, ENVS, 1, generator=g)}  # fmt: skip


def _update(alg, data: dict, envs: slice, ctx: distributed.DistContext, global_advantages: bool = True) -> dict:
    """Put worlds ``envs`` of the rollout into the storage, compute returns, one ``update()``; the new state."""
    from rsl_rl.storage import RolloutStorage

    def group(x: torch.Tensor) -> TensorDict:
        return TensorDict({"policy": x, "critic": x}, batch_size=[x.shape[0]])

    for t in range(STEPS):
        tr = RolloutStorage.Transition()
        tr.observations = group(data["obs"][t, envs])
        tr.actions, tr.rewards, tr.dones = data["actions"][t, envs], data["rewards"][t, envs], data["dones"][t, envs]
        tr.values, tr.actions_log_prob = data["values"][t, envs], data["log_prob"][t, envs]
        tr.distribution_params = (data["mean"][t, envs], data["std"][t, envs])
        alg.storage.add_transition(tr)
    alg.compute_returns(group(data["obs"][STEPS, envs]))
    if global_advantages:
        distributed.normalize_advantages_(alg.storage, ctx)
    alg.update()
    state = {f"actor.{k}": v.clone() for k, v in alg.actor.state_dict().items()}
    state.update({f"critic.{k}": v.clone() for k, v in alg.critic.state_dict().items()})
    return {"state": state, "learning_rate": alg.learning_rate}


def _moment_data() -> torch.Tensor:
    return 3.0 + 2.0 * torch.randn(sum(SAMPLES), 3, generator=torch.Generator().manual_seed(2))


def _rows(rank: int) -> slice:
    return slice(sum(SAMPLES[:rank]), sum(SAMPLES[: rank + 1]))


def _worker(rank: int, folder: str) -> None:
    """One rank: join a gloo group through a file store (no ports), run every distributed computation, save."""
    from rsl_rl.modules.normalization import EmpiricalNormalization

    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(WORLD))
    tdist.init_process_group("gloo", init_method=f"file://{folder}/store", rank=rank, world_size=WORLD)
    ctx = distributed.init("cpu")
    half = slice(rank * ENVS // WORLD, (rank + 1) * ENVS // WORLD)
    out: dict = {"ctx": ctx}
    for epochs in EPOCHS:
        alg = _ppo(ENVS // WORLD, epochs, ctx.rsl_multi_gpu())
        alg.broadcast_parameters()
        out[f"ppo{epochs}"] = _update(alg, _rollout(alg), half, ctx)
    alg = _ppo(ENVS // WORLD, 1, ctx.rsl_multi_gpu())
    out["ppo_local_advantages"] = _update(alg, _rollout(alg), half, ctx, global_advantages=False)
    x = _moment_data()[_rows(rank)]
    out["moments"] = distributed.all_reduce_moments(x, ctx)
    out["mean_std"] = distributed.global_mean_std(x, ctx)
    norm = EmpiricalNormalization(3)
    norm.update(x)  # rsl-rl merges across ranks itself when a process group runs
    norm.update(2.0 * x)
    out["normaliser"] = (norm.mean, norm.std, int(norm.count))
    torch.manual_seed(10 + rank)  # different parameters per rank, then rank 0's everywhere
    net = torch.nn.Linear(3, 2)
    ctx.broadcast_module(net)
    out["broadcast"] = {k: v.clone() for k, v in net.state_dict().items()}
    net.zero_grad()
    net(x).square().sum().backward()  # a sum: the mean over ranks is then the all-data sum / WORLD
    ctx.all_reduce_gradients(net.parameters())
    out["grads"] = [p.grad.clone() for p in net.parameters()]
    out["any"], out["none"] = ctx.any(rank == 1), ctx.any(False)
    out["gather"] = ctx.all_gather({"rank": rank})
    torch.save(out, Path(folder) / f"rank{rank}.pt")
    distributed.shutdown()


@pytest.fixture(scope="module")
def ranks(tmp_path_factory) -> list[dict]:
    """What each of the 2 gloo ranks computed."""
    import torch.multiprocessing as mp

    folder = tmp_path_factory.mktemp("gloo")
    mp.spawn(_worker, args=(str(folder),), nprocs=WORLD, join=True)
    return [torch.load(folder / f"rank{r}.pt", weights_only=False) for r in range(WORLD)]


def _max_diff(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a)


@pytest.mark.parametrize("epochs", EPOCHS)
def test_two_ranks_update_like_one_process_on_the_combined_batch(ranks, epochs):
    single = _ppo(ENVS, epochs, None)
    ref = _update(single, _rollout(single), slice(None), distributed.DistContext())
    fresh = _ppo(ENVS, epochs, None)
    initial = {f"{name}.{k}": v for name, model in (("actor", fresh.actor), ("critic", fresh.critic))
               for k, v in model.state_dict().items() if "mlp" in k}  # fmt: skip
    moved = max(float((ref["state"][k] - v).abs().max()) for k, v in initial.items())
    assert moved > 100 * ATOL  # the update did move the weights
    for r in ranks:
        state = r[f"ppo{epochs}"]["state"]
        diff = _max_diff(state, ref["state"])  # weights, action std and the normalisers' mean/var/std/count
        weights = _max_diff({k: state[k] for k in initial}, {k: ref["state"][k] for k in initial})
        print(
            f"epochs={epochs} rank {r['ctx'].rank}: max |state - single| {diff:.3g} (weights {weights:.3g}; "
            f"the update moved them by up to {moved:.3g}; learning rate {ref['learning_rate']:.3g})"
        )
        assert diff <= ATOL
        assert r[f"ppo{epochs}"]["learning_rate"] == pytest.approx(ref["learning_rate"], rel=1e-6)
        assert torch.equal(r[f"ppo{epochs}"]["state"]["actor.obs_normalizer.count"], torch.tensor(ENVS * STEPS))


def test_per_rank_advantage_normalisation_would_differ(ranks):
    """Why the loop renormalises: rsl-rl's per-rank (local) advantage normalisation gives another update."""
    single = _ppo(ENVS, 1, None)
    ref = _update(single, _rollout(single), slice(None), distributed.DistContext())
    diff = max(_max_diff(r["ppo_local_advantages"]["state"], ref["state"]) for r in ranks)
    print(f"local advantage normalisation: max |param - single| = {diff:.3g}")
    assert diff > 100 * ATOL


def test_moment_merges_match_the_concatenated_data(ranks):
    x = _moment_data()
    full = distributed.moments(x)
    parts = distributed.merge_moments(distributed.moments(x[_rows(r)]) for r in range(WORLD))
    for m in [parts] + [r["moments"] for r in ranks]:
        assert float(m.count) == sum(SAMPLES)
        torch.testing.assert_close(m.mean, full.mean, atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(m.var, full.var, atol=1e-5, rtol=1e-6)
    for r in ranks:
        mean, std = r["mean_std"]
        torch.testing.assert_close(mean, x.mean(), atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(std, x.std(), atol=1e-6, rtol=1e-6)  # unbiased, as PPO's advantages


def test_rsl_rl_normaliser_statistics_are_merged_across_ranks(ranks):
    from rsl_rl.modules.normalization import EmpiricalNormalization

    x = _moment_data()
    norm = EmpiricalNormalization(3)
    norm.update(x)
    norm.update(2.0 * x)
    for r in ranks:
        mean, std, count = r["normaliser"]
        assert count == 2 * sum(SAMPLES)
        torch.testing.assert_close(mean, norm.mean, atol=1e-5, rtol=1e-6)
        torch.testing.assert_close(std, norm.std, atol=1e-5, rtol=1e-6)


def test_collectives(ranks):
    x = _moment_data()
    torch.manual_seed(10)
    net = torch.nn.Linear(3, 2)
    net(x).square().sum().backward()
    for r in ranks:
        for k, v in net.state_dict().items():
            assert torch.equal(r["broadcast"][k], v)  # rank 0's parameters everywhere
        for got, p in zip(r["grads"], net.parameters(), strict=True):
            torch.testing.assert_close(got, p.grad / WORLD, atol=1e-5, rtol=1e-5)
        assert r["any"] is True and r["none"] is False
        assert r["gather"] == [{"rank": 0}, {"rank": 1}]
        assert r["ctx"].world_size == WORLD and r["ctx"].backend == "gloo" and r["ctx"].device == "cpu"
    assert [r["ctx"].seed(7) for r in ranks] == [7, 8]


def test_single_process_context_is_a_no_op(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    ctx = distributed.init("cpu")
    assert not ctx.is_distributed and ctx.is_main and ctx.rsl_multi_gpu() is None and ctx.seed(3) == 3
    t = torch.tensor([2.0])
    assert ctx.any(True) and not ctx.any(False) and ctx.all_gather(5) == [5]
    assert torch.equal(ctx.all_reduce_mean_(t), torch.tensor([2.0]))


def test_setup_errors_name_the_fix(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.delenv("MASTER_ADDR", raising=False)
    with pytest.raises(distributed.DistributedSetupError, match="launch through torchrun"):
        distributed.init("cpu")
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    monkeypatch.setenv("MASTER_PORT", "29500")
    monkeypatch.setattr(distributed, "_cuda_counts", lambda: (1, 1))  # one GPU visible, rank 1 needs cuda:1
    with pytest.raises(distributed.DistributedSetupError, match="nproc_per_node.*--device cpu"):
        distributed.init("cuda")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(distributed.DistributedSetupError, match="RANK"):
        distributed.init("cpu")


def test_torchrun_trains_with_rank_0_writing(tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={WORLD}",
               str(REPO / "scripts" / "train.py"), "--device", "cpu", "--worlds", "2", "--terrain", "flat",
               "--iterations", "1", "--steps-per-env", "4", "--no-tensorboard", "--out", str(out)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for key in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert done.stdout.count("it     0 |") == 1 and done.stdout.count("completed: 1 iterations") == 1  # rank 0 only
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint.pt", "checkpoints", "config.json", "log.jsonl", "policy.pt", "summary.json", "terrain"
    ]  # fmt: skip
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["policy_00001.pt"]  # rank 0's, once
    assert [p.name for p in (out / "terrain").iterdir()] == ["flat.usda"]
    assert len((out / "log.jsonl").read_text().splitlines()) == 1  # appended by one rank
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["env_steps"] == WORLD * 2 * 4
    assert summary["config"]["distributed"] == {"world_size": WORLD, "backend": "gloo", "worlds_per_rank": 2}
