"""Rotor kernels: speed command -> delay -> first-order lag -> PWM -> thrust (-> ground effect) -> wrench on the arm.

The rotor is a lagged speed state, not a spinning body: its angular momentum never precesses, so there is no
gyroscopic torque (a stated deviation; docs/design.md estimates it at ~0.16 N m per rad/s of body rate across the
spin axis per rotor, a few per cent of the servo's 5 N m at the task's rates, cancelling between the two
counter-rotating rotors at equal speeds).

Pure Warp. One thread per (world, rotor). Polynomials are evaluated in the normalised PWM
``x = (pwm - pwm_center) / pwm_half_range`` (float32 conditioning; see ``dbee.calibration``).
"""

import warp as wp


@wp.func
def poly4(c: wp.array2d(dtype=float), row: int, x: float):
    """Horner evaluation of ``c[row,0] x^4 + ... + c[row,4]``."""
    return (((c[row, 0] * x + c[row, 1]) * x + c[row, 2]) * x + c[row, 3]) * x + c[row, 4]


@wp.func
def delayed(previous: float, current: float, time_since_command: float, delay: float):
    """The command in force ``time_since_command`` [s] after the last update, under a pure ``delay`` [s]."""
    if time_since_command < delay:
        return previous
    return current


@wp.func
def rotor_pwm(rotor_speed: float, pwm_offset: float, pwm_gain: float, pwm_min: float, pwm_max: float):
    """PWM [µs] from rotor speed [rad/s]: clip(offset + gain*|w|, min, max) (eq. omegatopwm)."""
    return wp.clamp(pwm_offset + pwm_gain * wp.abs(rotor_speed), pwm_min, pwm_max)


@wp.func
def voltage_factor(supply_voltage: float, reference_voltage: float, exponent: float):
    """(V / V_ref)^exponent [-]: how thrust or power at a fixed PWM follows the supply voltage (1 at V_ref,
    and for exponent 0, the PWM-only model)."""
    return wp.pow(wp.max(supply_voltage, 1.0e-3) / reference_voltage, exponent)


@wp.func
def ground_effect_factor(radius: float, height: float, min_height_ratio: float):
    """Cheeseman-Bennett thrust ratio T / T_inf = 1 / (1 - (R / (4 z))^2) [-] of a rotor of radius ``radius``
    R [m] whose hub is ``height`` z [m] above the ground; 1 for R <= 0 (the effect switched off).

    The image-rotor derivation holds for z >~ R/2 and the formula diverges at z = R/4, so z is clamped at
    ``min_height_ratio`` * R (0.5: at most 4/3 thrust; the same cap as dbee.sysid.effects.GroundEffect).
    """
    if radius <= 0.0:
        return 1.0
    z = wp.max(height, min_height_ratio * radius)
    r = radius / (4.0 * z)
    return 1.0 / (1.0 - r * r)


@wp.func
def height_above_ground(
    hub: wp.vec3, ground_mode: int, ground_height: float, terrain: wp.uint64, ray_length: float, miss: float
):
    """Height [m] of a rotor hub (world frame) above what lies under it: ``ground_mode`` 1: a flat plane at
    z = ``ground_height`` [m]; 2: the first hit of a straight-down ray of ``ray_length`` [m] on the
    ``terrain`` mesh; 0 (no ground), or no hit: ``miss`` [m] (far enough to make the ground effect vanish)."""
    if ground_mode == 1:
        return hub[2] - ground_height
    if ground_mode == 2:
        hit = wp.mesh_query_ray(terrain, hub, wp.vec3(0.0, 0.0, -1.0), ray_length)
        if hit.result:
            return hit.t
    return miss


