"""The trained policies kept in docs/policies/ (docs/results.md and the notebook cite them) still load and act on
today's observation layout: a change to the layout or to the loader that breaks them fails here, not in a user's run.
Each one's _config.json names the robot it was trained on (the 0.38 kg 5-inch robot, the shipped asset before
ec2c975, or since 2026-12-25 the paper's 3.2182 kg robot), and each acts on that robot's task."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from dbee.tasks.stair import StairTask, StairTaskConfig

from dbee.asset import load_robot_params, open_stage
from dbee.evaluation import load_torchscript_policy
from dbee.observation import ObservationLayout
from dbee.sim import DEFAULT_ASSET, FIVE_INCH_ASSET

REPO = Path(__file__).resolve().parents[1]
KEPT = sorted((REPO / "docs" / "policies").glob("*/*.pt"))
ROBOTS = {"doublebee_5in": FIVE_INCH_ASSET, "doublebee": DEFAULT_ASSET}  # a _config.json's robot -> its asset
MASSES = {"doublebee_5in": 0.38, "doublebee": 3.2182}  # [kg] each robot's mass before randomisation


def kept_config(path: Path) -> dict:
    return json.loads(path.with_name(path.stem + "_config.json").read_text())


def test_policies_are_kept():
    assert KEPT, "docs/policies/ holds no policy; docs/results.md cites some"


@pytest.mark.parametrize("path", KEPT, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_kept_policy_acts_on_its_layout(path: Path):
    config = kept_config(path)["config"]
    task = config["task"].get("task", config["task"])  # refine configs nest the MuJoCo task config
    layout = ObservationLayout(task["observation"], task["saturate_observation"])
    controller = load_torchscript_policy(path, layout, "cpu")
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
    assert load_robot_params(open_stage(asset)).total_mass == pytest.approx(MASSES[record["robot"]], rel=1e-4)


@pytest.fixture(scope="module")
def robot_tasks(tmp_path_factory):
    """Two-world single-stair tasks, one per robot, built on first use, with the kept policies' observation
    (scan6x6, saturated)."""
    tasks = {}

    def get(robot: str) -> StairTask:
        if robot not in tasks:
            cfg = StairTaskConfig(
                world_count=2, device="cpu", terrain="single_stair", micro_geometry=False, randomization=0.0,
                episode_length_s=1.0, observation="scan6x6", saturate_observation=True, asset=ROBOTS[robot],
                terrain_dir=tmp_path_factory.mktemp("terrain"),
            )  # fmt: skip
            tasks[robot] = StairTask(cfg)
        return tasks[robot]

    return get


@pytest.mark.parametrize("path", KEPT, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_kept_policy_runs_on_its_robot(path: Path, robot_tasks):
    record = kept_config(path)
    task = robot_tasks(record["robot"])
    task_config = record["config"]["task"].get("task", record["config"]["task"])
    assert (task_config["observation"], task_config["saturate_observation"]) == ("scan6x6", True)
    controller = load_torchscript_policy(path, task.layout, "cpu")
    observation, _ = task.reset()
    with torch.no_grad():
        for _ in range(3):  # a few control steps of the robot it was trained on
            action = controller(observation)
            assert action.shape == (2, 6) and torch.isfinite(action).all()
            observation, *_ = task.step(action)
    assert torch.isfinite(observation).all()
