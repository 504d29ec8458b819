"""plot_rollout.py's behaviour report on a scripted single-stair approach (the decoupled baseline, CPU)."""

from __future__ import annotations

import json

from script_module import load_script

plot_rollout = load_script("scripts/plot_rollout.py")


def test_the_report_times_the_riser_events(tmp_path):
    """The decoupled baseline drives at the 10 cm stair 1 m ahead: the scan sees the riser (half its height ahead
    of the base) before the wheels meet it, and the report carries the sequence's numbers per episode and over
    them."""
    out = tmp_path / "rollout"
    args = plot_rollout.parse(["decoupled", "--terrain", "single_stair", "--worlds", "1", "--max-steps", "180",
                               "--out", str(out)])  # fmt: skip
    assert plot_rollout.main(args) == 0
    report = json.loads((out / "rollout.json").read_text())
    (episode,) = report["behaviour_episodes"]
    assert 0 < episode["detection_step"] < episode["contact_step"] < 180
    # 0.25 m (the scan's reach) less the wheel's 6.8 cm riser reach, at the baseline's 0.3-0.4 m/s: about 0.5 s.
    assert 0.3 < (episode["contact_step"] - episode["detection_step"]) * 0.02 < 1.0
    summary = report["behaviour"]
    assert (summary["episodes"], summary["detected"], summary["met_riser"]) == (1, 1, 1)
    assert summary["thrust_over_weight_fraction_mean"] == 0.0  # the decoupled hold throttle stays below weight
    assert summary["config"]["rise_fraction"] == 0.5
