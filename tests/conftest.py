"""Shared fixtures: Warp set-up, the device parametrisation, the measured-data folder and the one shared simulator.

Newton's kernels dominate the suite's run time when the Warp kernel cache is cold (a solver's first
collide + step compiles for ~20 s on two cores), so the physics tests share one session-scoped simulator
per device and forward configuration, and reset it between tests: the default SimConfig (the forward
solver of docs/design.md's decision, MuJoCo-Warp at 1 ms) and Featherstone at 5e-4 s, which stays
available. The gradient tests build one small SemiImplicit simulator.

A session of 100 tests or more starts ``tests/warm_kernels.py`` beside it, to compile on the second core what
the suite reaches late; the modules that need none of that run first (``NO_MUJOCO_MODULES``). Set
``DBEE_WARP_CACHE`` to a folder to use it as Warp's kernel cache (e.g. ``DBEE_WARP_CACHE=$(mktemp -d)`` for a
cold-cache run); ``DBEE_DATA`` points at the measured data (default ``../shared/data``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import warp as wp

# Before anything initialises Warp: the cache folder is read once, at wp.init().
if os.environ.get("DBEE_WARP_CACHE"):
    wp.config.kernel_cache_dir = os.environ["DBEE_WARP_CACHE"]
wp.config.log_level = wp.LOG_WARNING  # warp 1.19 reports module loads at LOG_INFO; keep test output clean

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dbee.calibration import DATA_ENV, data_dir  # noqa: E402
from dbee.sim import SimConfig, Simulator  # noqa: E402
from dbee.viewing.screenshot import stop_process  # noqa: E402  (also for the warm-up process below)

DEVICES = ["cpu"] + (["cuda"] if wp.is_cuda_available() else [])

# A second process compiles the CPU kernels that the suite reaches late (tests/warm_kernels.py), for sessions
# of at least this many tests; DBEE_WARM_KERNELS=0 turns it off. With an empty kernel cache on 2 cores the
# whole suite took 647 s without it and 428 s with it and NO_MUJOCO_MODULES first (2026-12-21, one machine,
# docs/notebook/2026-12-24.md "Test suite"); nothing in the suite depends on it.
WARM_KERNELS_MIN_TESTS = 100
_warm_kernels: subprocess.Popen | None = None


def pytest_collection_finish(session) -> None:
    global _warm_kernels
    if len(session.items) < WARM_KERNELS_MIN_TESTS or os.environ.get("DBEE_WARM_KERNELS", "1") == "0":
        return
    log = Path(tempfile.gettempdir()) / f"dbee-warm-kernels-{os.getpid()}.log"
    script = Path(__file__).with_name("warm_kernels.py")
    with log.open("w") as sink:  # a file: a pipe nobody reads would stall it
        _warm_kernels = subprocess.Popen([sys.executable, str(script)], stdout=sink, stderr=subprocess.STDOUT)
    _warm_kernels.log = log


# Test modules that build no MuJoCo-Warp model, run first (in collection order, the rest after them in theirs):
# with an empty kernel cache they keep this process busy compiling and running its own kernels, SemiImplicit
# and the differentiable task for about three minutes, while tests/warm_kernels.py compiles the MuJoCo-Warp
# task that most later modules build. Paths relative to tests/; a folder names every module under it.
NO_MUJOCO_MODULES = (
    "kernels/",
    "dbee/test_differentiable.py",
    "dbee/test_gradients.py",
    "tasks/test_differentiable_task.py",
    "dbee/test_shac.py",
    "dbee/test_capture.py",
    "dbee/test_runlog.py",
    "dbee/test_actuation.py",
    "dbee/test_calibration.py",
    "dbee/test_manoeuvre.py",
    "dbee/test_crossing.py",
    "dbee/sysid/test_identify.py",
    "dbee/sysid/test_logs.py",
)


@pytest.hookimpl(trylast=True)  # after pytest's own grouping by parametrised session fixtures
def pytest_collection_modifyitems(session, config, items) -> None:
    tests = Path(__file__).parent

    def early(item) -> bool:
        relative = Path(item.path).relative_to(tests).as_posix() if tests in Path(item.path).parents else ""
        return any(relative == name or (name.endswith("/") and relative.startswith(name)) for name in NO_MUJOCO_MODULES)

    items[:] = [item for item in items if early(item)] + [item for item in items if not early(item)]


def pytest_sessionfinish(session, exitstatus) -> None:
    if _warm_kernels is None:
        return
    if _warm_kernels.poll() is None:  # still compiling: the suite no longer needs it
        stop_process(_warm_kernels)
    elif _warm_kernels.returncode != 0:  # the suite passes without it, but a cold run would be slower: say so
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.ensure_newline()
            reporter.write_line(f"tests/warm_kernels.py exited {_warm_kernels.returncode}; see {_warm_kernels.log}")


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


# Forward configurations the physics tests run on: the default, and Featherstone at the dt that
# docs/design.md measured for it (at the default 1 ms its explicit friction chatters) unless it is the default.
FORWARD_CONFIGS = {"default": {}}
if SimConfig().solver != "featherstone":
    FORWARD_CONFIGS["featherstone"] = {"solver": "featherstone", "physics_dt": 5.0e-4}


@pytest.fixture(scope="session", params=list(FORWARD_CONFIGS))
def sim(request, device):
    """One simulator with WORLD_COUNT worlds per forward configuration, shared by the physics tests.

    Tests must call ``sim.reset(...)`` (and set their command) before stepping.
    """
    return Simulator(SimConfig(world_count=WORLD_COUNT, device=device, **FORWARD_CONFIGS[request.param]))


@pytest.fixture(scope="session", params=list(FORWARD_CONFIGS))
def five_inch_sim(request, device):
    """As :func:`sim`, on the 0.38 kg 5-inch robot (assets/doublebee_5in): its CoM lies below the axle, so it rests
    on its wheels unpowered. Mechanism tests of wheels on the ground use it: the paper's robot is an inverted
    pendulum (CoM 0.14 m above the axle) that topples without a controller."""
    from dbee.sim import FIVE_INCH_ASSET

    config = SimConfig(asset=FIVE_INCH_ASSET, world_count=WORLD_COUNT, device=device, **FORWARD_CONFIGS[request.param])
    return Simulator(config)


# MuJoCo-Warp's CUDA kernels accumulate contact terms with atomics, whose order changes from run to run: two
# identical CUDA runs differed by up to 1.3e-7 in body poses within 10 control steps (H100, 2026-12-15); on the
# CPU they agree to the last bit. Reproducibility checks allow this much on CUDA and nothing on the CPU.
CUDA_REPRODUCIBILITY_ATOL = 1.0e-5


def assert_reproduced(actual, desired, device: str) -> None:
    """Bit-identical on the CPU; within :data:`CUDA_REPRODUCIBILITY_ATOL` on CUDA (atomics' summation order)."""
    atol = 0.0 if str(device).startswith("cpu") else CUDA_REPRODUCIBILITY_ATOL
    np.testing.assert_allclose(np.asarray(actual), np.asarray(desired), rtol=0.0, atol=atol)


def assert_adjoints_match(kernel, dim, inputs, outputs, steps: dict, outs, device, atol: float = 1e-3) -> None:
    """``warp.autograd.gradcheck`` of ``kernel`` one input at a time, each with its own FD step ``steps[name]``.

    Central differences in float32: ``atol`` covers output rounding / eps, ``rtol`` 1e-2 the O(eps^2) term.
    """
    import warp.autograd

    for name, eps in steps.items():
        ok = warp.autograd.gradcheck(
            kernel,
            dim=dim,
            inputs=inputs,
            outputs=outputs,
            eps=eps,
            atol=atol,
            rtol=1e-2,
            input_output_mask=[(name, o) for o in outs],
            raise_exception=False,
            show_summary=False,
            device=device,
        )
        assert ok, f"{kernel.key} adjoint disagrees with finite differences for input {name}"


# Quaternion helpers in the Warp/Newton convention (x, y, z, w), shared by the kernel tests.


def quat_axis_angle(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def quat_mul(a, b) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
