"""Shared fixtures: Warp set-up, the device parametrisation, the measured-data folder and the one shared simulator.

Newton's kernels dominate the suite's run time when the Warp kernel cache is cold (the first Featherstone
collide + step compiles for ~20 s on two cores), so physics tests share ONE session-scoped Featherstone
simulator per device and reset it between tests; the gradient tests build one small SemiImplicit simulator.

Set ``DBEE_WARP_CACHE`` to a folder to use it as Warp's kernel cache (e.g. ``DBEE_WARP_CACHE=$(mktemp -d)``
for a cold-cache run); ``DBEE_DATA`` points at the measured data (default ``../shared/data``).
"""

from __future__ import annotations

import os

import warp as wp

# Before anything initialises Warp: the cache folder is read once, at wp.init().
if os.environ.get("DBEE_WARP_CACHE"):
    wp.config.kernel_cache_dir = os.environ["DBEE_WARP_CACHE"]
wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING  # warp 1.19 reports module loads at LOG_INFO; keep test output clean

import pytest  # noqa: E402

from dbee.calibration import DATA_ENV, data_dir  # noqa: E402

DEVICES = ["cpu"] + (["cuda"] if wp.is_cuda_available() else [])
WORLD_COUNT = 4  # worlds of the shared simulator: enough to check that worlds do not interact


@pytest.fixture(scope="session", params=DEVICES)
def device(request) -> str:
    """Every device test runs on the CPU, and on CUDA as well where a GPU is present."""
    return request.param


@pytest.fixture(scope="session")
def bench_dir():
    """The thrust-stand exports, found through dbee.calibration.data_dir(); skips when absent."""
    path = data_dir() / "bench" / "strawson"
    if not path.is_dir() or not any(path.glob("*.csv")):
        pytest.skip(f"measured data not found at {path}; set {DATA_ENV}")
    return path


@pytest.fixture(scope="session")
def sim(device):
    """One Featherstone simulator (default SimConfig) with WORLD_COUNT worlds, shared by the physics tests.

    Tests must call ``sim.reset(...)`` (and set their command) before stepping.
    """
    from dbee.sim import SimConfig, Simulator

    return Simulator(SimConfig(world_count=WORLD_COUNT, device=device))
