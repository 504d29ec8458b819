"""The decoupled baseline controller: the pitch sign it reads, the inverse action mapping, the PID output
on the rotors, state resets, and in the task: holding pitch on flat ground and climbing a 1 cm step."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import quat_axis_angle, quat_matrix
from dbee.kernels.reward import GOAL
from dbee.tasks.stair import StairTask, StairTaskConfig

from dbee.actuation import ActionMapping, pwm_for_rotor_speed, rotor_speed_for_pwm
from dbee.baseline import (
    DECOUPLE_1,
    DECOUPLE_2,
    CommandToAction,
    DecoupledConfig,
    DecoupledController,
    load_default_robot,
    pitch_from_gravity,
)
from dbee.observation import NO_SENSING_NOISE, ObservationLayout
from dbee.sim import SimConfig, Simulator, read_base

PITCH_TOLERANCE_DEG = 2.0  # [deg] settled band on flat ground
# [s] from rest: Decouple-1's reference ramps to -80 deg in 2 s and settles by ~3.4 s (measured)
SETTLE_LIMIT_S = 3.8
STAIR_DISTANCE = 1.8  # [m] flat run before the step: at 0.35 m/s the window after settling is ~0.6 s long
GOAL_DISTANCE = 2.2  # [m] on top of the step
STEP_HEIGHT = 0.01  # [m]
FLAT_UNTIL_X = 1.55  # [m] base x where the window ends: the wheel (5.8 cm radius) is still 19 cm from the edge


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def test_pitch_sign_from_the_simulator():
    """Nose-down (rotation about +y) gives g_x > 0 and a positive pitch; nose-up the opposite."""
    sim = Simulator(SimConfig(world_count=2, device="cpu"))
    angle = 0.2  # [rad]
    quats = np.stack([quat_axis_angle([0, 1, 0], angle), quat_axis_angle([0, 1, 0], -angle)])
    sim.reset(base_position=np.array([[0.0, 0.0, 0.3], [1.0, 0.0, 0.3]]), base_orientation=quats)
    q = read_base(sim).base_quaternion
    rotation = [quat_matrix(q[w]) for w in range(2)]
    # The observation kernel's projected gravity: quat_rotate_inv(q, (0, 0, -1)) = R^T (0, 0, -1).
    gravity = torch.tensor(np.stack([r.T @ [0.0, 0.0, -1.0] for r in rotation]), dtype=torch.float32)
    assert rotation[0][2, 0] < 0.0 and rotation[1][2, 0] > 0.0  # body x points down, then up: nose-down, nose-up
    assert gravity[0, 0] > 0.1 and gravity[1, 0] < -0.1
    torch.testing.assert_close(pitch_from_gravity(gravity), torch.tensor([angle, -angle]), atol=1e-5, rtol=0)


def test_inverse_mapping_round_trips_through_action_mapping(robot):
    generator = torch.Generator().manual_seed(1)
    n = 64
    pwm = 900.0 + 1200.0 * torch.rand(n, generator=generator)  # [µs] beyond the ESC range on both sides
    wheels = 1200.0 * torch.rand(n, 2, generator=generator) - 600.0  # [rad/s] beyond +-500
    tilt = 4.0 * torch.rand(n, generator=generator) - 2.0  # [rad] beyond +-pi/2
    inverse = CommandToAction(robot)
    action = inverse(pwm, wheels, tilt)
    assert action.shape == (n, 6) and torch.isfinite(action).all() and action.abs().max() <= 1.0
    np.testing.assert_allclose(inverse.rotor_speed(pwm).numpy(), rotor_speed_for_pwm(pwm.numpy(), robot), atol=1e-3)

    command = ActionMapping().command(action.numpy())
    expected_pwm = np.clip(pwm.numpy(), *robot.pwm_limits)
    np.testing.assert_allclose(pwm_for_rotor_speed(command[:, 0], robot), expected_pwm, atol=1e-3)
    np.testing.assert_allclose(pwm_for_rotor_speed(command[:, 1], robot), expected_pwm, atol=1e-3)
    assert (command[:, 0] >= 0.0).all() and (command[:, 1] <= 0.0).all()  # counter-rotation (SPEC §2)
    np.testing.assert_allclose(command[:, 2:4], np.clip(wheels.numpy(), -500, 500), atol=1e-3)
    np.testing.assert_allclose(command[:, 4], np.clip(tilt.numpy(), -math.pi / 2, math.pi / 2), atol=1e-5)
    np.testing.assert_allclose(command[:, 5], command[:, 4])


def observation(layout: ObservationLayout, pitch: torch.Tensor, rate: torch.Tensor, goal=(1.0, 0.0, 0.0)):
    """An observation (N, layout.size) of a base pitched by ``pitch`` [rad] turning at ``rate`` [rad/s]."""
    s = layout.slices()
    obs = torch.zeros(len(pitch), layout.size)
    obs[:, s["projected_gravity"]] = torch.stack((torch.sin(pitch), torch.zeros_like(pitch), -torch.cos(pitch)), 1)
    obs[:, s["base_angular_velocity"]][:, 1] = rate
    obs[:, s["goal_command"]] = torch.tensor(goal)
    return obs


@pytest.mark.parametrize("variant", ["scan6x6", "paper23"])
def test_rotor_pwm_is_hold_plus_pid_output(variant, robot):
    layout = ObservationLayout(variant)
    pitch = torch.deg2rad(torch.tensor([-10.0, -60.0, -75.0, -85.0]))  # the first saturates the throttle low
    rate = torch.tensor([0.5, -0.2, 0.0, 1.0])  # [rad/s]
    cfg = dataclasses.replace(DECOUPLE_1, reference_rate=0.0)  # the reference at theta_ref from the first call
    controller = DecoupledController(cfg, layout, world_count=4, robot=robot)
    action = controller(observation(layout, pitch, rate))
    assert action.shape == (4, 6) and torch.isfinite(action).all() and action.abs().max() <= 1.0

    error = cfg.theta_ref - pitch
    # First call after a reset: the integral holds one step of error (none where the throttle saturates in
    # the error's direction), the rate filter starts at the sample.
    integral = torch.tensor([0.0, 1.0, 1.0, 1.0]) * error * cfg.control_dt
    expected_pid = cfg.kp * error + cfg.ki * integral - cfg.kd * rate
    torch.testing.assert_close(controller.pid_output, expected_pid, atol=1e-3, rtol=1e-5)
    expected_pwm = (cfg.pwm_hold + expected_pid).clamp(cfg.pwm_min, cfg.pwm_max)
    torch.testing.assert_close(controller.pwm, expected_pwm)
    assert controller.pwm[0] == cfg.pwm_min and cfg.pwm_min < controller.pwm[1:].min() < cfg.pwm_max
    command = ActionMapping().command(action.numpy())
    for k in (0, 1):
        np.testing.assert_allclose(pwm_for_rotor_speed(command[:, k], robot), expected_pwm.numpy(), atol=1e-2)
    expected_tilt = cfg.delta_sigma - (pitch + cfg.tilt_lead * rate)
    np.testing.assert_allclose(command[:, 4], expected_tilt.numpy(), atol=1e-5)
    ramp = cfg.forward_acceleration * cfg.control_dt  # [rad/s] the wheel reference's first step
    np.testing.assert_allclose(command[:, 2:4], ramp, atol=1e-5)


def test_the_pitch_reference_ramps_from_upright():
    """DECOUPLE_1 leans back to -80 deg at reference_rate from the upright start, and again after a reset."""
    layout = ObservationLayout()
    controller = DecoupledController(DECOUPLE_1, layout, world_count=2)
    obs = observation(layout, torch.zeros(2), torch.zeros(2))
    step = DECOUPLE_1.reference_rate * DECOUPLE_1.control_dt
    for k in range(1, 4):
        controller(obs)
        torch.testing.assert_close(controller.reference, torch.full((2,), -k * step))
    controller.reset(torch.tensor([True, False]))
    controller(obs)
    torch.testing.assert_close(controller.reference, torch.tensor([-step, -4 * step]))
    for _ in range(200):  # 4 s: past the 2 s the ramp takes
        controller(obs)
    torch.testing.assert_close(controller.reference, torch.full((2,), DECOUPLE_1.theta_ref))


def test_proportional_only_and_turning():
    layout = ObservationLayout()
    cfg = DecoupledConfig(theta_ref=0.0, delta_sigma=0.0, ki=0.0, kd=0.0, integral_limit=0.0, tilt_lead=0.0)
    controller = DecoupledController(cfg, layout, world_count=3)
    pitch = torch.deg2rad(torch.tensor([-5.0, 0.0, 5.0]))
    goal = (0.0, 1.0, 1.0)  # goal to the left: turn left, no forward drive
    action = controller(observation(layout, pitch, torch.zeros(3), goal))
    torch.testing.assert_close(controller.pid_output, cfg.kp * (0.0 - pitch))
    wheels = action[:, :2] * ActionMapping().wheel_scale
    torch.testing.assert_close(wheels, torch.tensor([[-cfg.turn_gain, cfg.turn_gain]] * 3))
    behind = controller(observation(layout, pitch, torch.zeros(3), (-1.0, 0.0, 0.0)))  # sin(alpha) = 0
    assert (behind[:, 1] > behind[:, 0]).all()  # still turns, at the full rate


def test_reset_clears_only_masked_worlds():
    layout = ObservationLayout()
    controller = DecoupledController(DECOUPLE_1, layout, world_count=2)
    obs = observation(layout, torch.deg2rad(torch.tensor([-10.0, -10.0])), torch.tensor([0.3, 0.3]))
    for _ in range(3):
        controller(obs)
    assert (controller.integral != 0).all() and (controller.forward > 0).all()
    controller.reset(torch.tensor([True, False]))
    assert controller.integral[0] == 0 and controller.forward[0] == 0 and controller.rate[0] == 0
    assert controller.integral[1] != 0 and controller.forward[1] > 0
    with pytest.raises(ValueError, match="expected \\(2, 58\\)"):
        controller(torch.zeros(2, 23))


def test_runtime_imports_no_simulator_or_task():
    code = (
        "import sys, dbee.baseline; "
        "bad = [m for m in sys.modules if m.startswith(('dbee.tasks', 'dbee.sim', 'newton', 'warp'))]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, f"dbee.baseline pulled in {result.stdout.strip()} {result.stderr[-400:]}"


@pytest.fixture(scope="module")
def climb(tmp_path_factory):
    """Both presets in one task from rest: world 0 DECOUPLE_1, world 1 DECOUPLE_2, to the first episode end."""
    cfg = StairTaskConfig(
        world_count=2, device="cpu", terrain="single_stair", stair_height=STEP_HEIGHT, stair_distance=STAIR_DISTANCE,
        goal_distance=GOAL_DISTANCE, micro_geometry=False, randomization=0.0, episode_length_s=8.0,
        terrain_dir=tmp_path_factory.mktemp("terrain"),
        # The control law judged on the pitch it reads: exact, or the gravity term's +-0.05 noise alone is +-3 deg
        # against the 3 deg tolerance. Under the task's default noise it is evaluated like any controller.
        sensing=NO_SENSING_NOISE,
    )  # fmt: skip
    task = StairTask(cfg)
    presets = (DECOUPLE_1, DECOUPLE_2)
    controllers = [DecoupledController(p, task.layout, world_count=2) for p in presets]
    rate_slice = task.layout.slices()["base_angular_velocity"]
    base = task.sim.index.base_body.numpy()
    obs, _ = task.reset()
    rows = {"pitch": [], "rate": [], "x": [], "z": [], "action": []}
    reason, end = [None, None], [None, None]  # end: the control step whose state is already the next episode's
    for step in range(task.max_episode_steps):
        actions = [c(obs) for c in controllers]
        action = torch.stack([actions[w][w] for w in range(2)])
        rows["pitch"].append([controllers[w].pitch[w].item() for w in range(2)])
        rows["rate"].append(obs[:, rate_slice][:, 1].tolist())
        rows["action"].append(action.numpy().copy())
        obs, _, terminated, truncated, _ = task.step(action)
        q = task.sim.state.physics.body_q.numpy()[base]
        rows["x"].append(q[:, 0].copy())
        rows["z"].append(q[:, 2].copy())
        done = (terminated | truncated).numpy()
        for w in np.flatnonzero(done):
            if reason[w] is None:
                reason[w], end[w] = int(task.last_reason.numpy()[w]), step
        if all(r is not None for r in reason):
            break
    out = {k: np.array(v) for k, v in rows.items()}
    out.update(reason=reason, end=[e if e is not None else len(out["x"]) for e in end], dt=task.control_dt,
               presets=presets)  # fmt: skip
    return out


@pytest.mark.parametrize("world", [0, 1], ids=["DECOUPLE_1", "DECOUPLE_2"])
def test_holds_pitch_on_flat_ground(climb, world):
    dt = climb["dt"]
    reference = math.degrees(climb["presets"][world].theta_ref)
    flat = int(np.argmax(climb["x"][:, world] > FLAT_UNTIL_X))  # control steps before the window ends
    assert flat * dt > SETTLE_LIMIT_S + 0.3, "the robot reached the step too early to measure the settled pitch"
    pitch = np.degrees(climb["pitch"][:flat, world])
    assert np.isfinite(pitch).all()
    outside = np.flatnonzero(np.abs(pitch - reference) > PITCH_TOLERANCE_DEG)
    settle = (outside[-1] + 1) * dt if len(outside) else 0.0
    settled = np.abs(pitch[int(SETTLE_LIMIT_S / dt) :] - reference)
    print(f"world {world}: settles within {PITCH_TOLERANCE_DEG} deg at {settle:.2f} s; after {SETTLE_LIMIT_S} s "
          f"max error {settled.max():.2f} deg, mean {settled.mean():.2f} deg")  # fmt: skip
    assert settle <= SETTLE_LIMIT_S
    # The pitch rate it damps with is the derivative of the pitch it reads.
    finite_difference = np.diff(climb["pitch"][:flat, world]) / dt
    assert np.corrcoef(finite_difference, climb["rate"][1:flat, world])[0, 1] > 0.9


@pytest.mark.parametrize("world", [0, 1], ids=["DECOUPLE_1", "DECOUPLE_2"])
def test_climbs_a_1cm_step(climb, world):
    end, dt = climb["end"][world], climb["dt"]
    actions = climb["action"][: end + 1, world]
    assert np.isfinite(actions).all() and np.abs(actions).max() <= 1.0
    on_flat = climb["z"][int(1.0 / dt), world]  # [m] base height at rest on its wheels, after the spawn drop
    rise = climb["z"][end - 1, world] - on_flat
    on_step = climb["x"][end - 1, world] > STAIR_DISTANCE + 0.05 and rise > 0.8 * STEP_HEIGHT
    print(f"world {world}: end reason {climb['reason'][world]}, base rose {rise * 1000:.1f} mm, "
          f"{end * dt:.2f} s")  # fmt: skip
    assert climb["reason"][world] == GOAL or on_step
