"""SHAC's losses on hand examples, the normaliser, and the learner on a small differentiable toy problem."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from dbee.learning.shac import (
    Normalizer,
    ShacConfig,
    ShacLearner,
    ShacTrainConfig,
    anchor_penalty,
    td_lambda_targets,
    window_return,
)


def test_window_return_hand_example():
    rewards = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    alive = torch.tensor([[True, True], [True, False]])  # world 1's episode ended in step 0
    value = torch.tensor([10.0, 10.0])
    bootstrap = torch.tensor([True, False])
    got = window_return(rewards, alive, value, bootstrap, gamma=0.5)
    # world 0: 1 + 0.5 * 3 + 0.25 * 10; world 1: 2 (later reward masked, no tail)
    assert got.tolist() == pytest.approx([5.0, 2.0])


@pytest.mark.parametrize(("lam", "expected"), [(0.5, 3.5), (1.0, 4.0), (0.0, 3.0)])
def test_td_lambda_hand_example(lam, expected):
    rewards = torch.tensor([[1.0], [2.0]])
    values = torch.tensor([[0.0], [4.0], [8.0]])
    alive = torch.tensor([[True], [True]])
    targets = td_lambda_targets(rewards, values, alive, torch.tensor([True]), gamma=0.5, lam=lam)
    # G_2 = 8; G_1 = 2 + 0.5 (1 - lam) 8 + 0.5 lam 8 = 6 for any lam;
    # G_0 = 1 + 0.5 ((1 - lam) 4 + lam 6): 3.5 at lam 0.5, 4 (Monte Carlo) at 1, 3 (TD(0)) at 0
    assert targets[1, 0].item() == pytest.approx(6.0)
    assert targets[0, 0].item() == pytest.approx(expected)


def test_anchor_penalty_compares_executed_actions():
    """Means and references beyond [-1, 1] act as the bound: 2 against 3 costs nothing, 0.5 against 3 costs
    weight * 0.5^2, -0.2 against -0.6 costs weight * 0.4^2; the gradient of a saturated mean is zero."""
    mean = torch.tensor([[2.0, 0.5, -0.2, 0.0, 0.0, 0.0]], requires_grad=True)
    reference = torch.tensor([[3.0, 3.0, -0.6, 0.0, 0.0, 0.0]])
    penalty = anchor_penalty(mean, reference, 2.0)
    assert penalty.item() == pytest.approx(2.0 * (0.25 + 0.16))
    penalty.sum().backward()
    assert mean.grad[0, 0] == 0.0 and mean.grad[0, 1].item() == pytest.approx(2.0 * 2 * (0.5 - 1.0))


def test_td_lambda_stops_at_episode_end_and_honours_bootstrap():
    rewards = torch.tensor([[1.0, 1.0], [2.0, 2.0]])
    values = torch.tensor([[0.0, 0.0], [4.0, 4.0], [8.0, 8.0]])
    alive = torch.tensor([[True, True], [False, True]])  # world 0 ended in step 0
    targets = td_lambda_targets(rewards, values, alive, torch.tensor([True, False]), gamma=0.5, lam=0.5)
    assert targets[0, 0].item() == pytest.approx(1.0)  # nothing after the end
    assert targets[1, 1].item() == pytest.approx(2.0)  # no bootstrap past the window (terminated)
    assert targets[0, 1].item() == pytest.approx(1.0 + 0.5 * (0.5 * 4.0 + 0.5 * 2.0))


def test_normalizer_matches_numpy_over_batches():
    rng = np.random.default_rng(0)
    a, b = rng.normal(2.0, 3.0, (50, 4)), rng.normal(-1.0, 0.5, (70, 4))
    norm = Normalizer(4)
    norm.update(torch.tensor(a, dtype=torch.float32))
    norm.update(torch.tensor(b, dtype=torch.float32))
    both = np.concatenate([a, b])
    np.testing.assert_allclose(norm.mean.numpy(), both.mean(axis=0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), both.var(axis=0), rtol=1e-4, atol=1e-5)


class PointMass:
    """A differentiable 1-D point mass with the task's interface: x' = x + 0.1 a_0, reward -(x' - 1)^2."""

    def __init__(self, world_count: int = 64, nan_after: int | None = None):
        self.world_count, self.observation_size, self.torch_device = world_count, 3, torch.device("cpu")
        self.x = torch.zeros(world_count)
        self.alive = torch.ones(world_count, dtype=torch.bool)
        self.steps, self.nan_after = 0, nan_after

    def _obs(self):
        return torch.stack([self.x, 1.0 - self.x, torch.ones_like(self.x)], dim=1)

    def reset(self):
        self.x = torch.zeros(self.world_count)
        return self._obs()

    def cut(self):
        self.x = torch.where(self.x.detach() > 3.0, torch.zeros_like(self.x), self.x.detach())
        return self._obs()

    def step(self, action):
        self.steps += 1
        self.x = self.x + 0.1 * action[:, 0]
        reward = -((self.x - 1.0) ** 2)
        if self.nan_after is not None and self.steps > self.nan_after:
            reward = reward * math.nan
        return self._obs(), reward, self.alive.clone()

    def window_end(self):
        return self.alive.clone(), ~self.alive

    def statistics(self, clear=True):
        return {}


def test_shac_learner_improves_a_differentiable_toy_problem():
    torch.manual_seed(0)
    env = PointMass()
    cfg = ShacConfig(horizon=4, actor_hidden=(32,), critic_hidden=(32,), actor_learning_rate=3e-3, init_std=0.1)
    learner = ShacLearner(cfg, env.observation_size, 6, env.torch_device, init=None)
    env.reset()
    rows = [learner.iteration(env) for _ in range(60)]
    first = np.mean([r["reward_mean"] for r in rows[:5]])
    last = np.mean([r["reward_mean"] for r in rows[-5:]])
    # The reward is -(x - 1)^2 with x starting at 0 (-1 per step at rest): the learner must close most of the gap.
    assert last > first + 0.5, (first, last)
    assert all("grad/norm_before_clip" in r and r["grad/nonfinite_fraction"] == 0.0 for r in rows)
    assert rows[-1]["grad/norm_after_clip"] <= cfg.max_grad_norm + 1e-4


def test_shac_learner_skips_a_non_finite_gradient():
    torch.manual_seed(0)
    env = PointMass(nan_after=4)  # the second window's rewards are NaN
    cfg = ShacConfig(horizon=4, actor_hidden=(8,), critic_hidden=(8,))
    learner = ShacLearner(cfg, env.observation_size, 6, env.torch_device, init=None)
    env.reset()
    learner.iteration(env)
    before = [p.detach().clone() for p in learner.actor_params]
    row = learner.iteration(env)
    assert row["grad/nonfinite_fraction"] > 0.0
    assert row["grad/skipped_total"] == 1
    assert all(torch.equal(a, b) for a, b in zip(before, learner.actor_params, strict=True))


def test_gradient_actions_limit_what_the_return_trains():
    """The toy's reward depends on action 0 only: with the gradient passing through the rotor actions (4, 5) alone
    the return gives the actor no gradient at all; through action 0 it does. Bad indices fail by name."""
    torch.manual_seed(0)
    cfg = ShacConfig(horizon=4, actor_hidden=(8,), critic_hidden=(8,), action_bound_weight=0.0)
    norms = {}
    for actions in ((4, 5), (0,)):
        env = PointMass()
        learner = ShacLearner(replace(cfg, gradient_actions=actions), env.observation_size, 6, env.torch_device, None)
        env.reset()
        norms[actions] = learner.iteration(env)["grad/norm_before_clip"]
    assert norms[(4, 5)] == 0.0 and norms[(0,)] > 1e-3, norms
    for bad in ((), (6,)):
        with pytest.raises(ValueError, match="gradient_actions"):
            ShacConfig(gradient_actions=bad)


class _ExportedPolicy(nn.Module):
    """export_jit's layout: an observation normaliser, then the MLP."""

    def __init__(self):
        super().__init__()
        self.obs_normalizer = nn.Identity()
        self.mlp = nn.Sequential(nn.Linear(3, 8), nn.ELU(), nn.Linear(8, 6))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.obs_normalizer(obs))


