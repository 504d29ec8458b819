"""Observation assembly (SPEC §2), in the order dbee.observation.ObservationLayout declares. Pure Warp.

Layout: wheel speeds (2), base linear velocity in the body frame (3), base angular velocity in the body
frame (3), projected gravity (3), wheel contact flags (2), goal command (3), terrain heights (the 6x6
scan, or the one value ahead), previous action (6). One thread per world. Wheel speeds and the base's
velocities are clamped to their sensor ranges (dbee.observation.ObservationLimits says why); NaN stays NaN,
so the callers' finiteness checks still see a blown-up state.
"""

import warp as wp


@wp.func
def saturate(x: float, limit: float):
    """``x`` clamped to [-limit, limit]; NaN passes through (both comparisons are false)."""
    y = x
    if x > limit:
        y = limit
    elif x < -limit:
        y = -limit
    return y


@wp.kernel
def assemble_observation(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    wheel_speed: wp.array2d(dtype=float),
    wheel_contact: wp.array2d(dtype=float),
    goal_command: wp.array2d(dtype=float),
    terrain_heights: wp.array2d(dtype=float),
    previous_action: wp.array2d(dtype=float),
    wheel_speed_limit: float,
    linear_speed_limit: float,
    angular_speed_limit: float,
    # outputs
    observation: wp.array2d(dtype=float),
):
    """``observation`` (world_count, 2+3+3+3+2+3+H+6), H = terrain_heights.shape[1]; SI units as the layout.
    Limits: [rad/s] wheel speed, [m/s] and [rad/s] the base's linear and angular velocity components."""
    w = wp.tid()
    X = body_q[base_body[w]]
    V = body_qd[base_body[w]]
    q = wp.transform_get_rotation(X)
    v = wp.quat_rotate_inv(q, wp.spatial_top(V))
    omega = wp.quat_rotate_inv(q, wp.spatial_bottom(V))
    gravity = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    observation[w, 0] = saturate(wheel_speed[w, 0], wheel_speed_limit)
    observation[w, 1] = saturate(wheel_speed[w, 1], wheel_speed_limit)
    for i in range(3):
        observation[w, 2 + i] = saturate(v[i], linear_speed_limit)
        observation[w, 5 + i] = saturate(omega[i], angular_speed_limit)
        observation[w, 8 + i] = gravity[i]
        observation[w, 13 + i] = goal_command[w, i]
    observation[w, 11] = wheel_contact[w, 0]
    observation[w, 12] = wheel_contact[w, 1]
    h = terrain_heights.shape[1]
    for i in range(h):
        observation[w, 16 + i] = terrain_heights[w, i]
    for i in range(6):
        observation[w, 16 + h + i] = previous_action[w, i]
