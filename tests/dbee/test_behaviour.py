"""dbee.behaviour on a synthetic traversal whose events are worked out by hand (no simulator)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbee.behaviour import BehaviourConfig, episode_behaviour, summarize_behaviour
from dbee.sensors import HeightScanConfig

DT = 0.02  # [s]
T = 60  # [control steps]
H = 0.10  # [m] riser
WEIGHT = 3.2182 * 9.81  # [N]


def traversal(worlds: int = 3) -> dict:
    """The base drives at 1 cm per step from x = 0.505 m towards a 10 cm riser at x = 1 m, 0.15 m above the
    floor. The scan's front row (0.25 m ahead) first sees the riser at step 25 (0.505 + 0.25 + 0.25 > 1); the left
    wheel's riser ray sees it from step 45 (the right one's is off the tile, NaN). Pitch 0 until step 30, then
    0.01 rad/step back; v_x 0.5 m/s, from step 30 +0.02 m/s per step; the servos ramp 0.1 rad/step over steps
    44-48 to 0.5 rad; thrust 10 N, 20 N over steps 47-54 and 40 N at steps 50-51."""
    offsets = HeightScanConfig().offsets().astype(np.float64)
    k = np.arange(T)
    x = 0.505 + 0.01 * k
    terrain = np.where(x[:, None] + offsets[None, :, 0] > 1.0, H, 0.0)  # (T, R)
    scan = np.repeat((0.15 - terrain)[:, None, :], worlds, axis=1)
    pitch = np.where(k >= 30, -0.01 * (k - 30), 0.0)
    speed = np.where(k >= 30, 0.5 + 0.02 * (k - 30), 0.5)
    servo = np.clip(0.1 * (k - 43), 0.0, 0.5)
    thrust = np.full(T, 10.0)
    thrust[47:55] = 20.0
    thrust[50:52] = 40.0

    def columns(a):
        return np.repeat(a[:, None], worlds, axis=1)

    wheel_rise = np.zeros((T, worlds, 2))
    wheel_rise[45:, :, 0] = H
    wheel_rise[:, :, 1] = np.nan
    return dict(scan=scan, offsets=offsets, wheel_rise=wheel_rise, pitch=columns(pitch),
                forward_velocity=columns(speed), tilt=np.repeat(columns(servo)[..., None], 2, axis=2),
                thrust=columns(thrust),
                active=np.ones((T, worlds), bool), step_height=np.full(worlds, H), weight=WEIGHT,
                control_dt=DT)  # fmt: skip


def test_the_events_of_a_hand_made_traversal():
    data = traversal()
    data["step_height"][1] = 0.0  # world 1: no riser on its terrain, so no events
    data["active"][30:, 2] = False  # world 2: its episode ends at step 30, after detection, before contact
    first, flat, short = episode_behaviour(**data)
    assert (first.detection_step, first.contact_step) == (25, 45)
    # Baseline pitch over steps 15-24 is 0; -0.01 (k - 30) < -5 deg = -0.0873 rad first at k = 39.
    assert first.lean_onset_step == 39 and first.lean_lead_s == pytest.approx(14 * DT)
    assert first.speed_gain_mps == pytest.approx(0.8 - 0.5)  # v_x at step 45 minus the baseline's 0.5 m/s
    # Tilt over steps 45-49: (0.2 + 0.3 + 0.4 + 0.5 + 0.5) / 5 = 0.38; over 40-44: 0.1 / 5 = 0.02.
    assert first.tilt_change_rad == pytest.approx(0.36)
    # Burst threshold 10 N + 0.1 m g = 13.16 N: steps 47-54 exceed it, starting 2 steps after contact: 8 steps.
    assert first.post_contact_thrust_s == pytest.approx(8 * DT)
    assert first.thrust_over_weight_fraction == pytest.approx(2 / T)  # the two 40 N steps exceed 31.6 N
    assert (flat.detection_step, flat.contact_step, flat.lean_onset_step) == (-1, -1, -1)
    assert math.isnan(flat.lean_lead_s) and math.isnan(flat.post_contact_thrust_s)
    assert flat.thrust_over_weight_fraction == pytest.approx(2 / T)
    assert (short.detection_step, short.contact_step, short.lean_onset_step) == (25, -1, -1)
    assert short.thrust_over_weight_fraction == 0.0  # its 30 steps all at 10 N

    summary = summarize_behaviour([first, flat, short], DT, BehaviourConfig())
    assert (summary["episodes"], summary["detected"], summary["met_riser"]) == (3, 2, 1)
    assert summary["leaned_back_by_contact"] == 1 and summary["post_contact_burst"] == 1
    assert summary["detection_step_quartiles"] == [25.0, 25.0, 25.0]
    assert summary["lean_lead_s_quartiles"] == pytest.approx([0.28] * 3)
    assert summary["tilt_change_deg_quartiles"] == pytest.approx([math.degrees(0.36)] * 3)
    assert summary["thrust_over_weight_fraction_mean"] == pytest.approx((2 / T + 2 / T + 0.0) / 3)


def test_a_burst_outside_the_search_window_is_not_post_contact():
    data = traversal(1)
    thrust = np.full((T, 1), 10.0)
    thrust[56:59] = 20.0  # starts 11 steps (0.22 s) after contact: beyond the 0.2 s search
    data["thrust"] = thrust
    (one,) = episode_behaviour(**data)
    assert one.post_contact_thrust_s == 0.0
    (wide,) = episode_behaviour(**data, config=BehaviourConfig(burst_search_s=0.3))
    assert wide.post_contact_thrust_s == pytest.approx(3 * DT)


def test_bad_input_names_the_field():
    data = traversal(2)
    data["tilt"] = data["tilt"][:, :, 0]
    with pytest.raises(ValueError, match=r"behaviour: tilt has shape \(60, 2\), expected \(60, 2, 2\)"):
        episode_behaviour(**data)
    with pytest.raises(ValueError, match="BehaviourConfig.lean_threshold = -1"):
        BehaviourConfig(lean_threshold=-1.0)
