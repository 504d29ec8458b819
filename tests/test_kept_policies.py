"""The trained policies kept in docs/policies/ (docs/results.md cites them) still load and act on today's
observation layout: a change to the layout or to the loader that breaks them fails here, not in a user's run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from dbee.evaluation import load_controller
from dbee.observation import ObservationLayout

KEPT = sorted((Path(__file__).resolve().parents[1] / "docs" / "policies").glob("*/*.pt"))


def test_policies_are_kept():
    assert KEPT, "docs/policies/ holds no policy; docs/results.md cites some"


@pytest.mark.parametrize("path", KEPT, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_kept_policy_acts_on_its_layout(path: Path):
    config = json.loads(path.with_name(path.stem + "_config.json").read_text())["config"]
    task = config["task"].get("task", config["task"])  # refine configs nest the MuJoCo task config
    layout = ObservationLayout(task["observation"], task["saturate_observation"])
    controller = load_controller(path, layout, "cpu")
    generator = torch.Generator().manual_seed(0)
    observation = torch.randn(8, layout.size, generator=generator)
    with torch.no_grad():
        action = controller(observation)
    assert action.shape == (8, 6)
    assert torch.isfinite(action).all()
    assert action.std(dim=0).max() > 1e-3, "the policy ignores its observation (a constant output)"