@wp.kernel
def rotor_step(
    command: wp.array2d(dtype=float),
    previous_command: wp.array2d(dtype=float),
    rotor_speed_in: wp.array2d(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    body_com: wp.array(dtype=wp.vec3),
    arm_body: wp.array2d(dtype=int),
    rotor_position: wp.array(dtype=wp.vec3),
    spin_direction: wp.array(dtype=float),
    time_constant: wp.array(dtype=float),
    delay: wp.array(dtype=float),
    drag_torque_coefficient: wp.array(dtype=float),
    thrust_polynomial: wp.array2d(dtype=float),
    thrust_scale: wp.array2d(dtype=float),
    supply_voltage: wp.array(dtype=float),
    reference_voltage: wp.array(dtype=float),
    thrust_voltage_exponent: wp.array(dtype=float),
    time_since_command: float,
    dt: float,
    pwm_offset: float,
    pwm_gain: float,
    pwm_min: float,
    pwm_max: float,
    pwm_center: float,
    pwm_half_range: float,
    drag_torque_enabled: int,
    ground_effect_radius: wp.array2d(dtype=float),
    ground_mode: int,
    ground_height: float,
    terrain: wp.uint64,
    terrain_ray_length: float,
    ground_miss_height: float,
    ground_effect_min_height_ratio: float,
    # outputs
    rotor_speed_out: wp.array2d(dtype=float),
    pwm: wp.array2d(dtype=float),
    thrust: wp.array2d(dtype=float),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """Advance rotor speed [rad/s] by one physics step and add its thrust wrench to ``body_f``.

    ``command[w, k]`` is rotor k's signed speed command [rad/s] (channel k of the (N, 6) command); only
    its magnitude sets the PWM, the spin direction is the asset's. Outputs have shape (world_count, 2):
    ``pwm`` [µs], ``thrust`` [N] along the arm's +z at the hub, and ``body_f`` gains the force at the
    arm's COM plus the torque of its lever arm (and the drag reaction torque when enabled), world frame.
    Thrust at a fixed PWM follows the world's ``supply_voltage`` [V] as (V / V_ref)^a (identified from
    bench data by dbee.sysid; a = 0 keeps the PWM-only model).
    Where ``ground_effect_radius[w, k]`` R [m] > 0, thrust is multiplied by the Cheeseman-Bennett ground
    effect 1 / (1 - (R / (4 z))^2) with z the hub's height above the ground (:func:`height_above_ground`,
    :func:`ground_effect_factor`); R = 0 (the asset's default) leaves thrust bit-identical.
    """
    w, k = wp.tid()
    target = wp.abs(delayed(previous_command[w, k], command[w, k], time_since_command, delay[k]))
    speed = rotor_speed_in[w, k]
    # Exact discretisation of the first-order lag: stable for any dt/tau.
    alpha = 1.0 - wp.exp(-dt / time_constant[k])
    speed = speed + alpha * (target - speed)
    rotor_speed_out[w, k] = speed

    u = rotor_pwm(speed, pwm_offset, pwm_gain, pwm_min, pwm_max)
    pwm[w, k] = u
    x = (u - pwm_center) / pwm_half_range
    # An ESC cannot push air backwards: the fitted curve's small negative dip at idle is clipped.
    f = wp.max(poly4(thrust_polynomial, k, x), 0.0) * thrust_scale[w, k]
    f = f * voltage_factor(supply_voltage[w], reference_voltage[k], thrust_voltage_exponent[k])

    b = arm_body[w, k]
    X = body_q[b]
    axis = wp.transform_vector(X, wp.vec3(0.0, 0.0, 1.0))
    hub = wp.transform_point(X, rotor_position[k])
    radius = ground_effect_radius[w, k]
    if radius > 0.0:
        z = height_above_ground(hub, ground_mode, ground_height, terrain, terrain_ray_length, ground_miss_height)
        f = f * ground_effect_factor(radius, z, ground_effect_min_height_ratio)
    thrust[w, k] = f
    force = axis * f
    com = wp.transform_point(X, body_com[b])
    torque = wp.cross(hub - com, force)
    if drag_torque_enabled != 0:
        # The spinning propeller's drag pushes back on the motor: opposite to its spin.
        torque = torque - axis * (spin_direction[k] * drag_torque_coefficient[k] * f)
    wp.atomic_add(body_f, b, wp.spatial_vector(force, torque))
