"""A command-line script of this repository (scripts/, benchmarks/, experiments/, tools/) as a module, for tests
that call its ``main``: loaded from its file, without putting its folder on ``sys.path`` (a script is no library,
and nothing else may import it)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]


def load_script(relative: str) -> ModuleType:
    """The script at ``REPO/relative`` (e.g. ``"scripts/evaluate.py"``), loaded once per session; registered in
    ``sys.modules`` before it runs, as its frozen dataclasses look their module up."""
    path = REPO / relative
    name = "script_" + relative.removesuffix(".py").replace("/", "_")
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
