"""dbee.kernels.drives: wheel PI loop and servo position loop on hand-built two-body configurations.

Each world w owns bodies 3w (parent, the base) and 3w+1, 3w+2 (children for joints k = 0, 1). The joint
axis is the parent's y axis, as in the simulator.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import assert_adjoints_match, quat_axis_angle, quat_matrix, quat_mul
from dbee.kernels.drives import servo_step, wheel_step

AXIS = np.array([0.0, 1.0, 0.0])
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def build_bodies(parent_q, child_angles, parent_omega, rel_rates, off_axis=None):
    """body_q, body_qd (n_worlds*3, 7/6) and the world-frame joint axis per world.

    Child k of world w is the parent rotated by child_angles[w][k] about the parent's y axis, spinning at
    rel_rates[w][k] about that axis relative to the parent (plus an optional off-axis rate that the
    measurement must ignore).
    """
    n = len(parent_q)
    body_q = np.zeros((3 * n, 7))
    body_qd = np.zeros((3 * n, 6))
    axes = []
    for w in range(n):
        qp = np.asarray(parent_q[w], np.float64)
        axis_w = quat_matrix(qp) @ AXIS
        axes.append(axis_w)
        body_q[3 * w] = [0.1 * w, 0.0, 0.03, *qp]
        body_qd[3 * w, 3:] = parent_omega[w]
        for k in range(2):
            qc = quat_mul(qp, quat_axis_angle(AXIS, child_angles[w][k]))
            body_q[3 * w + 1 + k] = [0.1 * w, 0.085 * (1 - 2 * k), 0.03, *qc]
            omega = np.asarray(parent_omega[w], np.float64) + rel_rates[w][k] * axis_w
            if off_axis is not None:
                omega = omega + np.asarray(off_axis[w][k])
            body_qd[3 * w + 1 + k, 3:] = omega
    return body_q, body_qd, np.array(axes)


def farr(a, device, dtype=float, grad=False):
    return wp.array(np.asarray(a, np.float32), dtype=dtype, device=device, requires_grad=grad)


def iarr(a, device):
    return wp.array(np.asarray(a, np.int32), dtype=int, device=device)


# ------------------------------------------------------------------------------------------------------
# wheel_step

KP, KI, LIMIT, DT = 4.0e-3, 4.0e-2, 0.15, 1.0e-3
RATE = np.array([1.0e3, 5.0])  # joint 0: slew never binds (1 N*m per step); joint 1: 5 mN*m per step


def wheel_inputs(device, command, integral, torque_prev, body_q, body_qd, grad=False):
    n = command.shape[0]
    inputs = [
        farr(command, device, grad=grad),
        farr(body_q, device, wp.transform, grad=grad),
        farr(body_qd, device, wp.spatial_vector, grad=grad),
        iarr(3 * np.arange(n), device),
        iarr([[3 * w + 1, 3 * w + 2] for w in range(n)], device),
        farr(integral, device, grad=grad),
        farr(torque_prev, device, grad=grad),
        farr([KP, KP], device, grad=grad),
        farr([KI, KI], device, grad=grad),
        farr([LIMIT, LIMIT], device),
        farr(RATE, device),
        wp.vec3(*AXIS),
        2,
        DT,
    ]
    outputs = [
        farr(np.zeros((n, 2)), device, grad=grad),
        farr(np.zeros((n, 2)), device, grad=grad),
        farr(np.zeros((n, 2)), device, grad=grad),
        farr(np.zeros((3 * n, 6)), device, wp.spatial_vector, grad=grad),
    ]
    return inputs, outputs


def test_wheel_pi_closed_form(device):
    # w0 k0: unsaturated PI step.            w0 k1: saturated, error pushing outward -> no integration.
    # w1 k0: saturated by a wound-up integral while the error pulls back -> integrates (unwinds).
    # w1 k1: torque slew limit binds.        w2: parent rotated 90 deg about z and spinning, off-axis
    #                                          child rates that the encoder must not see.
    parent_q = [IDENTITY, IDENTITY, quat_axis_angle([0, 0, 1], np.pi / 2)]
    angles = [[0.3, -1.2], [2.0, 0.0], [0.5, 0.1]]
    parent_omega = [[0, 0, 0], [0, 0, 0], [0.5, -2.0, 1.0]]
    rates = [[15.0, 0.0], [21.0, 0.0], [7.0, -4.0]]
    off_axis = [[[0, 0, 0]] * 2, [[0, 0, 0]] * 2, [[0, 0, 3.0], [0.0, 0.0, -1.0]]]
    body_q, body_qd, axes = build_bodies(parent_q, angles, parent_omega, rates, off_axis)
    command = np.zeros((3, 6))
    command[:, 2:4] = [[20.0, 100.0], [20.0, 25.0], [10.0, -6.0]]
    integral = np.array([[0.1, 0.0], [5.0, 0.0], [0.2, -0.3]])
    torque_prev = np.array([[0.0, 0.15], [0.15, 0.0], [0.0, 0.0]])
    inputs, outputs = wheel_inputs(device, command, integral, torque_prev, body_q, body_qd)
    wp.launch(wheel_step, dim=(3, 2), inputs=inputs, outputs=outputs, device=device)
    integral_out, torque, speed, body_f = (o.numpy().astype(np.float64) for o in outputs)
    body_f = body_f.reshape(-1, 6)

    # Encoder speed: the child's rate relative to the parent about the (rotated) joint axis. float32
    # rotations of rates up to 21 rad/s: 1e-5 relative.
    np.testing.assert_allclose(speed, rates, rtol=1e-5, atol=1e-5)

    error = command[:, 2:4] - np.array(rates)
    candidate = KP * error + KI * (integral + error * DT)
    integrate = (np.abs(candidate) < LIMIT) | (candidate * error < 0)
    assert integrate.tolist() == [[True, False], [True, True], [True, True]]  # the cases are as named
    i_exp = np.where(integrate, integral + error * DT, integral)
    demand = np.clip(KP * error + KI * i_exp, -LIMIT, LIMIT)
    step = RATE * DT
    t_exp = np.clip(demand, torque_prev - step, torque_prev + step)
    np.testing.assert_allclose(integral_out, i_exp, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(torque, t_exp, rtol=1e-5, atol=1e-8)

    # The named cases, stated directly.
    assert integral_out[0, 1] == np.float32(integral[0, 1])  # anti-windup: no growth while saturated
    assert torque[0, 1] == pytest.approx(LIMIT, rel=1e-6)  # saturation at the torque limit
    assert integral_out[1, 0] < integral[1, 0]  # unwinding is allowed while saturated
    assert torque[1, 1] == pytest.approx(RATE[1] * DT, rel=1e-5)  # slew limit: 5 N*m/s * 1 ms

    # Equal and opposite couple about the world-frame joint axis; no forces.
    np.testing.assert_allclose(body_f[:, :3], 0.0, atol=0)
    for w in range(3):
        for k in range(2):
            np.testing.assert_allclose(body_f[3 * w + 1 + k, 3:], axes[w] * torque[w, k], atol=1e-7)
        np.testing.assert_allclose(body_f[3 * w, 3:], -axes[w] * torque[w].sum(), atol=1e-7)


def test_wheel_antiwindup_over_many_steps(device):
    # A wheel held still (no body motion) with an unreachable reference: the torque ramps at the slew
    # limit to the saturation limit, and the integral stops growing as soon as the PI output saturates.
    body_q, body_qd, _ = build_bodies([IDENTITY], [[0.0, 0.0]], [[0, 0, 0]], [[0.0, 0.0]])
    command = np.zeros((1, 6))
    command[0, 2:4] = [50.0, 50.0]
    integral, torque = np.zeros((1, 2)), np.zeros((1, 2))
    history = []
    for _ in range(60):
        inputs, outputs = wheel_inputs(device, command, integral, torque, body_q, body_qd)
        wp.launch(wheel_step, dim=(1, 2), inputs=inputs, outputs=outputs, device=device)
        integral, torque = outputs[0].numpy().astype(np.float64), outputs[1].numpy().astype(np.float64)
        history.append((integral.copy(), torque.copy()))
    integrals = np.array([h[0][0] for h in history])  # (steps, joint)
    torques = np.array([h[1][0] for h in history])
    # kp * 50 = 0.2 > 0.15 N*m: saturated from the first step, so the integral never moves off zero.
    np.testing.assert_array_equal(integrals, 0.0)
    # Joint 0 (fast slew) saturates immediately; joint 1 ramps 5 mN*m per step and holds at the limit.
    np.testing.assert_allclose(torques[:, 0], LIMIT, rtol=1e-6)
    ramp = np.minimum(RATE[1] * DT * np.arange(1, 61), LIMIT)
    np.testing.assert_allclose(torques[:, 1], ramp, rtol=1e-4, atol=1e-7)


def test_wheel_gradients(device):
    # Unsaturated, slew not binding (joint 0's rate limit is large; joint 1 is given the same by a small
    # error): every output is smooth in every input there.
    body_q, body_qd, _ = build_bodies(
        [quat_axis_angle([0, 0, 1], 0.3)], [[0.4, -0.2]], [[0.2, 0.1, -0.3]], [[12.0, 18.0]]
    )
    command = np.zeros((1, 6))
    command[0, 2:4] = [14.0, 18.5]
    inputs, outputs = wheel_inputs(
        device, command, np.array([[0.5, 0.3]]), np.array([[0.02, 0.014]]), body_q, body_qd, grad=True
    )
    steps = {"command": 1e-2, "body_q": 1e-3, "body_qd": 1e-2, "integral_in": 1e-3, "kp": 1e-4, "ki": 1e-4}
    outs = ("integral_out", "torque_out", "wheel_speed", "body_f")
    assert_adjoints_match(wheel_step, (1, 2), inputs, outputs, steps, outs, device, atol=1e-3)


# ------------------------------------------------------------------------------------------------------
# servo_step

S_KP, S_KD, S_LIMIT, S_DELAY, S_DT = 0.5, 5.0e-3, 0.18, 0.01, 5.0e-4
LOWER, UPPER = -np.radians(100.0), np.radians(100.0)


def servo_inputs(device, command, previous, setpoint, speed_limit, body_q, body_qd, since, grad=False):
    n = command.shape[0]
    inputs = [
        farr(command, device, grad=grad),
        farr(previous, device, grad=grad),
        farr(body_q, device, wp.transform, grad=grad),
        farr(body_qd, device, wp.spatial_vector, grad=grad),
        iarr(3 * np.arange(n), device),
        iarr([[3 * w + 1, 3 * w + 2] for w in range(n)], device),
        farr(setpoint, device, grad=grad),
        farr([S_KP, S_KP], device, grad=grad),
        farr([S_KD, S_KD], device, grad=grad),
        farr([S_LIMIT, S_LIMIT], device),
        farr(speed_limit, device),
        farr([S_DELAY, S_DELAY], device),
        farr([LOWER, LOWER], device),
        farr([UPPER, UPPER], device),
        wp.vec3(*AXIS),
        4,
        since,
        S_DT,
    ]
    outputs = [
        farr(np.zeros((n, 2)), device, grad=grad),
        farr(np.zeros((n, 2)), device, grad=grad),
        farr(np.zeros((3 * n, 6)), device, wp.spatial_vector, grad=grad),
    ]
    return inputs, outputs


def servo_expected(command, previous, setpoint, speed_limit, angles, rates, since):
    ref = command[:, 4:6] if since >= S_DELAY else previous[:, 4:6]
    ref = np.clip(ref, LOWER, UPPER)
    step = speed_limit * S_DT
    sp = setpoint + np.clip(ref - setpoint, -step, step)
    torque = np.clip(S_KP * (sp - angles) - S_KD * rates, -S_LIMIT, S_LIMIT)
    return sp, torque


def test_servo_closed_form(device):
    # w0 k0: far from the reference -> setpoint slews by speed_limit*dt; unsaturated PD torque.
    # w0 k1: within one step of the reference -> setpoint lands on it.
    # w1 k0: a per-world speed limit (2 rad/s).   w1 k1: reference beyond the 100 deg limit (clamped),
    #                                              PD torque saturated.
    # w2: parent rotated and spinning; tilt near +-2.5 rad (inside (-pi, pi]).
    parent_q = [IDENTITY, IDENTITY, quat_axis_angle([1, 1, 0], 0.8)]
    angles = np.array([[0.3, 0.79], [-0.2, -0.5], [2.5, -2.5]])
    rates = np.array([[1.0, 0.0], [-3.0, 0.5], [0.7, -0.4]])
    body_q, body_qd, axes = build_bodies(parent_q, angles, [[0, 0, 0], [0, 0, 0], [1.0, -0.5, 2.0]], rates)
    command = np.zeros((3, 6))
    command[:, 4:6] = [[0.8, 0.8], [0.5, 3.0], [2.4, -2.4]]
    previous = np.zeros((3, 6))
    previous[:, 4:6] = [[-0.5, -0.5], [-0.5, -0.5], [0.0, 0.0]]
    setpoint = np.array([[0.0, 0.799], [0.0, UPPER - 1e-3], [2.45, -2.45]])
    speed_limit = np.array([[10.5, 10.5], [2.0, 10.5], [10.5, 10.5]])
    since = 0.012  # past the 10 ms delay: the current reference applies
    inputs, outputs = servo_inputs(device, command, previous, setpoint, speed_limit, body_q, body_qd, since)
    wp.launch(servo_step, dim=(3, 2), inputs=inputs, outputs=outputs, device=device)
    sp, tilt, body_f = (o.numpy().astype(np.float64) for o in outputs)
    body_f = body_f.reshape(-1, 6)

    # Measured tilt is the child's angle about the parent's y axis; float32 atan2 of rotated
    # quaternions: 2e-6 rad.
    np.testing.assert_allclose(tilt, angles, atol=2e-6)
    sp_exp, t_exp = servo_expected(command, previous, setpoint, speed_limit, angles, rates, since)
    np.testing.assert_allclose(sp, sp_exp, rtol=1e-6, atol=1e-7)
    assert sp[0, 0] == pytest.approx(10.5 * S_DT, rel=1e-6)  # slew-limited step
    assert sp[0, 1] == pytest.approx(0.8, rel=1e-7)  # lands on the reference
    assert sp[1, 0] == pytest.approx(2.0 * S_DT, rel=1e-6)  # per-world speed limit
    assert sp[1, 1] == pytest.approx(UPPER, rel=1e-7)  # reference clamped to the joint limit
    assert t_exp[1, 1] == S_LIMIT  # that case saturates

    # Torque from the angle error and rate: compare the applied couple (the kernel does not output it).
    for w in range(3):
        for k in range(2):
            np.testing.assert_allclose(body_f[3 * w + 1 + k, 3:], axes[w] * t_exp[w, k], atol=2e-6)
        np.testing.assert_allclose(body_f[3 * w, 3:], -axes[w] * t_exp[w].sum(), atol=4e-6)
    np.testing.assert_allclose(body_f[:, :3], 0.0, atol=0)


def test_servo_delay(device):
    # Before the delay has passed the previous reference drives the setpoint, after it the current one.
    body_q, body_qd, _ = build_bodies([IDENTITY], [[0.0, 0.0]], [[0, 0, 0]], [[0.0, 0.0]])
    command, previous = np.zeros((1, 6)), np.zeros((1, 6))
    command[0, 4:6] = [0.8, -0.8]
    previous[0, 4:6] = [-0.3, 0.3]
    setpoint, limit = np.zeros((1, 2)), np.full((1, 2), 10.5)
    results = {}
    for since in (0.004, 0.012):
        inputs, outputs = servo_inputs(device, command, previous, setpoint, limit, body_q, body_qd, since)
        wp.launch(servo_step, dim=(1, 2), inputs=inputs, outputs=outputs, device=device)
        results[since] = outputs[0].numpy()
    step = 10.5 * S_DT
    np.testing.assert_allclose(results[0.004], [[-step, step]], rtol=1e-6)  # toward the previous refs
    np.testing.assert_allclose(results[0.012], [[step, -step]], rtol=1e-6)  # toward the current refs


def test_servo_setpoint_slew_over_many_steps(device):
    # Fed back step after step, the setpoint moves at most speed_limit*dt per physics step and reaches the
    # reference after ceil(ref / (speed_limit*dt)) steps, then stays on it.
    body_q, body_qd, _ = build_bodies([IDENTITY], [[0.0, 0.0]], [[0, 0, 0]], [[0.0, 0.0]])
    command = np.zeros((1, 6))
    command[0, 4:6] = [0.8, -0.8]
    limit = np.array([[10.5, 4.0]])
    setpoint = np.zeros((1, 2))
    history = [setpoint.copy()]
    n_steps = 420  # 0.21 s: the slower joint needs 0.8 / 4 = 0.2 s
    for _ in range(n_steps):
        inputs, outputs = servo_inputs(device, command, command, setpoint, limit, body_q, body_qd, 0.012)
        wp.launch(servo_step, dim=(1, 2), inputs=inputs, outputs=outputs, device=device)
        setpoint = outputs[0].numpy().astype(np.float64)
        history.append(setpoint.copy())
    history = np.array(history)[:, 0, :]
    increments = np.abs(np.diff(history, axis=0))
    # float32 accumulation of 1e-3 rad steps: allow 1e-6 rad of rounding per step.
    assert np.all(increments <= limit[0] * S_DT + 1e-6)
    for k, ref in enumerate((0.8, -0.8)):
        n_reach = int(np.ceil(abs(ref) / (limit[0, k] * S_DT)))
        # Before: still slewing at the limit; from n_reach on: on the reference.
        assert abs(history[n_reach - 2, k]) < abs(ref) - 0.5 * limit[0, k] * S_DT
        np.testing.assert_allclose(history[n_reach + 1 :, k], ref, atol=2e-6)


def test_servo_tilt_is_sign_invariant(device):
    # q and -q are the same orientation; the measured tilt must not depend on which one the solver holds.
    # Regression: joint_angle once returned 2*atan2(v.axis, w) for either sign, reading the -q form of a
    # 0.3 rad rotation as 0.3 - 2*pi, outside the documented (-pi, pi].
    body_q, body_qd, _ = build_bodies([IDENTITY], [[0.3, -0.3]], [[0, 0, 0]], [[0.0, 0.0]])
    body_q[1, 3:] *= -1.0
    command = np.zeros((1, 6))
    inputs, outputs = servo_inputs(
        device, command, command, np.zeros((1, 2)), np.full((1, 2), 10.5), body_q, body_qd, 0.012
    )
    wp.launch(servo_step, dim=(1, 2), inputs=inputs, outputs=outputs, device=device)
    np.testing.assert_allclose(outputs[1].numpy(), [[0.3, -0.3]], atol=2e-6)


def test_servo_gradients(device):
    # Unsaturated PD torque, setpoint slewing (far from its reference): smooth in every input.
    body_q, body_qd, _ = build_bodies(
        [quat_axis_angle([1, 0, 1], 0.2)], [[0.3, -0.4]], [[0.1, 0.2, 0.3]], [[1.0, -0.5]]
    )
    command = np.zeros((1, 6))
    command[0, 4:6] = [0.8, -0.9]
    inputs, outputs = servo_inputs(
        device, command, command, np.array([[0.25, -0.3]]), np.full((1, 2), 10.5), body_q, body_qd, 0.012, True
    )
    steps = {"body_q": 1e-3, "body_qd": 1e-2, "setpoint_in": 1e-3, "kp": 1e-3, "kd": 1e-4, "command": 1e-3}
    outs = ("setpoint_out", "tilt", "body_f")
    assert_adjoints_match(servo_step, (1, 2), inputs, outputs, steps, outs, device, atol=1e-3)
