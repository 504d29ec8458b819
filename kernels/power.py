"""Electrical power and energy kernels (SPEC §1): rotor PWM polynomial, wheel P_rpm, energy integral.

Pure Warp. One thread per world.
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
    supply_voltage: wp.array(dtype=float),
    reference_voltage: wp.array(dtype=float),
    power_voltage_exponent: wp.array(dtype=float),
    wheel_command_offset: int,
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
    [1/min], (2,): 0 leaves P_rpm uncapped (SPEC's formula on the reference)."""
    w = wp.tid()
    total = 0.0
    for k in range(2):
        x = (pwm[w, k] - pwm_center) / pwm_half_range
        # Electrical power cannot be negative: the fit's dip near idle is clipped.
        p = wp.max(poly4(power_polynomial, k, x), 0.0)
        p = p * voltage_factor(supply_voltage[w], reference_voltage[k], power_voltage_exponent[k])
        rotor_power[w, k] = p
        rpm = 60.0 / (2.0 * wp.pi) * wp.abs(command[w, wheel_command_offset + k])
        if wheel_power_speed_limit[k] > 0.0:
            rpm = wp.min(rpm, wheel_power_speed_limit[k])
        c = wheel_power_polynomial
        q = wp.max((c[k, 0] * rpm + c[k, 1]) * rpm + c[k, 2], 0.0)
        wheel_power[w, k] = q
        total = total + p + q
    energy_out[w] = energy_in[w] + total * dt
