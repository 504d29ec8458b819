"""Per-world reset on the device: finished worlds restart without a host round-trip. One thread per world."""

import warp as wp


@wp.kernel
def reset_worlds(
    mask: wp.array(dtype=bool),
    default_joint_q: wp.array(dtype=float),
    base_position: wp.array(dtype=wp.vec3),
    base_orientation: wp.array(dtype=wp.quat),
    q_start: wp.array(dtype=int),
    qd_start: wp.array(dtype=int),
    q_count: int,
    qd_count: int,
    # outputs
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    previous_command: wp.array2d(dtype=float),
    rotor_speed: wp.array2d(dtype=float),
    servo_setpoint: wp.array2d(dtype=float),
    wheel_integral: wp.array2d(dtype=float),
    wheel_torque: wp.array2d(dtype=float),
    wheel_speed: wp.array2d(dtype=float),
    tilt: wp.array2d(dtype=float),
    thrust: wp.array2d(dtype=float),
    energy: wp.array(dtype=float),
):
    """For each world with ``mask[w]``: default joint coordinates with the base at ``base_position[w]`` [m]
    and orientation ``base_orientation[w]`` (x, y, z, w)
    (the world's free joint comes first in its block of ``q_count`` coordinates), zero joint velocities,
    actuators at rest, energy 0 [J], command history cleared. Other worlds are not touched."""
    w = wp.tid()
    if not mask[w]:
        return
    q0 = q_start[w]
    for i in range(q_count):
        joint_q[q0 + i] = default_joint_q[q0 + i]
    p = base_position[w]
    joint_q[q0 + 0] = p[0]
    joint_q[q0 + 1] = p[1]
    joint_q[q0 + 2] = p[2]
    r = base_orientation[w]
    for i in range(4):
        joint_q[q0 + 3 + i] = r[i]
    for i in range(qd_count):
        joint_qd[qd_start[w] + i] = 0.0
    for c in range(previous_command.shape[1]):
        previous_command[w, c] = 0.0
    for k in range(2):
        rotor_speed[w, k] = 0.0
        servo_setpoint[w, k] = 0.0
        wheel_integral[w, k] = 0.0
        wheel_torque[w, k] = 0.0
        wheel_speed[w, k] = 0.0  # the sensed values too: the new episode's first observation reads them
        tilt[w, k] = 0.0
        thrust[w, k] = 0.0
    energy[w] = 0.0
