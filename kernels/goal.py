"""Goal command (SPEC §2): body-frame unit direction to the goal and the heading command. One thread per world."""

import warp as wp


@wp.func
def goal_direction_body(X: wp.transform, goal: wp.vec3, eps: float):
    """Unit horizontal direction to ``goal`` rotated into the base's yaw frame, (d_x^B, d_y^B)."""
    p = wp.transform_get_translation(X)
    d = wp.vec3(goal[0] - p[0], goal[1] - p[1], 0.0)
    d = d / (wp.length(d) + eps)
    heading = wp.quat_rotate(wp.transform_get_rotation(X), wp.vec3(1.0, 0.0, 0.0))
    yaw = wp.atan2(heading[1], heading[0])
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec2(c * d[0] + s * d[1], -s * d[0] + c * d[1])


@wp.kernel
def goal_command(
    body_q: wp.array(dtype=wp.transform),
    base_body: wp.array(dtype=int),
    goal: wp.array(dtype=wp.vec3),
    eps: float,
    # outputs
    command: wp.array2d(dtype=float),
):
    """``command[w] = (d_x^B, d_y^B, sin(alpha))``, shape (world_count, 3), alpha = atan2(d_y^B, d_x^B).

    SPEC's decision: the paper writes atan2(d_x^B, d_y^B) but says alpha is zero when the robot faces the
    goal; only atan2(d_y^B, d_x^B) is, so that is used. ``eps`` [m] keeps the direction finite at the goal.
    """
    w = wp.tid()
    d = goal_direction_body(body_q[base_body[w]], goal[w], eps)
    alpha = wp.atan2(d[1], d[0])
    command[w, 0] = d[0]
    command[w, 1] = d[1]
    command[w, 2] = wp.sin(alpha)
