"""dbee.kernels.rotor: rotor_step launched directly on hand-built arrays, checked against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import assert_adjoints_match, quat_axis_angle, quat_matrix
from dbee.kernels.rotor import rotor_step

PWM_OFFSET, PWM_GAIN, PWM_MIN, PWM_MAX = 1000.0, 2.0, 1000.0, 2000.0
PWM_CENTER, PWM_HALF = 1500.0, 500.0
# The shipped asset's f4_11 thrust fit for rotor 0; rotor 1 gets a curve that is negative at idle, so the
# clip at zero thrust is exercised.
POLY = np.array(
    [
        [0.0912461713371365, -0.03483596425363088, 0.46011889506177917, 2.044700806443967, 1.4694161240179404],
        [0.0, 0.0, 0.5, 2.0, -0.3],
    ]
)


def make_inputs(device, **over):
    """Arrays for rotor_step with 2 worlds x 2 rotors; each world owns bodies (0: base, 1: arm 0, 2: arm 1)."""
    n = over.get("world_count", 2)
    d = dict(
        command=np.tile([[300.0, -350.0, 0, 0, 0, 0]], (n, 1)),
        previous=np.tile([[250.0, -260.0, 0, 0, 0, 0]], (n, 1)),
        speed_in=np.tile([[280.0, 320.0]], (n, 1)),
        body_q=np.tile([0, 0, 0, 0, 0, 0, 1.0], (3 * n, 1)),
        body_com=np.tile([0.0, 0.0, 0.02], (3 * n, 1)),
        arm_body=np.array([[3 * w + 1, 3 * w + 2] for w in range(n)]),
        rotor_position=np.array([[0.0, 0.0, 0.03], [0.0, 0.0, 0.03]]),
        spin=np.array([1.0, -1.0]),
        tau=np.array([0.03, 0.05]),
        delay=np.array([0.005, 0.005]),
        drag=np.array([0.012, 0.015]),
        poly=POLY,
        scale=np.ones((n, 2)),
        voltage=np.full(n, 11.1),  # [V] at the reference: the PWM-only model
        reference_voltage=np.array([11.1, 11.1]),
        voltage_exponent=np.array([1.6, 1.6]),
        body_f=np.zeros((3 * n, 6)),
        since=0.01,
        dt=5.0e-4,
        drag_enabled=0,
        ge_radius=np.zeros((n, 2)),  # [m] ground effect off: the declared model
        ground_mode=1,  # the z = 0 plane
        ground_height=0.0,
        terrain=0,
        ray_length=2.0,
        miss_height=1.0e6,
        min_height_ratio=0.5,
        grad=False,
    )
    d.update({k: v for k, v in over.items() if k != "world_count"})
    g = d["grad"]

    def arr(a, dtype=float, grad=g):
        return wp.array(np.asarray(a, np.float32), dtype=dtype, device=device, requires_grad=grad)

    inputs = [
        arr(d["command"]),
        arr(d["previous"]),
        arr(d["speed_in"]),
        arr(d["body_q"], wp.transform),
        arr(d["body_com"], wp.vec3),
        wp.array(np.asarray(d["arm_body"], np.int32), dtype=int, device=device),
        arr(d["rotor_position"], wp.vec3),
        arr(d["spin"], grad=False),
        arr(d["tau"]),
        arr(d["delay"], grad=False),
        arr(d["drag"]),
        arr(d["poly"]),
        arr(d["scale"]),
        arr(d["voltage"]),
        arr(d["reference_voltage"], grad=False),
        arr(d["voltage_exponent"], grad=False),
        d["since"],
        d["dt"],
        PWM_OFFSET,
        PWM_GAIN,
        PWM_MIN,
        PWM_MAX,
        PWM_CENTER,
        PWM_HALF,
        d["drag_enabled"],
        arr(d["ge_radius"]),
        d["ground_mode"],
        d["ground_height"],
        wp.uint64(d["terrain"]),
        d["ray_length"],
        d["miss_height"],
        d["min_height_ratio"],
    ]
    outputs = [arr(np.zeros((n, 2))), arr(np.zeros((n, 2))), arr(np.zeros((n, 2))), arr(d["body_f"], wp.spatial_vector)]
    return inputs, outputs, d


def launch(device, **over):
    inputs, outputs, d = make_inputs(device, **over)
    n = inputs[0].shape[0]
    wp.launch(rotor_step, dim=(n, 2), inputs=inputs, outputs=outputs, device=device)
    speed, pwm, thrust, body_f = (o.numpy().astype(np.float64) for o in outputs)
    return speed, pwm, thrust, body_f.reshape(-1, 6), d


def expected_speed_pwm_thrust(d, target):
    alpha = 1.0 - np.exp(-d["dt"] / d["tau"])  # per rotor (2,)
    speed = d["speed_in"] + alpha * (np.abs(target) - d["speed_in"])
    pwm = np.clip(PWM_OFFSET + PWM_GAIN * np.abs(speed), PWM_MIN, PWM_MAX)
    x = (pwm - PWM_CENTER) / PWM_HALF
    raw = np.stack([np.polyval(POLY[k], x[:, k]) for k in range(2)], axis=1)
    return speed, pwm, np.maximum(raw, 0.0) * d["scale"], raw


def test_lag_pwm_thrust_closed_form(device):
    # World 0: ordinary speeds, rotor 1 commanded negative (|w| counts). World 1: rotor 0 above the ESC's
    # 2000 us and a thrust scale, rotor 1 at idle where its curve is negative (thrust clipped at 0).
    # A large dt (4 ms) makes the lag step big enough that an error in alpha shows clearly.
    command = np.array([[300.0, -350.0, 0, 0, 0, 0], [650.0, 0.0, 0, 0, 0, 0]])
    speed_in = np.array([[280.0, 320.0], [600.0, 0.0]])
    scale = np.array([[1.0, 1.0], [0.8, 1.2]])
    speed, pwm, thrust, _, d = launch(device, command=command, speed_in=speed_in, scale=scale, dt=4.0e-3)
    s_exp, pwm_exp, t_exp, raw = expected_speed_pwm_thrust(d, command[:, :2])
    # The cases really are the ones named above.
    assert pwm_exp[1, 0] == PWM_MAX and pwm_exp[1, 1] == PWM_MIN and raw[1, 1] < 0.0
    # float32 kernel vs float64 closed form: relative 1e-6 is a few float32 ulps at these magnitudes.
    np.testing.assert_allclose(speed, s_exp, rtol=1e-6)
    np.testing.assert_allclose(pwm, pwm_exp, rtol=1e-6)
    # Thrust: polynomial in x with |x| <= 1 and float32 Horner; 1e-5 relative / 1e-6 N absolute.
    np.testing.assert_allclose(thrust, t_exp, rtol=1e-5, atol=1e-6)
    assert thrust[1, 1] == 0.0  # clipped exactly, not merely small


def test_command_delay(device):
    # Within the pure delay the previous command is in force; after it, the current one.
    command = np.array([[300.0, -350.0, 0, 0, 0, 0]] * 2)
    previous = np.array([[250.0, -200.0, 0, 0, 0, 0]] * 2)
    early, *_, d = launch(device, command=command, previous=previous, since=0.004, dt=4.0e-3)
    late, *_ = launch(device, command=command, previous=previous, since=0.006, dt=4.0e-3)
    s_prev, *_ = expected_speed_pwm_thrust(d, previous[:, :2])
    s_cur, *_ = expected_speed_pwm_thrust(d, command[:, :2])
    np.testing.assert_allclose(early, s_prev, rtol=1e-6)  # since 4 ms < delay 5 ms
    np.testing.assert_allclose(late, s_cur, rtol=1e-6)  # since 6 ms > delay: the new command applies
    assert np.all(np.abs(early - late) > 0.5)  # the two commands differ by 50 rad/s; the check can fail


@pytest.mark.parametrize("drag_enabled", [0, 1])
def test_wrench_on_rotated_arm(device, drag_enabled):
    # One world; arms with known general rotations and translations, a hub and COM off the arm axis so the
    # lever arm (hub - com) is not parallel to the thrust and the torque is non-zero.
    q1 = quat_axis_angle([1.0, 2.0, 3.0], 0.7)
    q2 = quat_axis_angle([0.0, 1.0, 0.0], -0.4)
    body_q = np.array([[0, 0, 0, 0, 0, 0, 1.0], [0.3, -0.2, 0.5, *q1], [-0.1, 0.25, 0.4, *q2]])
    com = np.array([[0.0, 0.0, 0.0], [0.005, -0.01, 0.02], [0.0, 0.004, 0.02]])
    hub = np.array([[0.01, 0.02, 0.03], [-0.02, 0.0, 0.03]])
    # body_f already holds a wrench (another kernel's): the rotor adds to it.
    f0 = np.array([[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]] * 3)
    speed, pwm, thrust, body_f, d = launch(
        device,
        world_count=1,
        body_q=body_q,
        body_com=com,
        rotor_position=hub,
        body_f=f0,
        drag_enabled=drag_enabled,
    )
    assert np.all(thrust > 0.2)  # 1.7 N and 0.3 N at ~1600 us: the wrench is far above float noise
    np.testing.assert_allclose(body_f[0], f0[0], atol=0)  # the base is not touched
    for k, b in enumerate((1, 2)):
        R, p = quat_matrix(body_q[b, 3:]), body_q[b, :3]
        axis = R[:, 2]
        force = axis * thrust[0, k]
        lever = (p + R @ hub[k]) - (p + R @ com[b])
        torque = np.cross(lever, force)
        if drag_enabled:
            torque = torque - axis * d["spin"][k] * d["drag"][k] * thrust[0, k]
        # float32 rotations of O(1) vectors: 1e-6 absolute on forces of ~2 N and torques of ~0.05 N*m.
        np.testing.assert_allclose(body_f[b, :3] - f0[b, :3], force, atol=2e-6)
        np.testing.assert_allclose(body_f[b, 3:] - f0[b, 3:], torque, atol=2e-6)


def test_drag_torque_sign(device):
    # The reaction torque opposes the spin: -spin * k * T along the thrust axis; zero when switched off.
    q = quat_axis_angle([0.0, 1.0, 0.0], 0.5)
    body_q = np.array([[0, 0, 0, 0, 0, 0, 1.0], [0, 0, 0, *q], [0, 0, 0, *q]])
    hub = np.array([[0.0, 0.0, 0.03], [0.0, 0.0, 0.03]])  # hub on the COM axis: no lever torque
    com = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.02], [0.0, 0.0, 0.02]])
    common = dict(world_count=1, body_q=body_q, body_com=com, rotor_position=hub)
    *_, off, _ = launch(device, drag_enabled=0, **common)
    _, _, thrust, on, d = launch(device, drag_enabled=1, **common)
    axis = quat_matrix(q)[:, 2]
    np.testing.assert_allclose(off[1:, 3:], 0.0, atol=1e-7)  # lever torque vanishes, drag is off
    for k in range(2):
        expected = -axis * d["spin"][k] * d["drag"][k] * thrust[0, k]
        np.testing.assert_allclose(on[1 + k, 3:], expected, rtol=1e-5, atol=1e-8)
    # Counter-rotating rotors (+1 left, -1 right) give opposite drag torques about their axes.
    assert np.dot(on[1, 3:], axis) < 0.0 < np.dot(on[2, 3:], axis)


def test_gradients_match_finite_differences(device):
    # Away from every kink: pwm strictly inside (1000, 2000), thrust positive, since > delay, drag on.
    # Each input gets a step that is small against its curvature but large against float32 rounding of
    # the outputs (e.g. 0.5 rad/s on speeds of ~300 rad/s moves the PWM by ~0.25 us against 1e-4 us ulps).
    q1 = quat_axis_angle([1.0, 2.0, 3.0], 0.7)
    q2 = quat_axis_angle([0.0, 1.0, 0.0], -0.4)
    body_q = np.array([[0, 0, 0, 0, 0, 0, 1.0], [0.3, -0.2, 0.5, *q1], [-0.1, 0.25, 0.4, *q2]])
    inputs, outputs, _ = make_inputs(
        device,
        world_count=1,
        body_q=body_q,
        body_com=np.array([[0.0, 0.0, 0.0], [0.005, -0.01, 0.02], [0.0, 0.004, 0.02]]),
        rotor_position=np.array([[0.01, 0.02, 0.03], [-0.02, 0.0, 0.03]]),
        dt=4.0e-3,
        drag_enabled=1,
        grad=True,
    )
    steps = {
        "command": 0.5,
        "rotor_speed_in": 0.5,
        "body_q": 1e-3,
        "body_com": 1e-3,
        "rotor_position": 1e-3,
        "time_constant": 1e-4,
        "drag_torque_coefficient": 1e-3,
        "thrust_polynomial": 1e-3,
        "thrust_scale": 1e-3,
        "supply_voltage": 1e-2,
    }
    outs = ("rotor_speed_out", "pwm", "thrust", "body_f")
    assert_adjoints_match(rotor_step, (1, 2), inputs, outputs, steps, outs, device, atol=2e-3)


def test_thrust_follows_the_supply_voltage(device):
    """(V/V_ref)^a at a fixed PWM: the effect scripts/sysid.py identifies on the bench data."""
    command = np.array([[900.0, -900.0, 0, 0, 0, 0]] * 3)
    speed_in = np.full((3, 2), 900.0)
    volts = np.array([11.1, 7.4, 12.6])
    _, _, thrust, _, d = launch(device, world_count=3, command=command, previous=command, speed_in=speed_in,
                                voltage=volts, voltage_exponent=np.array([1.6, 0.0]))  # fmt: skip
    np.testing.assert_allclose(thrust[:, 0] / thrust[0, 0], (volts / 11.1) ** 1.6, rtol=1e-5)
    np.testing.assert_allclose(thrust[:, 1], thrust[0, 1], rtol=1e-6)  # exponent 0: PWM-only


def ground_effect(radius, height, min_ratio=0.5):
    """Closed form: 1 / (1 - (R / (4 max(z, min_ratio R)))^2)."""
    z = np.maximum(height, min_ratio * radius)
    return 1.0 / (1.0 - (radius / (4.0 * z)) ** 2)


def test_ground_effect_closed_form(device):
    """Thrust x 1/(1 - (R/4z)^2) with z the hub height above the plane; clamped at z = R/2 (4/3); R = 0 off.

    Worlds: hub at 0.30, 0.10, 0.02 m (below R/2 = 0.03175 m: clamped) and one with R = 0 on rotor 0."""
    heights = np.array([0.30, 0.10, 0.02, 0.10])  # [m] hub heights (arm origin 0.03 m below the hub)
    body_q = np.zeros((12, 7))
    body_q[:, 6] = 1.0
    for w, z in enumerate(heights):
        body_q[3 * w + 1 : 3 * w + 3, 2] = z - 0.03
    radius = np.full((4, 2), 0.0635)  # [m] the shipped 5 in propeller
    radius[3, 0] = 0.0
    common = dict(world_count=4, body_q=body_q, since=0.01, dt=4.0e-3)
    _, _, off, body_off, _ = launch(device, **common)
    _, _, on, body_on, _ = launch(device, ge_radius=radius, **common)
    expected = off * ground_effect(radius, heights[:, None])
    np.testing.assert_allclose(on, expected, rtol=2e-6)
    assert on[2, 0] == pytest.approx(off[2, 0] * 4.0 / 3.0, rel=2e-6)  # the clamp
    assert on[0, 0] / off[0, 0] - 1.0 == pytest.approx(ground_effect(0.0635, 0.3) - 1.0, rel=1e-3)  # +0.28 %
    assert on[3, 0] == off[3, 0]  # R = 0: bit-identical thrust
    np.testing.assert_allclose(body_on[1::3, 2], on[:, 0], rtol=1e-6)  # the wrench carries the boosted thrust
    # No ground (mode 0) or a plane far below: no effect at all.
    _, _, none, _, _ = launch(device, ge_radius=radius, ground_mode=0, **common)
    assert np.array_equal(none, off)
    _, _, low, _, _ = launch(device, ge_radius=radius, ground_height=-1.0e5, **common)
    np.testing.assert_allclose(low, off, rtol=1e-6)


def test_ground_effect_on_terrain_mesh(device):
    """Mode 2: the hub height is the distance to the terrain mesh straight below (a 0.2 m step under world 0's
    hubs, open ground at z = 0 under world 1's); off the mesh (no hit within the ray) the effect vanishes."""
    step = [[-1, -1, 0.2], [1, -1, 0.2], [1, 1, 0.2], [-1, 1, 0.2]]
    floor = [[2, -1, 0.0], [4, -1, 0.0], [4, 1, 0.0], [2, 1, 0.0]]
    points = np.array(step + floor, np.float32)
    tris = np.array([0, 1, 2, 0, 2, 3, 4, 5, 6, 4, 6, 7], np.int32)
    mesh = wp.Mesh(
        points=wp.array(points, dtype=wp.vec3, device=device), indices=wp.array(tris, dtype=int, device=device)
    )
    body_q = np.zeros((9, 7))
    body_q[:, 6] = 1.0
    body_q[1:3] = [0.0, 0.0, 0.27, 0, 0, 0, 1]  # hub 0.30 m: 0.10 m above the step
    body_q[4:6] = [3.0, 0.0, 0.07, 0, 0, 0, 1]  # hub 0.10 m above the floor
    body_q[7:9] = [9.0, 0.0, 0.07, 0, 0, 0, 1]  # off the mesh
    radius = np.full((3, 2), 0.0635)
    common = dict(world_count=3, body_q=body_q, ge_radius=radius, ground_mode=2, terrain=mesh.id)
    _, _, on, _, _ = launch(device, **common)
    _, _, off, _, _ = launch(device, world_count=3, body_q=body_q)
    np.testing.assert_allclose(on[:2], off[:2] * ground_effect(0.0635, 0.1), rtol=5e-6)
    assert np.array_equal(on[2], off[2])


def test_ground_effect_gradients_match_finite_differences(device):
    """Adjoints of the ground-effect term (hub 0.08 m above the plane, above the clamp at R/2) w.r.t. the arm
    pose (its height sets z), the radius and the rest, against central differences."""
    body_q = np.array([[0, 0, 0, 0, 0, 0, 1.0], [0.0, 0.0, 0.05, 0, 0, 0, 1.0], [0.1, 0.0, 0.06, 0, 0, 0, 1.0]])
    inputs, outputs, _ = make_inputs(
        device,
        world_count=1,
        body_q=body_q,
        ge_radius=np.array([[0.0635, 0.08]]),
        dt=4.0e-3,
        grad=True,
    )
    steps = {"body_q": 1e-3, "ground_effect_radius": 1e-3, "command": 0.5, "thrust_polynomial": 1e-3}
    outs = ("thrust", "body_f")
    assert_adjoints_match(rotor_step, (1, 2), inputs, outputs, steps, outs, device, atol=2e-3)
