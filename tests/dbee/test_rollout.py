"""dbee.rollout's statistics on hand-made recordings (no simulator)."""

import numpy as np
import pytest

from dbee.rollout import Rollout


def make(speed: np.ndarray, contact: np.ndarray, active: np.ndarray) -> Rollout:
    steps, worlds = active.shape
    zeros = np.zeros((steps, worlds))
    return Rollout(time=np.arange(steps) * 0.02, forward_velocity=zeros, vertical_velocity=zeros, pitch=zeros,
                   thrust=zeros, tilt=np.zeros((steps, worlds, 2)), rotor_power=zeros, wheel_power=zeros,
                   height=zeros, wheel_speed=speed, wheel_contact=contact,
                   goal_distance=zeros, weight=3.73, active=active, end_reason=["running"] * worlds)  # fmt: skip


def test_wheel_speed_statistics_split_by_contact_and_skip_finished_steps():
    # 2 steps x 1 world x 2 wheels; the second step is after the episode ended and must not count
    speed = np.array([[[-700.0, 100.0]], [[9999.0, 9999.0]]])
    contact = np.array([[[False, True]], [[False, False]]])
    active = np.array([[True], [False]])
    stats = make(speed, contact, active).wheel_speed_statistics(500.0)
    assert stats["limit_rad_s"] == 500.0
    assert stats["all"]["wheel_steps"] == 2 and stats["all"]["fraction_above_limit"] == pytest.approx(0.5)
    assert stats["all"]["quantiles_rad_s"][-1] == 700.0 and stats["all"]["quantiles_rad_s"][0] == 400.0
    assert stats["off_ground"] == {"wheel_steps": 1, "quantiles_rad_s": [700.0] * 4, "fraction_above_limit": 1.0}
    assert stats["in_contact"] == {"wheel_steps": 1, "quantiles_rad_s": [100.0] * 4, "fraction_above_limit": 0.0}
