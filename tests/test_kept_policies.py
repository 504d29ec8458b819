"""The trained policies kept in docs/policies/ (docs/results.md cites them) still load and act on today's
observation layout: a change to the layout or to the loader that breaks them fails here, not in a user's run.
Each one's _config.json names the robot it was trained on (all of them: the 0.38 kg 5-inch robot, the shipped
asset before ec2c975), and each acts on that robot's task."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from dbee.tasks.stair import StairTask, StairTaskConfig

from dbee.asset import load_robot_params, open_stage
from dbee.evaluation import load_controller
from dbee.observation import ObservationLayout
from dbee.sim import FIVE_INCH_ASSET

REPO = Path(__file__).resolve().parents[1]
KEPT = sorted((REPO / "docs" / "policies").glob("*/*.pt"))
ROBOTS = {"doublebee_5in": FIVE_INCH_ASSET}  # the robot a _config.json names -> its asset


def kept_config(path: Path) -> dict:
    return json.loads(path.with_name(path.stem + "_config.json").read_text())


def test_policies_are_kept():
    assert KEPT, "docs/policies/ holds no policy; docs/results.md cites some"


@pytest.mark.parametrize("path", KEPT, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_kept_policy_acts_on_its_layout(path: Path):
    config = kept_config(path)["config"]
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


@pytest.mark.parametrize("path", KEPT, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_kept_policy_names_the_robot_it_was_trained_on(path: Path):
    record = kept_config(path)
    assert record.get("robot") in ROBOTS, f"{path.name}: _config.json names no known robot ('robot')"
    asset = REPO / record["robot_asset"]
    assert asset.resolve() == ROBOTS[record["robot"]].resolve()
    # The 5-inch robot: 0.38 kg, the mass every kept policy saw (before randomisation).
    assert load_robot_params(open_stage(asset)).total_mass == pytest.approx(0.38, rel=1e-6)


@pytest.fixture(scope="module")
def five_inch_task(tmp_path_factory):
    """A two-world single-stair task on the 5-inch robot with the kept policies' observation (scan6x6, saturated)."""
    cfg = StairTaskConfig(
        world_count=2, device="cpu", terrain="single_stair", micro_geometry=False, randomization=0.0,
        episode_length_s=1.0, observation="scan6x6", saturate_observation=True, asset=FIVE_INCH_ASSET,
        terrain_dir=tmp_path_factory.mktemp("terrain"),
    )  # fmt: skip
    return StairTask(cfg)


@pytest.mark.parametrize("path", KEPT, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_kept_policy_runs_on_its_robot(path: Path, five_inch_task):
    record = kept_config(path)
    assert ROBOTS[record["robot"]] == FIVE_INCH_ASSET
    task_config = record["config"]["task"].get("task", record["config"]["task"])
    assert (task_config["observation"], task_config["saturate_observation"]) == ("scan6x6", True)
    controller = load_controller(path, five_inch_task.layout, "cpu")
    observation, _ = five_inch_task.reset()
    with torch.no_grad():
        for _ in range(3):  # a few control steps of the robot it was trained on
            action = controller(observation)
            assert action.shape == (2, 6) and torch.isfinite(action).all()
            observation, *_ = five_inch_task.step(action)
    assert torch.isfinite(observation).all()
