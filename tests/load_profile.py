"""A pytest plugin that times every Warp module load and names the test that caused it (a compile map).

With an empty kernel cache a load is mostly compiling, so this shows which test pays for which module:

    C=$(mktemp -d); DBEE_WARP_CACHE=$C WARP_CACHE_PATH=$C PYTHONPATH=tests LOAD_PROFILE=loads.jsonl \\
        .venv/bin/python -m pytest -q -p no:cacheprovider -p load_profile

One JSON line per load over 0.05 s: wall time, test id ("collect" before the first test), module, seconds,
device. It wraps ``warp._src.context.Module.load`` (Warp has no public hook); the second process that
tests/conftest.py starts is not profiled.
"""

from __future__ import annotations

import json
import os
import time

import pytest
import warp._src.context as warp_context

MIN_SECONDS = 0.05  # loads from the cache take milliseconds; a compile takes tenths of a second and more
_current = {"test": "collect"}
_sink = open(os.environ.get("LOAD_PROFILE", "warp-loads.jsonl"), "a")  # noqa: SIM115 - open for the session
_load = warp_context.Module.load


def _timed_load(self, device, *args, **kwargs):
    start = time.perf_counter()
    loaded = _load(self, device, *args, **kwargs)
    seconds = time.perf_counter() - start
    if seconds > MIN_SECONDS:
        row = {"t": time.time(), "test": _current["test"], "module": self.name, "s": round(seconds, 2)}
        _sink.write(json.dumps({**row, "device": str(device)}) + "\n")
        _sink.flush()
    return loaded


warp_context.Module.load = _timed_load


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    yield
