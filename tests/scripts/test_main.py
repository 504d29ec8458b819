"""scripts/main.py end to end at a tiny size: training, the three evaluations (this run's policy, the kept H100
policy of the paper's robot, the decoupled baseline) and the report."""

from __future__ import annotations

from pathlib import Path

from script_module import load_script

REPO = Path(__file__).resolve().parents[2]

main = load_script("scripts/main.py")


def test_main_job_tiny(tmp_path):
    args = main.Args(worlds=4, iterations=1, eval_worlds=2, eval_episodes=2, eval_episode_length=0.3, out=tmp_path)
    assert main.KEPT_POLICY.is_file(), "the kept policy the main job evaluates is gone from docs/policies"
    assert main.main(args) == 0
    report = (tmp_path / "report.md").read_text()
    for label in ("policy (this run)", "kept H100 policy", "decoupled"):
        assert f"| {label} |" in report
    for key in ("policy", "kept", "decoupled"):
        assert (tmp_path / f"eval_{key}" / "summary.json").is_file()
    assert (tmp_path / "training.png").is_file()
