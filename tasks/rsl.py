"""rsl-rl-lib's ``VecEnv`` interface over :class:`dbee.tasks.stair.StairTask` (rsl-rl-lib 5.x).

rsl-rl keeps references to the observations it is handed (PPO stores the acting observation and copies
it into its rollout storage after the next step), so each step hands out fresh tensors, not the task's
views that the next step overwrites.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from dbee.tasks.stair import StairTask, StairTaskConfig
from tensordict import TensorDict

from dbee.learning.ppo import TrainConfig, train

try:  # subclass the library's interface where installed, so isinstance checks hold
    from rsl_rl.env import VecEnv as _Base
except ImportError:  # pragma: no cover - rsl-rl-lib is a dependency; keep the adapter importable without it
    _Base = object


class RslVecEnv(_Base):
    """The task as rsl-rl's ``VecEnv``: observation group ``policy`` (and ``critic``, the same values)."""

    def __init__(self, task: StairTask):
        self.task = task
        self.num_envs = task.world_count
        self.num_actions = 6
        self.max_episode_length = task.max_episode_steps
        # With the ordinal ("cuda:1"): under torchrun each rank's task sits on its own GPU, which a bare "cuda"
        # (torch's current device) would not name.
        self.device = f"cuda:{task.device.ordinal}" if task.device.is_cuda else "cpu"
        self.cfg = task.cfg.to_dict()
        self._obs = task.obs_t.clone()

    def curriculum_state(self) -> dict:
        """The task's curriculum state (:meth:`StairTask.curriculum_state`), saved with a checkpoint."""
        return self.task.curriculum_state()

    def load_curriculum_state(self, state: dict) -> None:
        """Restore it on resume; the worlds start new episodes on their restored levels."""
        self.task.load_curriculum_state(state)
        self._obs.copy_(self.task.obs_t)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Control steps into the current episode, shape (num_envs,); writable (random initial lengths)."""
        return self.task.episode_step_t

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.task.episode_step_t.copy_(value.to(self.task.episode_step_t.dtype))

    def _group(self, obs: torch.Tensor) -> TensorDict:
        return TensorDict({"policy": obs, "critic": obs}, batch_size=[self.num_envs])

    def get_observations(self) -> TensorDict:
        return self._group(self._obs)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        obs, reward, terminated, truncated, info = self.task.step(actions)
        self._obs = obs.clone()
        extras = {"time_outs": truncated.clone()}
        if "log" in info:
            extras["log"] = info["log"]
        return self._group(self._obs), reward.clone(), (terminated | truncated).to(torch.long), extras


def train_stair(task: StairTaskConfig, cfg: TrainConfig, progress: bool = True) -> dict:
    """PPO (:func:`dbee.learning.ppo.train`) on the stair task ``task``, seeded with the run's seed."""
    task = replace(task, seed=cfg.seed)
    return train(cfg, lambda seed: RslVecEnv(StairTask(replace(task, seed=seed))), task.to_dict(), progress)
