"""Joint drive kernels: wheel PI speed loop and servo position loop, applied as body couples.

Pure Warp. One thread per (world, joint). Measured joint angle and rate come from the two bodies'
poses and twists (so the same kernel serves reduced- and maximal-coordinate solvers), and the torque
goes into ``body_f`` as an equal and opposite couple on child and parent about the joint axis: for
a revolute joint that is the joint torque, and a per-physics-step State array keeps it on a tape.
"""

import warp as wp
from dbee.kernels.rotor import delayed


@wp.func
def joint_rate(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    parent: int,
    child: int,
    axis_local: wp.vec3,
):
    """Relative angular rate [rad/s] of child about the joint axis (axis given in the parent frame)."""
    axis = wp.transform_vector(body_q[parent], axis_local)
    omega_child = wp.spatial_bottom(body_qd[child])
    omega_parent = wp.spatial_bottom(body_qd[parent])
    return wp.dot(omega_child - omega_parent, axis)


@wp.func
def joint_angle(body_q: wp.array(dtype=wp.transform), parent: int, child: int, axis_local: wp.vec3):
    """Relative rotation angle [rad] of child about the joint axis, in (-pi, pi]."""
    q_rel = wp.mul(wp.quat_inverse(wp.transform_get_rotation(body_q[parent])), wp.transform_get_rotation(body_q[child]))
    along = q_rel[0] * axis_local[0] + q_rel[1] * axis_local[1] + q_rel[2] * axis_local[2]
    # q and -q are one rotation: take the representative with w >= 0 so the angle lands in (-pi, pi].
    if q_rel[3] < 0.0:
        along = -along
    return 2.0 * wp.atan2(along, wp.abs(q_rel[3]))


@wp.func
def apply_couple(
    body_f: wp.array(dtype=wp.spatial_vector),
    body_q: wp.array(dtype=wp.transform),
    parent: int,
    child: int,
    axis_local: wp.vec3,
    torque: float,
):
    axis = wp.transform_vector(body_q[parent], axis_local)
    couple = axis * torque
    wp.atomic_add(body_f, child, wp.spatial_vector(wp.vec3(0.0), couple))
    wp.atomic_sub(body_f, parent, wp.spatial_vector(wp.vec3(0.0), couple))


@wp.kernel
def wheel_step(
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
    """PI wheel-speed loop (eq. wheel_speed_pi) with anti-windup, torque saturation and slew limit.

    ``command[w, command_offset + k]`` is the wheel speed reference [rad/s]; outputs (world_count, 2):
    the PI integral [rad], the applied torque [N·m] and the encoder (relative) wheel speed [rad/s].
    """
    w, k = wp.tid()
    parent = base_body[w]
    child = wheel_body[w, k]
    speed = joint_rate(body_q, body_qd, parent, child, axis_local)
    wheel_speed[w, k] = speed
    error = command[w, command_offset + k] - speed
    integral = integral_in[w, k]
    limit = torque_limit[k]
    candidate = kp[k] * error + ki[k] * (integral + error * dt)
    # Conditional integration: stop integrating while saturated and the error pushes further out.
    if wp.abs(candidate) < limit or candidate * error < 0.0:
        integral = integral + error * dt
    integral_out[w, k] = integral
    demand = wp.clamp(kp[k] * error + ki[k] * integral, -limit, limit)
    step = torque_rate_limit[k] * dt
    previous = torque_in[w, k]
    torque = wp.clamp(demand, previous - step, previous + step)
    torque_out[w, k] = torque
    apply_couple(body_f, body_q, parent, child, axis_local, torque)


@wp.kernel
def servo_step(
    command: wp.array2d(dtype=float),
    previous_command: wp.array2d(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    arm_body: wp.array2d(dtype=int),
    setpoint_in: wp.array2d(dtype=float),
    kp: wp.array(dtype=float),
    kd: wp.array(dtype=float),
    torque_limit: wp.array(dtype=float),
    speed_limit: wp.array2d(dtype=float),
    delay: wp.array(dtype=float),
    lower_limit: wp.array(dtype=float),
    upper_limit: wp.array(dtype=float),
    axis_local: wp.vec3,
    command_offset: int,
    time_since_command: float,
    dt: float,
    # outputs
    setpoint_out: wp.array2d(dtype=float),
    tilt: wp.array2d(dtype=float),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """Servo position loop: delayed reference -> slew-limited setpoint -> saturated PD torque.

    ``command[w, command_offset + k]`` is the tilt reference [rad]; ``speed_limit`` (world_count, 2)
    [rad/s] so it can be randomised per world. Outputs (world_count, 2): internal setpoint [rad],
    measured tilt [rad].
    """
    w, k = wp.tid()
    parent = base_body[w]
    child = arm_body[w, k]
    reference = delayed(
        previous_command[w, command_offset + k], command[w, command_offset + k], time_since_command, delay[k]
    )
    reference = wp.clamp(reference, lower_limit[k], upper_limit[k])
    setpoint = setpoint_in[w, k]
    step = speed_limit[w, k] * dt
    setpoint = setpoint + wp.clamp(reference - setpoint, -step, step)
    setpoint_out[w, k] = setpoint
    angle = joint_angle(body_q, parent, child, axis_local)
    rate = joint_rate(body_q, body_qd, parent, child, axis_local)
    tilt[w, k] = angle
    limit = torque_limit[k]
    torque = wp.clamp(kp[k] * (setpoint - angle) - kd[k] * rate, -limit, limit)
    apply_couple(body_f, body_q, parent, child, axis_local, torque)
