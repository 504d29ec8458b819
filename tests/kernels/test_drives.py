"""dbee.kernels.drives: wheel PI loop and servo position loop on hand-built two-body configurations.

Each world w owns bodies 3w (parent, the base) and 3w+1, 3w+2 (children for joints k = 0, 1). The joint
axis is the parent's y axis, as in the simulator.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import assert_adjoints_match, quat_axis_angle, quat_matrix, quat_mul
from dbee.kernels.drives import joint_couple, joint_rate, servo_step, wheel_step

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
# Wheel effects (off in the declared model): the shipped asset's 3 cm wheels, g, and the simulator's deadband
# (dbee.sim.ROLLING_DEADBAND_SPEED 1 mm/s over r) and contact margin.
RADIUS, G, MARGIN = 0.03, 9.81, 2.0e-3  # [m], [m/s^2], [m]
DEADBAND = 1.0e-3 / RADIUS  # [rad/s]
MASSES = {"base": 0.26, "wheel": 0.015, "arm": 0.045}  # [kg] the asset's bodies: 0.38 kg in all
GROUND_NONE, GROUND_PLANE, GROUND_MESH = 0, 1, 2


def with_arms(body_q, body_qd, arm_tilts):
    """Append two arm bodies per world (index 3n + 2w + k) to a build_bodies layout: at the origin, turned by
    arm_tilts[w][k] [rad] about y (their +z is the thrust axis); returns body_q, body_qd, arm_body, body_mass."""
    n = len(body_q) // 3
    arms_q = np.zeros((2 * n, 7))
    for w in range(n):
        for k in range(2):
            arms_q[2 * w + k, 3:] = quat_axis_angle(AXIS, arm_tilts[w][k])
    mass = np.tile([MASSES["base"], MASSES["wheel"], MASSES["wheel"]], n)
    mass = np.concatenate([mass, np.full(2 * n, MASSES["arm"])])
    arm_body = [[3 * n + 2 * w, 3 * n + 2 * w + 1] for w in range(n)]
    return np.concatenate([body_q, arms_q]), np.concatenate([body_qd, np.zeros((2 * n, 6))]), arm_body, mass


def wheel_inputs(
    device,
    command,
    integral,
    torque_prev,
    body_q,
    body_qd,
    grad=False,
    rate=RATE,
    slope=(0.0, 0.0),
    rolling=(0.0, 0.0),
    thrust=None,
    arm_body=None,
    body_mass=None,
    ground_mode=GROUND_PLANE,
    terrain=0,
    smooth_slew=0,
):
    """wheel_step's arrays; body_q may carry extra bodies (arms) after the 3 per world of build_bodies. The
    effects default to off; without arm_body the arms are the parents (unused while rolling is 0)."""
    n = command.shape[0]
    arm_body = [[3 * w, 3 * w] for w in range(n)] if arm_body is None else arm_body
    body_mass = np.ones(len(body_q)) if body_mass is None else body_mass
    thrust = np.zeros((n, 2)) if thrust is None else thrust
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
        farr(rate, device),
        farr(slope, device, grad=grad),
        farr(rolling, device, grad=grad),
        farr([RADIUS, RADIUS], device, grad=grad),
        farr(thrust, device, grad=grad),
        iarr(arm_body, device),
        farr(body_mass, device, grad=grad),
        wp.vec3(*AXIS),
        2,
        DT,
        G,
        DEADBAND,
        ground_mode,
        0.0,
        wp.uint64(terrain),
        MARGIN,
        smooth_slew,
    ]
    outputs = [
        farr(np.zeros((n, 2)), device, grad=grad),
        farr(np.zeros((n, 2)), device, grad=grad),
        farr(np.zeros((n, 2)), device, grad=grad),
        farr(np.zeros((len(body_q), 6)), device, wp.spatial_vector, grad=grad),
    ]
    return inputs, outputs


def launch_wheel(device, *args, **kwargs):
    """wheel_step on wheel_inputs(...); float64 host copies of (integral, torque, speed, body_f)."""
    inputs, outputs = wheel_inputs(device, *args, **kwargs)
    wp.launch(wheel_step, dim=(len(args[0]), 2), inputs=inputs, outputs=outputs, device=device)
    return tuple(o.numpy().astype(np.float64).reshape(o.shape[0], -1) for o in outputs)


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


def test_smooth_slew_limit_closed_form(device):
    """smooth_slew 1: torque = previous + step * x / (1 + x^4)^(1/4), x the demanded change over the step: within
    1 % of the demand below half a step, 2^(-1/4) of a step at one step, the full step far beyond."""
    body_q, body_qd, _ = build_bodies([IDENTITY] * 4, [[0.0, 0.0]] * 4, [[0, 0, 0]] * 4, [[0.0, 0.0]] * 4)
    step = RATE[1] * DT  # 5 mN*m, well inside the 0.15 N*m torque limit
    wanted = np.array([0.25, 1.0, 10.0, -0.5])  # demanded changes in steps (the PI's proportional part only)
    command = np.zeros((4, 6))
    command[:, 2] = wanted * step / KP
    inputs, outputs = wheel_inputs(device, command, np.zeros((4, 2)), np.zeros((4, 2)), body_q, body_qd,
                                   rate=(RATE[1], RATE[1]), smooth_slew=1)  # fmt: skip
    inputs[5] = farr(-command[:, 2:4] * DT, device)  # an integral that cancels this step's ki * error * dt
    wp.launch(wheel_step, dim=(4, 2), inputs=inputs, outputs=outputs, device=device)
    torque = outputs[1].numpy()[:, 0] / step
    np.testing.assert_allclose(torque, wanted / (1.0 + wanted**4) ** 0.25, rtol=1e-5)
    assert abs(torque[0] - 0.25) < 0.01 * 0.25 and torque[1] == pytest.approx(2**-0.25, rel=1e-5)
    assert torque[2] == pytest.approx(1.0, abs=1e-3)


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


def test_backward_leaves_the_couples_as_the_forward_wrote_them(device):
    """A backward pass must not write ``body_f`` again: with the couple's atomics inside a ``@wp.func``, Warp 1.19
    replayed them in the adjoint and each backward added the couples once more (2026-12-25), so a second backward
    on the same tape differentiated doubled torques. Two backwards: body_f unchanged, equal gradients."""
    body_q, body_qd, _ = build_bodies([IDENTITY], [[0.0, 0.0]], [[0, 0, 0]], [[5.0, -3.0]])
    command = np.zeros((1, 6))
    command[0, 2:4] = [6.0, -2.0]
    inputs, outputs = wheel_inputs(device, command, np.zeros((1, 2)), np.zeros((1, 2)), body_q, body_qd, grad=True,
                                   rate=(1.0e3, 1.0e3))  # fmt: skip
    tape = wp.Tape()
    with tape:
        wp.launch(wheel_step, dim=(1, 2), inputs=inputs, outputs=outputs, device=device)
    body_f = outputs[3]
    written = body_f.numpy().copy()
    assert np.abs(written[:, 3:]).max() > 1e-4  # the couples are there
    seed = {body_f: wp.array(np.ones((len(written), 6), np.float32), dtype=wp.spatial_vector, device=device)}
    grads = []
    for _ in range(2):
        tape.backward(grads=seed)
        grads.append(inputs[0].grad.numpy().copy())
        np.testing.assert_array_equal(body_f.numpy(), written)
        tape.zero()
    np.testing.assert_array_equal(grads[0], grads[1])


@wp.kernel
def declared_wheel_step(
    command: wp.array2d(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    wheel_body: wp.array2d(dtype=int),
    integral_in: wp.array2d(dtype=float),
    torque_in: wp.array2d(dtype=float),
    kp: wp.array(dtype=float),
    ki: wp.array(dtype=float),
    torque_limit: wp.array(dtype=float),
    torque_rate_limit: wp.array(dtype=float),
    axis_local: wp.vec3,
    command_offset: int,
    dt: float,
    # outputs
    integral_out: wp.array2d(dtype=float),
    torque_out: wp.array2d(dtype=float),
    wheel_speed: wp.array2d(dtype=float),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """wheel_step as it was before the wheel effects existed (verbatim): the oracle of the bit-identity test."""
    w, k = wp.tid()
    parent = base_body[w]
    child = wheel_body[w, k]
    speed = joint_rate(body_q, body_qd, parent, child, axis_local)
    wheel_speed[w, k] = speed
    error = command[w, command_offset + k] - speed
    integral = integral_in[w, k]
    limit = torque_limit[k]
    candidate = kp[k] * error + ki[k] * (integral + error * dt)
    if wp.abs(candidate) < limit or candidate * error < 0.0:
        integral = integral + error * dt
    integral_out[w, k] = integral
    demand = wp.clamp(kp[k] * error + ki[k] * integral, -limit, limit)
    step = torque_rate_limit[k] * dt
    previous = torque_in[w, k]
    torque = wp.clamp(demand, previous - step, previous + step)
    torque_out[w, k] = torque
    couple = joint_couple(body_q, parent, axis_local, torque)
    wp.atomic_add(body_f, child, wp.spatial_vector(wp.vec3(0.0), couple))
    wp.atomic_sub(body_f, parent, wp.spatial_vector(wp.vec3(0.0), couple))


def test_wheel_effects_off_are_bit_identical_to_the_declared_kernel(device):
    # 64 worlds of random poses, rates, references, integrals and previous torques, so every branch (inside the
    # band, saturated both ways, unwinding, slew-limited) is taken; effects off (slope 0, C_rr 0, with wheels on
    # the ground and thrust present, so only the parameter switches them): every output equals the
    # pre-effects kernel's bit for bit.
    rng = np.random.default_rng(7)
    n = 64
    parent_q = [quat_axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)) for _ in range(n)]
    body_q, body_qd, _ = build_bodies(
        parent_q, rng.uniform(-3, 3, (n, 2)), rng.normal(0, 2, (n, 3)), rng.uniform(-60, 60, (n, 2))
    )
    body_q[:, 2] = RADIUS  # every wheel on the plane
    command = np.zeros((n, 6))
    command[:, 2:4] = rng.uniform(-80, 80, (n, 2))
    integral = rng.uniform(-6, 6, (n, 2))
    torque_prev = rng.uniform(-0.15, 0.15, (n, 2))
    q, qd, arms, mass = with_arms(body_q, body_qd, np.zeros((n, 2)))
    thrust = rng.uniform(0, 3, (n, 2))
    new = launch_wheel(device, command, integral, torque_prev, q, qd, thrust=thrust, arm_body=arms, body_mass=mass)
    inputs, outputs = wheel_inputs(device, command, integral, torque_prev, q, qd)
    old_inputs = inputs[:11] + inputs[17:20]
    wp.launch(declared_wheel_step, dim=(n, 2), inputs=old_inputs, outputs=outputs, device=device)
    old = tuple(o.numpy().astype(np.float64).reshape(o.shape[0], -1) for o in outputs)
    for a, b in zip(new, old, strict=True):
        np.testing.assert_array_equal(a, b)
    # The random cases cover saturation on both sides and the slew limit (so the comparison is not vacuous).
    assert (np.abs(new[1]) >= LIMIT * (1 - 1e-6)).sum() > 5 and (new[0] != integral).sum() > 5


def test_back_emf_torque_band_closed_form(device):
    # b = 5e-3 N*m*s/rad (no-load speed tau_s / b = 30 rad/s), slew never binding. Encoder speeds (relative to a
    # base that pitches at 3 rad/s in world 1, so the band follows the relative, not the absolute, rate):
    # w0 k0: 20 rad/s, large positive demand -> the top of the band, tau_s - b*w = 0.05 N*m.
    # w0 k1: 40 rad/s (above no-load speed), positive demand -> still braking: tau_s - b*w = -0.05 N*m.
    # w1 k0: -10 rad/s, large negative demand -> the bottom, -tau_s - b*w = -0.10 N*m.
    # w1 k1: 10 rad/s, small demand inside the band -> the plain PI torque.
    # w2 k0: 40 rad/s, reference 30: saturated above a negative top while the error pulls back -> integrates.
    # w2 k1: 20 rad/s, reference 100: saturated, error pushing out -> the integral holds.
    # w3: +-40 rad/s, references +-60: candidates +-0.081 N*m lie inside [-tau_s, tau_s] but beyond the shifted
    #     band, with the error pushing further out -> the integral holds (the symmetric rule would wind it up).
    b = 5.0e-3
    rates = np.array([[20.0, 40.0], [-10.0, 10.0], [40.0, 20.0], [40.0, -40.0]])
    omega = [[0, 0, 0], [0, 3.0, 0], [0, 0, 0], [0, 0, 0]]
    body_q, body_qd, _ = build_bodies([IDENTITY] * 4, np.zeros((4, 2)), omega, rates)
    command = np.zeros((4, 6))
    command[:, 2:4] = [[100.0, 100.0], [-100.0, 10.5], [30.0, 100.0], [60.0, -60.0]]
    integral = np.array([[0.0, 0.0], [0.0, 0.01], [0.0, 0.2], [0.0, 0.0]])
    torque_prev = np.zeros((4, 2))
    rate = (1.0e3, 1.0e3)
    integral_out, torque, speed, _ = launch_wheel(
        device, command, integral, torque_prev, body_q, body_qd, rate=rate, slope=(b, b)
    )
    np.testing.assert_allclose(speed, rates, rtol=1e-6)
    lower, upper = -LIMIT - b * rates, LIMIT - b * rates
    assert torque[0, 0] == pytest.approx(0.05, rel=1e-5)
    assert torque[0, 1] == pytest.approx(-0.05, rel=1e-5)
    assert torque[1, 0] == pytest.approx(-0.10, rel=1e-5)
    error = command[:, 2:4] - rates
    pi = KP * error[1, 1] + KI * (integral[1, 1] + error[1, 1] * DT)
    assert lower[1, 1] < pi < upper[1, 1] and torque[1, 1] == pytest.approx(pi, rel=1e-5)
    np.testing.assert_allclose(torque, np.clip(KP * error + KI * integral_out, lower, upper), rtol=1e-5, atol=1e-9)
    # Anti-windup on the shifted band: w2 k0's candidate -0.04 lies above the top (-0.05) while the error (-10)
    # pulls it down: it integrates (the symmetric rule, candidate * error < 0, would have frozen it).
    assert integral_out[2, 0] == pytest.approx(-10.0 * DT, rel=1e-5)
    assert integral_out[2, 1] == np.float32(integral[2, 1])
    np.testing.assert_array_equal(integral_out[3], 0.0)
    np.testing.assert_allclose(torque[3], [0.15 - b * 40.0, -0.15 + b * 40.0], rtol=1e-5)
    # The same wheels with b = 0: the constant band [-0.15, 0.15].
    _, plain, _, _ = launch_wheel(device, command, integral, torque_prev, body_q, body_qd, rate=rate)
    assert plain[0, 0] == pytest.approx(LIMIT, rel=1e-6) and plain[1, 0] == pytest.approx(-LIMIT, rel=1e-6)
    # A band edge falling faster than the slew limit (5 mN*m per step) lets the torque down: from 0.12 N*m at
    # 20 rad/s (top 0.05) the torque is the band's top, not 0.115; from -0.12 at -10 rad/s (bottom -0.10), -0.10.
    slow = np.array([[0.12, 0.0], [-0.12, 0.0], [0.0, 0.0], [0.0, 0.0]])
    _, lagging, _, _ = launch_wheel(device, command, integral, slow, body_q, body_qd, rate=(5.0, 5.0), slope=(b, b))
    assert lagging[0, 0] == pytest.approx(0.05, rel=1e-5) and lagging[1, 0] == pytest.approx(-0.10, rel=1e-5)
    assert lagging[1, 1] == pytest.approx(pi, rel=1e-5)  # inside the band and within one slew step: unchanged


def rolling_case(device, rolling, ground_mode=GROUND_PLANE, terrain=0):
    """Four worlds for the rolling-resistance tests (identity bases, PI at rest: zero error, zero integral).
    w0: both wheels resting on z = 0 (centre at r), rolling at +15 and -4 rad/s, no thrust.
    w1: wheel 0 lifted 1 cm clear; wheel 1 on the ground at half the deadband (the linear ramp).
    w2: the base pitching at +3 rad/s with the wheels at -1 rad/s relative (+2 rad/s absolute: rolling
        forward); arms tilted 0.4 and -0.7 rad with 1.0 and 0.6 N of thrust.
    w3: 2.5 N per rotor, more than the weight: the wheels touch but carry nothing."""
    rel = np.array([[15.0, -4.0], [7.0, 0.5 * DEADBAND], [-1.0, -1.0], [5.0, -5.0]])
    omega = [[0, 0, 0], [0, 0, 0], [0, 3.0, 0], [0, 0, 0]]
    body_q, body_qd, _ = build_bodies([IDENTITY] * 4, np.zeros((4, 2)), omega, rel)
    body_q[:, 2] = RADIUS
    body_q[4, 2] = RADIUS + 0.01  # world 1, wheel 0
    tilts = [[0, 0], [0, 0], [0.4, -0.7], [0, 0]]
    thrust = np.array([[0, 0], [0, 0], [1.0, 0.6], [2.5, 2.5]])
    q, qd, arms, mass = with_arms(body_q, body_qd, tilts)
    command = np.zeros((4, 6))
    command[:, 2:4] = rel
    args = (command, np.zeros((4, 2)), np.zeros((4, 2)), q, qd)
    kw = dict(thrust=thrust, arm_body=arms, body_mass=mass, ground_mode=ground_mode, terrain=terrain)
    return launch_wheel(device, *args, rolling=rolling, **kw), launch_wheel(device, *args, **kw), thrust, tilts


def test_rolling_resistance_closed_form(device):
    c_rr = np.array([0.05, 0.08])
    (i_on, t_on, s_on, f_on), (i_off, t_off, s_off, f_off), thrust, tilts = rolling_case(device, c_rr)
    # The motor loop is untouched (its outputs bit-identical), so body_f's change is the rolling torque alone,
    # on the wheel only (the base's row does not change by one bit) and about the axle (world y here).
    for on, off in ((i_on, i_off), (t_on, t_off), (s_on, s_off)):
        np.testing.assert_array_equal(on, off)
    n = 4
    delta = (f_on - f_off)[: 3 * n].reshape(n, 3, 6)
    np.testing.assert_array_equal(delta[:, 0], 0.0)
    np.testing.assert_array_equal(delta[:, 1:, :3], 0.0)
    np.testing.assert_allclose(delta[:, 1:, [3, 5]], 0.0, atol=1e-9)
    tau = delta[:, 1:, 4]  # (world, wheel) [N*m]
    m = sum(MASSES[b] for b in ("base", "wheel", "wheel", "arm", "arm"))  # 0.38 kg
    half_weight = 0.5 * m * G  # [N] per wheel, no thrust
    # w0: C_rr * (m g / 2) * r against the rolling direction: 2.80 mN*m and 4.47 mN*m (float32: 1e-6 relative).
    np.testing.assert_allclose(tau[0], [-c_rr[0] * half_weight * RADIUS, c_rr[1] * half_weight * RADIUS], rtol=1e-6)
    assert tau[0, 0] == pytest.approx(-2.796e-3, rel=1e-3)
    # w1: the lifted wheel feels nothing (exactly); the slow one half of its full torque (the deadband ramp).
    assert tau[1, 0] == 0.0
    assert tau[1, 1] == pytest.approx(-0.5 * c_rr[1] * half_weight * RADIUS, rel=1e-4)
    # w2: the absolute rate (+2 rad/s) sets the direction, not the encoder's -1; the load is the weight less the
    # thrusts' vertical components, shared by the two wheels.
    lift = thrust[2, 0] * np.cos(tilts[2][0]) + thrust[2, 1] * np.cos(tilts[2][1])
    np.testing.assert_allclose(tau[2], -c_rr * 0.5 * (m * G - lift) * RADIUS, rtol=1e-5)
    # w3: thrust above the weight -> no load, no torque.
    np.testing.assert_array_equal(tau[3], 0.0)


def test_rolling_resistance_on_a_terrain_mesh_and_without_ground(device):
    # A flat mesh tile at z = 0 gives the plane's torques (the closest-point distance equals the height there);
    # no ground (mode 0): nothing to roll on, no torque.
    points = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], np.float32)
    mesh = wp.Mesh(
        points=wp.array(points, dtype=wp.vec3, device=device),
        indices=wp.array(np.array([0, 1, 2, 0, 2, 3], np.int32), dtype=int, device=device),
    )
    c_rr = np.array([0.05, 0.08])
    (_, _, _, plane), (_, _, _, off), _, _ = rolling_case(device, c_rr)
    (_, _, _, tile), _, _, _ = rolling_case(device, c_rr, GROUND_MESH, mesh.id)
    (_, _, _, none), _, _, _ = rolling_case(device, c_rr, GROUND_NONE)
    np.testing.assert_allclose(tile, plane, rtol=1e-6, atol=1e-9)
    assert np.abs(plane - off).max() > 1e-3  # the effect is there to compare
    np.testing.assert_array_equal(none, off)


def test_wheel_effect_gradients(device):
    # Both effects on: wheel 0 rides the top of the back-EMF band (tau_s - b*w, smooth in w and b) and rolls
    # at 15 rad/s (full rolling torque, smooth in load: thrust, arm tilt, masses, C_rr); wheel 1 is inside the
    # band with its rolling rate at 0.3 of the deadband (the ramp: smooth in the rate too). Wheels 1 mm deep in
    # the plane and the slew far from binding, so no branch switches within the FD steps.
    body_q, body_qd, _ = build_bodies([IDENTITY], [[0.3, -0.2]], [[0.0, 0.0, 0.0]], [[15.0, 0.3 * DEADBAND]])
    body_q[:, 2] = RADIUS - 1.0e-3
    q, qd, arms, mass = with_arms(body_q, body_qd, [[0.3, -0.2]])
    command = np.zeros((1, 6))
    command[0, 2:4] = [100.0, 0.3 * DEADBAND + 0.5]
    outs = ("integral_out", "torque_out", "wheel_speed", "body_f")
    # The rolling torque's sensitivities are small (d tau / d thrust = C_rr r cos(tilt) / 2 = 7e-4 m, d tau / d m
    # = 7e-3 N*m/kg), so those inputs get their own tolerance, well below them: 2e-5 (float32 central
    # differences of ~0.09 N*m outputs at these steps: ~1e-6); body_f accumulates, so each check gets fresh arrays.
    for steps, atol in (
        ({"body_q": 1e-3, "body_qd": 2e-3, "torque_speed_slope": 1e-4}, 1e-3),
        ({"rolling_resistance": 1e-3, "thrust": 1e-2, "body_mass": 1e-2}, 2e-5),
    ):
        inputs, outputs = wheel_inputs(
            device,
            command,
            np.array([[0.0, 0.01]]),
            np.array([[0.05, 0.0]]),
            q,
            qd,
            grad=True,
            rate=(1.0e3, 1.0e3),
            slope=(4.0e-3, 4.0e-3),
            rolling=(0.05, 0.08),
            thrust=np.array([[0.8, 1.1]]),
            arm_body=arms,
            body_mass=mass,
        )
        for name, eps in steps.items():
            assert_adjoints_match(wheel_step, (1, 2), inputs, outputs, {name: eps}, outs, device, atol=atol)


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
