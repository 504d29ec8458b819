"""Compile, in a second process, the CPU Warp modules that the suite reaches late (tests/conftest.py starts it).

On an empty kernel cache compiling dominates the suite, and one pytest process compiles on one core of two.
The suite starts with the MuJoCo-Warp task (deploy, sysid); meanwhile this process compiles what later
modules need: SemiImplicit with its backward pass on the ground plane (test_differentiable, test_gradients),
Featherstone (test_sim), and the differentiable stair task's terrain contacts and graphs (tests/tasks).
Warp builds each module in a folder of its own process and renames it into the cache, so both processes
may compile the same module at once: the loser's work is wasted, never wrong. On a warm cache this
process only loads what is there (about 10 s of one core).

    python tests/warm_kernels.py   # what conftest runs; DBEE_WARM_KERNELS=0 turns it off
"""

from __future__ import annotations

import os
import time

import warp as wp

if os.environ.get("DBEE_WARP_CACHE"):  # the same cache as the suite (tests/conftest.py)
    wp.config.kernel_cache_dir = os.environ["DBEE_WARP_CACHE"]
wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING  # module loads are logged at LOG_INFO

import numpy as np  # noqa: E402
import torch  # noqa: E402
from dbee.tasks.differentiable import DifferentiableStairTask, DifferentiableTaskConfig  # noqa: E402
from dbee.tasks.stair import StairTaskConfig  # noqa: E402

from dbee.sim import SimConfig, Simulator  # noqa: E402


def gradient_simulator() -> None:
    """One taped control step of the gradient configuration on the ground plane, and its backward pass."""
    sim = Simulator(SimConfig.for_gradients(world_count=1, device="cpu"))
    sim.reset()
    command = wp.array(np.zeros((1, 6), np.float32), dtype=float, device="cpu", requires_grad=True)
    tape = wp.Tape()
    with tape:
        states = sim.rollout([command])
    tape.backward(grads={states[-1].physics.body_q: wp.ones_like(states[-1].physics.body_q)})


def featherstone() -> None:
    """A control step of the Featherstone configuration the physics tests also run (tests/conftest.py)."""
    sim = Simulator(SimConfig(world_count=4, device="cpu", solver="featherstone", physics_dt=5.0e-4))
    sim.reset()
    sim.step()


def differentiable_task() -> None:
    """Two control steps of the differentiable stair task with a gradient, as tests/tasks builds it."""
    cfg = DifferentiableTaskConfig(
        task=StairTaskConfig(terrain="single_stair", world_count=2, device="cpu", micro_geometry=False),
        spawn_jitter=0.0, yaw_jitter=0.0, episode_length_s=0.06,
    )  # fmt: skip
    task = DifferentiableStairTask(cfg)
    for _ in range(2):  # the second pass records and replays the step's graphs
        task.reset()
        task.cut()
        action = torch.full((2, 6), 0.3, requires_grad=True)
        _, reward, _ = task.step(action)
        reward.sum().backward()


def main() -> None:
    for warm in (gradient_simulator, featherstone, differentiable_task):
        start = time.perf_counter()
        warm()
        print(f"warm_kernels: {warm.__name__} {time.perf_counter() - start:.1f} s", flush=True)


if __name__ == "__main__":
    main()