def test_refinement_starts_untrained_actions_at_their_neutral(tmp_path):
    """Refining a policy whose run held actions 2..5 at their neutral (wheels-only refined as hybrid): those
    outputs start at 0 in the actor and in the anchor it is pulled towards; the others keep their values."""
    torch.manual_seed(0)
    policy = torch.jit.script(_ExportedPolicy())
    path = tmp_path / "policy.pt"
    policy.save(str(path))
    obs = torch.randn(16, 3)
    original = policy(obs).detach()
    assert original[:, 2:].abs().min() > 0.0  # the check below would hold trivially otherwise
    learner = ShacLearner(ShacConfig(), 3, 6, torch.device("cpu"), init=path, neutral_actions=(2, 3, 4, 5))
    for net in (learner.actor, learner.anchor):
        out = net(obs).detach()
        assert torch.equal(out[:, 2:], torch.zeros(16, 4))
        torch.testing.assert_close(out[:, :2], original[:, :2])
    with pytest.raises(ValueError, match="neutral_actions is for refinement"):
        ShacLearner(ShacConfig(), 3, 6, torch.device("cpu"), init=None, neutral_actions=(2,))
    with pytest.raises(ValueError, match="has 6 outputs"):
        ShacLearner(ShacConfig(), 3, 6, torch.device("cpu"), init=path, neutral_actions=(6,))
    with pytest.raises(ValueError, match="init_neutral_actions is for refinement"):
        ShacTrainConfig(init_neutral_actions=(2,))
    with pytest.raises(ValueError, match=r"init_neutral_actions \[7\]"):
        ShacTrainConfig(init=path, init_neutral_actions=(7,))


