"""dbee.kernels.power: power_step against the closed forms of SPEC §1 (rotor P_poly, wheel P_rpm, energy)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import assert_adjoints_match
from dbee.kernels.power import power_step

PWM_CENTER, PWM_HALF = 1500.0, 500.0
WHEEL = 2
# Rotor 0: the shipped asset's f4_11 power fit; rotor 1: a curve negative at idle (clipped to 0 W).
POWER_POLY = np.array(
    [
        [-11.402682890029817, 0.6500389399899064, 33.45427117152613, 45.73024742521908, 25.776237632394263],
        [0.0, 0.0, 10.0, 40.0, -5.0],
    ]
)
# Wheel 0: the asset's P_rpm; wheel 1: a curve whose constant term is negative (clipped at 0 W near 0 rpm).
WHEEL_POLY = np.array([[2.75e-6, 2.75e-3, 0.5], [1.0e-6, 1.0e-3, -0.05]])


# The load model's copper loss c [W/(N*m)^2]: the paper's robot's 72 W stall at 0.51 N*m (dbee.sim.wheel_copper_loss).
COPPER = (72.0 / 0.51**2, 100.0)


def arrays(
    device,
    pwm,
    command,
    energy,
    grad=False,
    volts=None,
    exponent=(2.3, 2.3),
    speed_limit=(0.0, 0.0),
    source=0,
    wheel_speed=None,
    wheel_torque=None,
):
    def arr(a):
        return wp.array(np.asarray(a, np.float32), dtype=float, device=device, requires_grad=grad)

    n = len(energy)
    volts = np.full(n, 11.1) if volts is None else volts  # [V] at the reference: the PWM-only model
    voltage = [arr(volts), arr([11.1, 11.1]), arr(exponent)]
    speed = np.zeros((n, 2)) if wheel_speed is None else wheel_speed
    torque = np.zeros((n, 2)) if wheel_torque is None else wheel_torque
    wheel = [arr(speed_limit), arr(speed), arr(torque), arr(COPPER)]
    inputs = [arr(pwm), arr(command), arr(energy), arr(POWER_POLY), arr(WHEEL_POLY), *wheel, *voltage,
              WHEEL, source, PWM_CENTER, PWM_HALF]  # fmt: skip
    outputs = [arr(np.zeros((n, 2))), arr(np.zeros((n, 2))), arr(np.zeros(n))]
    return inputs, outputs


def expected(pwm, command, energy, dt):
    x = (pwm - PWM_CENTER) / PWM_HALF
    rotor = np.maximum(np.stack([np.polyval(POWER_POLY[k], x[:, k]) for k in range(2)], axis=1), 0.0)
    n = 60.0 / (2.0 * np.pi) * np.abs(command[:, WHEEL : WHEEL + 2])
    wheel = np.maximum(WHEEL_POLY[:, 0] * n**2 + WHEEL_POLY[:, 1] * n + WHEEL_POLY[:, 2], 0.0)
    return rotor, wheel, energy + (rotor.sum(1) + wheel.sum(1)) * dt


def test_power_and_energy_closed_form(device):
    # World 0: mid-range PWMs, wheels at +-20 rad/s (|w| counts). World 1: rotor 1 at idle where its
    # curve is negative, wheel 1 at rest where its curve is negative: both clipped to 0 W.
    pwm = np.array([[1592.75, 1700.0], [2000.0, 1000.0]])
    command = np.array([[0, 0, 20.0, -20.0, 0, 0], [0, 0, 95.0, 0.0, 0, 0]])
    energy = np.array([12.5, 0.0])
    dt = 5.0e-4
    inputs, outputs = arrays(device, pwm, command, energy)
    wp.launch(power_step, dim=2, inputs=[*inputs, dt], outputs=outputs, device=device)
    rotor, wheel, energy_out = (o.numpy().astype(np.float64) for o in outputs)
    r_exp, w_exp, e_exp = expected(pwm, command, energy, dt)
    assert rotor[1, 1] == 0.0 and wheel[1, 1] == 0.0  # the clips hold exactly
    # float32 Horner on |x| <= 1 with coefficients up to 46 W: 1e-5 relative, 1e-5 W absolute.
    np.testing.assert_allclose(rotor, r_exp, rtol=1e-5, atol=1e-5)
    # P_rpm at n up to ~900 rpm (c0 n^2 ~ 2 W): float32, 1e-5 relative.
    np.testing.assert_allclose(wheel, w_exp, rtol=1e-5, atol=1e-7)
    # energy_in + P*dt: the increment (~0.04 J) sits on 12.5 J, whose float32 ulp is 1e-6 J.
    np.testing.assert_allclose(energy_out, e_exp, rtol=0, atol=2e-6)
    assert energy_out[0] > energy[0] + 0.01  # the increment is really there


def test_energy_accumulates_over_steps(device):
    # Fed back 1000 times at constant power, energy grows linearly: E = P * n * dt (float32 sum of
    # 1000 increments of ~0.04 J: relative error a few 1e-6; 2e-5 allowed).
    pwm = np.array([[1592.75, 1592.75]])
    command = np.array([[0, 0, 20.0, 20.0, 0, 0]])
    dt, n = 5.0e-4, 1000
    energy = np.zeros(1)
    for _ in range(n):
        inputs, outputs = arrays(device, pwm, command, energy)
        wp.launch(power_step, dim=1, inputs=[*inputs, dt], outputs=outputs, device=device)
        energy = outputs[2].numpy().astype(np.float64)
        rotor, wheel = outputs[0].numpy(), outputs[1].numpy()
    total = float(rotor.sum() + wheel.sum())
    np.testing.assert_allclose(energy[0], total * n * dt, rtol=2e-5)


def test_power_gradients(device):
    # Away from the clips: every curve positive at these PWMs and wheel speeds.
    pwm = np.array([[1450.0, 1700.0]])
    command = np.array([[0, 0, 30.0, -25.0, 0, 0]])
    inputs, outputs = arrays(device, pwm, command, np.array([3.0]), grad=True)
    steps = {"pwm": 0.5, "command": 1e-2, "energy_in": 1e-2, "power_polynomial": 1e-3}
    outs = ("rotor_power", "wheel_power", "energy_out")
    # dt 20 ms so dE/dP = dt is large against float32 rounding.
    assert_adjoints_match(power_step, 1, [*inputs, 0.02], outputs, steps, outs, device, atol=2e-3)


def test_wheel_power_speed_cap(device):
    """``wheel_power_speed_limit``: a reference beyond the cap draws P_rpm(cap); below it, or with the cap 0,
    the formula on the reference. Wheel 0 capped at 1000 1/min, wheel 1 uncapped."""
    command = np.array([[0, 0, 300.0, 300.0, 0, 0], [0, 0, -50.0, 50.0, 0, 0]])  # 2865 and 477 1/min
    inputs, outputs = arrays(device, np.full((2, 2), 1000.0), command, np.zeros(2), speed_limit=(1000.0, 0.0))
    wp.launch(power_step, dim=2, inputs=[*inputs, 1e-3], outputs=outputs, device=device)
    wheel = outputs[1].numpy().astype(np.float64)
    n = 60.0 / (2.0 * np.pi) * np.abs(command[:, WHEEL : WHEEL + 2])
    np.testing.assert_allclose(wheel[0, 0], np.polyval(WHEEL_POLY[0], 1000.0), rtol=1e-5)  # 6.0 W, not 25.9 W
    np.testing.assert_allclose(wheel[:, 1], np.polyval(WHEEL_POLY[1], n[:, 1]), rtol=1e-5)
    np.testing.assert_allclose(wheel[1, 0], np.polyval(WHEEL_POLY[0], n[1, 0]), rtol=1e-5)
    assert np.polyval(WHEEL_POLY[0], n[0, 0]) > 4 * wheel[0, 0]


def test_rotor_power_follows_the_supply_voltage(device):
    pwm = np.array([[1600.0, 1600.0]] * 2)
    command = np.zeros((2, 6))
    volts = np.array([11.1, 7.4])
    inputs, outputs = arrays(device, pwm, command, np.zeros(2), volts=volts, exponent=(2.3, 0.0))
    wp.launch(power_step, dim=2, inputs=[*inputs, 1e-3], outputs=outputs, device=device)
    rotor = outputs[0].numpy().astype(np.float64)
    assert rotor[1, 0] / rotor[0, 0] == pytest.approx((7.4 / 11.1) ** 2.3, rel=1e-5)
    assert rotor[1, 1] == pytest.approx(rotor[0, 1], rel=1e-6)


def test_wheel_power_on_the_measured_speed(device):
    """Source 1 (the reference code): P_rpm on the encoder speed, not the reference; a wheel commanded to spin
    but held still is charged P_rpm(0), the stall power."""
    command = np.array([[0, 0, 30.0, 30.0, 0, 0]])
    speed = np.array([[0.0, -12.0]])
    inputs, outputs = arrays(device, np.full((1, 2), 1000.0), command, np.zeros(1), source=1, wheel_speed=speed)
    wp.launch(power_step, dim=1, inputs=[*inputs, 1e-3], outputs=outputs, device=device)
    wheel = outputs[1].numpy().astype(np.float64)
    n = 60.0 / (2.0 * np.pi) * np.abs(speed[0])
    np.testing.assert_allclose(wheel[0], [np.polyval(WHEEL_POLY[0], 0.0), np.polyval(WHEEL_POLY[1], n[1])], rtol=1e-5)


def test_load_dependent_wheel_power(device):
    """Source 2: tau*w + c*tau^2, clipped at 0 W when braking; independent of the reference. World 0 drives
    (0.3 N*m at 20 rad/s: 6 W + 24.9 W copper), world 1 brakes hard enough to regenerate (clipped) on wheel 0
    and idles with no torque on wheel 1 (0 W where P_rpm would charge its 0.5 W at 0 rpm, or 72 W on the robot)."""
    command = np.array([[0, 0, 99.0, 99.0, 0, 0], [0, 0, 0.0, 0.0, 0, 0]])
    speed = np.array([[20.0, -5.0], [30.0, 0.0]])
    torque = np.array([[0.3, -0.2], [-0.05, 0.0]])
    inputs, outputs = arrays(
        device, np.full((2, 2), 1000.0), command, np.zeros(2), source=2, wheel_speed=speed, wheel_torque=torque
    )
    wp.launch(power_step, dim=2, inputs=[*inputs, 1e-3], outputs=outputs, device=device)
    wheel = outputs[1].numpy().astype(np.float64)
    want = np.maximum(torque * speed + np.asarray(COPPER) * torque**2, 0.0)
    np.testing.assert_allclose(wheel, want, rtol=1e-5, atol=1e-6)
    assert wheel[1, 0] == 0.0 and wheel[1, 1] == 0.0
    assert wheel[0, 0] == pytest.approx(0.3 * 20.0 + 72.0 / 0.51**2 * 0.09, rel=1e-5)


def test_load_dependent_wheel_power_gradients(device):
    pwm = np.array([[1450.0, 1700.0]])
    command = np.zeros((1, 6))
    inputs, outputs = arrays(
        device,
        pwm,
        command,
        np.array([3.0]),
        grad=True,
        source=2,
        wheel_speed=np.array([[20.0, 15.0]]),
        wheel_torque=np.array([[0.3, 0.2]]),
    )
    steps = {"wheel_speed": 1e-2, "wheel_torque": 1e-3}
    assert_adjoints_match(power_step, 1, [*inputs, 0.02], outputs, steps, ("wheel_power",), device, atol=2e-3)
