"""Electrical power and energy kernels (SPEC §1): rotor PWM polynomial, wheel P_rpm, energy integral.

Pure Warp. One thread per world.

Wheel power, three accountings (``wheel_power_source``):

- 0, the paper's text: ``P_rpm`` on the wheel speed *reference* (SPEC §1);
- 1, the reference code (SPEC §6): ``P_rpm`` on the *measured* (encoder) wheel speed;
- 2, load-dependent: a DC motor's electrical power ``tau*w + c*tau^2`` (mechanical power plus copper loss,
  ``c = R/k_t^2`` [W/(N*m)^2]) from the wheel torque actually applied; ``P_rpm`` is a full-duty curve that
  charges a wheel its stall power whenever it does not turn, loaded or not, even in flight.

In 0 and 1 the speed is clamped at ``wheel_power_speed_limit`` (the table's last point) where that is > 0.
"""

import warp as wp
from dbee.kernels.rotor import poly4, voltage_factor


@wp.kernel
def power_step(
    pwm: wp.array2d(dtype=float),
    command: wp.array2d(dtype=float),
    energy_in: wp.array(dtype=float),
    power_polynomial: wp.array2d(dtype=float),
    wheel_power_polynomial: wp.array2d(dtype=float),
    wheel_power_speed_limit: wp.array(dtype=float),
    wheel_speed: wp.array2d(dtype=float),
    wheel_torque: wp.array2d(dtype=float),
    wheel_copper_loss: wp.array(dtype=float),
    supply_voltage: wp.array(dtype=float),
    reference_voltage: wp.array(dtype=float),
    power_voltage_exponent: wp.array(dtype=float),
    wheel_command_offset: int,
    wheel_power_source: int,
    pwm_center: float,
    pwm_half_range: float,
    dt: float,
    # outputs
    rotor_power: wp.array2d(dtype=float),
    wheel_power: wp.array2d(dtype=float),
    energy_out: wp.array(dtype=float),
):
    """Rotor power ``P_poly(pwm)`` [W] and wheel power ``P_rpm(min(60/(2 pi)|w_ref|, n_max))`` [W], (world_count, 2);
    ``energy_out = energy_in + (sum of both) * dt`` [J], (world_count,). Rotor power at a fixed PWM follows
    ``supply_voltage`` [V] as (V / V_ref)^b (b = 0: the PWM-only model). ``wheel_power_speed_limit`` n_max
    [1/min], (2,): 0 leaves P_rpm uncapped (SPEC's formula on the reference). ``wheel_speed`` [rad/s] and
    ``wheel_torque`` [N*m], (world_count, 2), are this step's encoder speed and applied motor torque;
    ``wheel_copper_loss`` [W/(N*m)^2], (2,), the load model's c (module docstring)."""
    w = wp.tid()
    total = 0.0
    for k in range(2):
        x = (pwm[w, k] - pwm_center) / pwm_half_range
        # Electrical power cannot be negative: the fit's dip near idle is clipped.
        p = wp.max(poly4(power_polynomial, k, x), 0.0)
        p = p * voltage_factor(supply_voltage[w], reference_voltage[k], power_voltage_exponent[k])
        rotor_power[w, k] = p
        q = float(0.0)
        if wheel_power_source == 2:
            tau = wheel_torque[w, k]
            # Braking returns no energy: a driver that regenerates is not assumed.
            q = wp.max(tau * wheel_speed[w, k] + wheel_copper_loss[k] * tau * tau, 0.0)
        else:
            speed = command[w, wheel_command_offset + k]
            if wheel_power_source == 1:
                speed = wheel_speed[w, k]
            rpm = 60.0 / (2.0 * wp.pi) * wp.abs(speed)
            if wheel_power_speed_limit[k] > 0.0:
                rpm = wp.min(rpm, wheel_power_speed_limit[k])
            c = wheel_power_polynomial
            q = wp.max((c[k, 0] * rpm + c[k, 1]) * rpm + c[k, 2], 0.0)
        wheel_power[w, k] = q
        total = total + p + q
    energy_out[w] = energy_in[w] + total * dt