def test_gain_refinement_trains_twelve_gains_only(tmp_path):
    """refine_parameters="gains": the policy frozen, its outputs times one gain per action and phase (row 0 with
    a wheel on the ground, row 1 airborne: all contact flags below 0.5). On the toy, whose reward depends on
    action 0 alone, an iteration moves only the action-0 gains; the export reproduces the wrapped policy."""
    from dbee.learning.gains import ContactGains

    torch.manual_seed(0)
    policy = torch.jit.script(_ExportedPolicy())
    path = tmp_path / "policy.pt"
    policy.save(str(path))
    wrapped = ContactGains(torch.jit.load(str(path)), 6, (0, 1))  # the toy's x as the "contact flag"
    with torch.no_grad():
        wrapped.gains.copy_(torch.tensor([[2.0] * 6, [0.5] * 6]))
    obs = torch.tensor([[0.2, 0.8, 1.0], [0.8, 0.2, 1.0]])  # airborne (0.2 < 0.5), then in contact
    expected = policy(obs) * torch.tensor([[0.5], [2.0]])
    torch.testing.assert_close(wrapped(obs), expected)

    cfg = ShacConfig(horizon=4, critic_hidden=(8,), refine_parameters="gains", action_bound_weight=0.0,
                     critic_warmup=0, actor_learning_rate=1e-2)  # fmt: skip
    env = PointMass()
    learner = ShacLearner(cfg, env.observation_size, 6, env.torch_device, init=path, contact=(0, 1))
    frozen = [p.detach().clone() for p in learner.actor.policy.parameters()]
    assert len(learner.actor_params) == 2  # the gains and log_std
    env.reset()
    row = learner.iteration(env)
    gains = learner.actor.gains.detach()
    assert gains[:, 0].sub(1.0).abs().max() > 1e-4  # action 0 drives the toy: its gains moved
    assert torch.equal(gains[:, 1:], torch.ones(2, 5))  # the others have no gradient
    assert all(torch.equal(a, b) for a, b in zip(frozen, learner.actor.policy.parameters(), strict=True))
    assert row["gains/airborne_0"] == pytest.approx(float(gains[1, 0]), abs=1e-5)
    learner.export(tmp_path / "refined.pt")
    torch.testing.assert_close(torch.jit.load(str(tmp_path / "refined.pt"))(obs), learner.actor(obs).detach())
    with pytest.raises(ValueError, match="for refinement"):
        ShacLearner(cfg, 3, 6, torch.device("cpu"), init=None)
    with pytest.raises(ValueError, match="refine_parameters"):
        ShacConfig(refine_parameters="layers")
    # paired_gains: left and right share a gain, so the toy's action-0 gradient moves action 1's gain too
    paired = ShacLearner(replace(cfg, refine_parameters="paired_gains"), 3, 6, env.torch_device, path, contact=(0, 1))
    assert paired.actor.gains.shape == (2, 3)
    env.reset()
    row = paired.iteration(env)
    assert row["gains/airborne_0"] == row["gains/airborne_1"] != 1.0 and row["gains/airborne_2"] == 1.0


def test_gain_bounds_project_the_gains(tmp_path):
    """gain_bounds: after each step the gains are clamped into the box. A learning rate of 10 moves the toy's
    action-0 gains far past it in one step (Adam's first step is lr * sign(gradient)); the bounded run ends on the
    box's edge, the unbounded one outside it. Bounds that exclude the start (1) or bound a full-policy
    refinement are refused."""
    torch.manual_seed(0)
    path = tmp_path / "policy.pt"
    torch.jit.script(_ExportedPolicy()).save(str(path))
    cfg = ShacConfig(horizon=4, critic_hidden=(8,), refine_parameters="gains", action_bound_weight=0.0,
                     critic_warmup=0, actor_learning_rate=10.0)  # fmt: skip
    env = PointMass()
    moved = {}
    for bounds in (None, (0.5, 2.0)):
        torch.manual_seed(1)
        learner = ShacLearner(replace(cfg, gain_bounds=bounds), 3, 6, env.torch_device, path, contact=(0, 1))
        env.reset()
        learner.iteration(env)
        moved[bounds] = learner.actor.gains.detach()[:, 0]
    assert bool(((moved[None] < 0.5) | (moved[None] > 2.0)).any())  # the step leaves the box unbounded
    assert bool(((moved[(0.5, 2.0)] == 0.5) | (moved[(0.5, 2.0)] == 2.0)).any())  # and ends on its edge bounded
    assert bool(((moved[(0.5, 2.0)] >= 0.5) & (moved[(0.5, 2.0)] <= 2.0)).all())
    for bad in ((1.2, 2.0), (0.5, 0.9), (math.nan, 2.0)):
        with pytest.raises(ValueError, match="gain_bounds"):
            ShacConfig(refine_parameters="gains", gain_bounds=bad)
    with pytest.raises(ValueError, match="gain_bounds"):
        ShacConfig(gain_bounds=(0.5, 2.0))
