"""scripts/main.py end to end at a tiny size: the kept H100 policy of the paper's robot and the decoupled baseline
on the single stair and one pyramid level, the rendered clip, the warm start from the kept policy, its evaluation
and the report (before vs after)."""

from __future__ import annotations

from pathlib import Path

from script_module import load_script

REPO = Path(__file__).resolve().parents[2]

main = load_script("scripts/main.py")


def test_main_job_tiny(tmp_path):
    args = main.Args(worlds=4, iterations=2, critic_warmup=1, eval_worlds=2, eval_episodes=2,
                     eval_episode_length=0.3, clip_steps=4, out=tmp_path)  # fmt: skip
    assert main.KEPT_POLICY.is_file(), "the kept policy the main job evaluates is gone from docs/policies"
    assert main.main(args) == 0
    report = (tmp_path / "report.md").read_text()
    for label in ("kept H100 policy (before)", "warm start, CPU (after)", "decoupled"):
        assert f"| {label} | single stair (10 cm) |" in report
        assert f"| {label} | pyramid level 1 |" in report
    assert "before" in report and "after" in report and "Measured before vs after" in report
    for key in ("kept", "warm", "decoupled"):
        for terrain in ("single_stair", "pyramid"):
            assert (tmp_path / f"eval_{key}_{terrain}" / "summary.json").is_file()
    import json

    pyramid = json.loads((tmp_path / "eval_kept_pyramid" / "summary.json").read_text())
    assert {r["level"] for r in pyramid["episode_records"]} == {1}, "the pyramid row is not on level 1 alone"
    assert (tmp_path / "training.png").is_file()
    assert (tmp_path / "clip.gif").stat().st_size > 0
