"""Action mapping (SPEC §2) on host and device, actuation modes, PWM channels; observation layouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp
from dbee.kernels.actuation import action_to_command

from dbee.actuation import (
    ACTUATION_MODES,
    ActionMapping,
    command_channels,
    newly_enabled_actions,
    pwm_for_rotor_speed,
    rotor_speed_for_pwm,
)
from dbee.asset import load_robot_params, open_stage
from dbee.observation import ObservationLayout
from dbee.sim import DEFAULT_ASSET


def test_action_mapping_matches_spec():
    action = np.array([0.2, -0.4, 0.5, -1.0, 0.6, 0.8])
    cmd = ActionMapping().command(action)
    # [w_p1, w_p2, wheel_L, wheel_R, tilt_L, tilt_R]; counter-rotation on the right rotor.
    np.testing.assert_allclose(cmd, [300.0, -400.0, 100.0, -200.0, math.pi / 4, -math.pi / 2])
    np.testing.assert_allclose(
        ActionMapping().command(np.full(6, 3.0)), [500, -500, 500, 500, math.pi / 2, math.pi / 2]
    )


@pytest.mark.parametrize("mode", ["hybrid", "wheels_only", "propellers_only"])
def test_device_kernel_equals_host_mapping(device, mode):
    mapping = ActionMapping(mode=mode)
    actions = np.random.default_rng(1).uniform(-1.5, 1.5, size=(64, 6)).astype(np.float32)
    a = wp.array(actions, dtype=float, device=device)
    out = wp.zeros((64, 6), dtype=float, device=device)
    wp.launch(
        action_to_command,
        dim=64,
        inputs=[a, mapping.wheel_scale, mapping.tilt_scale, mapping.rotor_scale, *mapping.enabled],
        outputs=[out],
        device=device,
    )
    np.testing.assert_allclose(out.numpy(), mapping.command(actions), rtol=1e-6, atol=1e-4)


def test_actuation_modes_hold_their_neutrals():
    action = np.ones(6)
    wheels = ActionMapping(mode="wheels_only").command(action)
    assert wheels[2:4].tolist() == [500.0, 500.0] and not wheels[[0, 1, 4, 5]].any()
    props = ActionMapping(mode="propellers_only").command(action)
    assert not props[2:4].any() and props[0] == 500.0 and props[4] == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="mode"):
        ActionMapping(mode="flying")
    with pytest.raises(ValueError, match="NaN"):
        ActionMapping().command([0, 0, np.nan, 0, 0, 0])


@pytest.mark.parametrize("source", ACTUATION_MODES)
def test_newly_enabled_actions_follow_the_mapping(source):
    """An action index is newly enabled exactly when the source mode's mapping ignores it and the new mode's
    does not: checked by mapping each unit action through both modes."""
    for mode in ACTUATION_MODES:
        moved = [
            i
            for i in range(6)
            if not ActionMapping(mode=source).command(np.eye(6)[i]).any()
            and ActionMapping(mode=mode).command(np.eye(6)[i]).any()
        ]
        assert list(newly_enabled_actions(source, mode)) == moved
    assert newly_enabled_actions("wheels_only", "hybrid") == (2, 3, 4, 5)


def test_pwm_channels():
    robot = load_robot_params(open_stage(DEFAULT_ASSET))
    assert pwm_for_rotor_speed(-250.0, robot) == pytest.approx(1500.0)  # |w|: direction is the motor's
    assert pwm_for_rotor_speed(900.0, robot) == pytest.approx(2000.0)  # clipped
    assert rotor_speed_for_pwm(1600.0, robot) == pytest.approx(300.0)
    channels = command_channels(np.array([250.0, -100.0, 5.0, 6.0, 0.1, 0.2]), robot)
    np.testing.assert_allclose(channels, [1500.0, 1200.0, 5.0, 6.0, 0.1, 0.2])


def test_observation_layouts():
    default, paper = ObservationLayout(), ObservationLayout("paper23")
    assert default.size == 58 and paper.size == 23  # SPEC §2: both layouts
    names = [t.name for t in default.terms]
    assert names[0] == "wheel_speed" and names[-1] == "previous_action"
    assert default.slices()["height_scan"] == slice(16, 52)
    assert paper.slices()["terrain_height_ahead"] == slice(16, 17)
    with pytest.raises(ValueError, match="58"):
        default.check(np.zeros(23))
    bad = np.zeros(58)
    bad[20] = np.nan
    with pytest.raises(ValueError, match="height_scan"):
        default.check(bad)
    assert [d["stop"] - d["start"] for d in paper.describe()] == [2, 3, 3, 3, 2, 3, 1, 6]
