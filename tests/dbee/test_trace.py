"""dbee.trace's statistics on hand-made recordings (no simulator)."""

import numpy as np
import pytest

from dbee.trace import Trace


def make(speed: np.ndarray, contact: np.ndarray, active: np.ndarray) -> Trace:
    steps, worlds = active.shape
    zeros = np.zeros((steps, worlds))
    return Trace(time=np.arange(steps) * 0.02, forward_velocity=zeros, vertical_velocity=zeros, pitch=zeros,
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


def test_slowest_episodes_describe_the_longest_first_episodes():
    """World 1 runs all 4 steps (0.08 s), airborne in the last 2 of them at 0.5 m, 0.3-0.4 m from the goal;
    world 0 ends after 1 step, world 2 never starts (no row)."""
    active = np.array([[True, True, False], [False, True, False], [False, True, False], [False, True, False]])
    contact = np.ones((4, 3, 2), bool)
    contact[2:, 1] = False
    r = make(np.zeros((4, 3, 2)), contact, active)
    r.height, r.goal_distance = np.zeros((4, 3)), np.zeros((4, 3))  # make() shares one zeros array
    r.height[:, 1] = [0.1, 0.1, 0.5, 0.5]
    r.goal_distance[:, 1] = [1.0, 0.6, 0.4, 0.3]
    r.tilt[2:, 1] = np.radians([[10.0, -10.0], [10.0, -10.0]])
    r.end_reason[1] = "timeout"
    slow = r.slowest_episodes(count=5, last_s=0.04)
    assert [e["world"] for e in slow] == [1, 0]
    first = slow[0]
    assert first["duration_s"] == pytest.approx(0.08) and first["end_reason"] == "timeout"
    assert first["airborne_fraction"] == pytest.approx(0.5) and first["height_m_last_s"] == pytest.approx(0.5)
    assert first["goal_distance_m_last_s"] == [0.3, 0.4] and first["final_goal_distance_m"] == pytest.approx(0.3)
    assert first["tilt_deg_std_last_s"] == pytest.approx(10.0)


def test_rate_statistics_skip_finished_steps():
    """World 0 rolls at 1 rad/s and yaws at -2 rad/s over its 3 active steps, its servos turn 0.02 rad per 0.02 s
    step (1 rad/s); the 4th step, after the episode ended, spins at 99 rad/s and must not count."""
    active = np.array([[True], [True], [True], [False]])
    r = make(np.zeros((4, 1, 2)), np.ones((4, 1, 2), bool), active)
    r.body_rate = np.zeros((4, 1, 3))
    r.body_rate[:3, 0] = [1.0, 0.0, -2.0]
    r.body_rate[3, 0] = 99.0
    r.tilt = np.zeros((4, 1, 2))
    r.tilt[:, 0] = np.array([[0.0, 0.02, 0.04, 5.0]]).T
    stats = r.rate_statistics()
    assert stats["roll_rate_abs"] == [1.0] * 4 and stats["pitch_rate_abs"] == [0.0] * 4
    assert stats["yaw_rate_abs"] == [2.0] * 4 and stats["tilt_rate_abs"] == [1.0] * 4
