"""Compile, in a second process, the CPU Warp modules that the suite needs after its first few minutes.

On an empty kernel cache compiling dominates the suite, and one pytest process compiles on one core of two.
tests/conftest.py starts this process and runs first the modules that build no MuJoCo-Warp model (the
kernels, the SemiImplicit gradient tests, the differentiable task, the learning and sysid maths); meanwhile
this process compiles, in the order the rest of the suite first needs them: the MuJoCo-Warp stair task
(106 s of the 225 s the suite spent compiling on 2026-12-21, all of it in tests/dbee/deploy/test_export.py's
set-up), Featherstone (30 s, tests/dbee/test_sim.py), and Newton's viewer and ray-cast modules (21 s,
tests/dbee/test_viewing.py). Warp builds each module in a folder of its own process and renames it into the
cache, so both processes may compile the same module at once: the loser's work is wasted, never wrong. On a
warm cache this process only loads what is there (a few seconds of one core).

    python tests/warm_kernels.py   # what conftest runs; DBEE_WARM_KERNELS=0 turns it off
"""

from __future__ import annotations

import importlib
import os
import time

import warp as wp

if os.environ.get("DBEE_WARP_CACHE"):  # the same cache as the suite (tests/conftest.py)
    wp.config.kernel_cache_dir = os.environ["DBEE_WARP_CACHE"]
wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING  # module loads are logged at LOG_INFO
from script_module import load_script  # noqa: E402

gpu_kernels = load_script("tools/gpu/gpu_kernels.py")  # the same workloads, for the GPU machine's CUDA kernels

# Newton modules that the viewing and terrain tests reach through Newton's viewers and mesh loading: whole
# modules, compiled without running them (their kernels take no per-model closures).
STATIC_MODULES = (
    "newton._src.viewer.kernels",
    "newton._src.geometry.raycast",
    "newton._src.viewer.viewer_viser_kernels",
    "newton._src.utils.mesh",
    "newton._src.geometry.inertia",
)


def static_modules() -> None:
    for name in STATIC_MODULES:
        wp.load_module(importlib.import_module(name), device="cpu")


WARM_UPS = (  # name, call: in the order the later test modules first need them
    # as tests/dbee/deploy/test_export.py's training builds it
    ("stair_task", lambda: gpu_kernels.stair_task("flat", world_count=4, micro_geometry=False)),
    ("featherstone", lambda: gpu_kernels.featherstone(world_count=4)),  # the shared simulator's worlds
    ("static_modules", static_modules),
)


def main() -> None:
    for name, warm in WARM_UPS:
        start = time.perf_counter()
        warm()
        print(f"warm_kernels: {name} {time.perf_counter() - start:.1f} s", flush=True)


if __name__ == "__main__":
    main()
