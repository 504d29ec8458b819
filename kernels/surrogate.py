"""A differentiable surrogate of the stair task's reward (kernels/reward.py) for the gradient path. Pure Warp.

Same terms, weights and order as ``task_reward`` (align, target, energy, heading, tilt, speed, terminal);
what differs, and why, term by term:

- align: ``(v . d) / max(|v_xy|, align_speed)``, the same value as the task's
  ``(v . d) / |v_xy| * clamp(|v_xy| / align_speed, 0, 1)`` but without its ``|v_xy| > 1e-6`` branch and
  the 0/0 in its adjoint at rest.
- target: ``exp(-d^2 / sigma^2)`` from d^2 directly (same value; no sqrt adjoint at the goal); or, with
  ``target_form`` TARGET_PROGRESS, the task's progress form ``clamp((d_before - d) / progress_step, -1, 1)``
  with d_before from ``body_q_before`` (the pose the control step started from; the task takes it from its
  previous step, which is the same pose), d smoothed as ``sqrt(d^2 + 1e-12)``.
- energy, heading, speed: as the task (``max``/``abs`` have subgradients; the speed hinge is squared).
- tilt: ``sqrt|g|`` (infinite slope at upright, where the robot spends its time) is replaced by
  ``(g^2 + eps^2)^(1/4) - sqrt(eps)``: 0 and flat at g = 0, within ``sqrt(eps)`` of ``sqrt|g|`` elsewhere.
- terminal: the task's goal bonus ``terminal_reward * [d < goal_radius]`` (a step in d, zero gradient) is
  the smooth proximity bonus ``terminal_reward * sigmoid((goal_radius - d) / width)``. The collision
  penalty (a step in the propeller-terrain distance) becomes the smooth clearance penalty of
  :func:`propeller_clearance`, launched after this kernel into the same rewards; the out-of-bounds penalty is
  left out (bounds 3 m / 10 m away), and no episode ends: the caller's horizon is fixed.
"""

import warp as wp
from dbee.kernels.contact import distance_to_terrain, propeller_rim_point
from dbee.kernels.reward import TARGET_PROGRESS

SURROGATE_TERM_COUNT = 7


@wp.func
def smooth_sqrt_abs(x: float, eps: float):
    """``sqrt|x|`` made C^1: ``(x^2 + eps^2)^(1/4) - sqrt(eps)``; 0 with zero slope at x = 0."""
    return wp.pow(x * x + eps * eps, 0.25) - wp.sqrt(eps)


@wp.kernel
def surrogate_reward(
    body_q: wp.array(dtype=wp.transform),
    body_q_before: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    goal: wp.array(dtype=wp.vec3),
    start_distance: wp.array(dtype=float),
    goal_command: wp.array2d(dtype=float),
    energy: wp.array(dtype=float),
    energy_before: wp.array(dtype=float),
    weights: wp.array(dtype=float),
    step: int,
    goal_radius: float,
    terminal_reward: float,
    proximity_width: float,
    align_speed: float,
    energy_scale: float,
    speed_limit: float,
    tilt_gain_x: float,
    tilt_gain_y: float,
    tilt_eps: float,
    target_form: int,
    progress_step: float,
    # outputs
    rewards: wp.array2d(dtype=float),
):
    """``rewards[step, w]`` [-]: the weighted surrogate reward of control step ``step`` for world w.

    ``rewards`` has shape (steps, world_count); ``goal`` (N,) [m]; ``start_distance`` (N,) [m] is sigma of
    the target term; ``goal_command`` (N, 3) = (d_x^B, d_y^B, sin alpha) of the current pose;
    ``energy - energy_before`` [J] is this step's electrical energy; ``weights`` (7,) in term order;
    ``proximity_width`` [m] the sigmoid width of the goal bonus; ``tilt_eps`` [-] the tilt smoothing;
    ``body_q_before`` the bodies' poses at the control step's start (read by the progress form only);
    ``target_form`` TARGET_LEVEL or TARGET_PROGRESS (kernels/reward.py); ``progress_step`` [m] the distance
    per step that earns the progress form 1.
    """
    w = wp.tid()
    X = body_q[base_body[w]]
    V = body_qd[base_body[w]]
    q = wp.transform_get_rotation(X)
    p = wp.transform_get_translation(X)
    v_body = wp.quat_rotate_inv(q, wp.spatial_top(V))
    gravity = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))

    vx = v_body[0]
    vy = v_body[1]
    v_xy = wp.sqrt(vx * vx + vy * vy + 1.0e-12)
    align = (vx * goal_command[w, 0] + vy * goal_command[w, 1]) / wp.max(v_xy, align_speed)
    g = goal[w]
    dx = p[0] - g[0]
    dy = p[1] - g[1]
    distance_sq = dx * dx + dy * dy
    target = float(0.0)
    if target_form == TARGET_PROGRESS:
        before = wp.transform_get_translation(body_q_before[base_body[w]])
        bx = before[0] - g[0]
        by = before[1] - g[1]
        distance_before = wp.sqrt(bx * bx + by * by + 1.0e-12)
        target = wp.clamp((distance_before - wp.sqrt(distance_sq + 1.0e-12)) / progress_step, -1.0, 1.0)
    else:
        sigma = wp.max(start_distance[w], 1.0e-3)
        target = wp.exp(-distance_sq / (sigma * sigma))
    step_energy = wp.max(energy[w] - energy_before[w], 0.0)
    energy_term = wp.exp(-step_energy / energy_scale) - 1.0
    heading = -wp.abs(goal_command[w, 2])
    tilt = (
        wp.exp(
            -tilt_gain_x * smooth_sqrt_abs(gravity[0], tilt_eps) - tilt_gain_y * smooth_sqrt_abs(gravity[1], tilt_eps)
        )
        - 1.0
    )
    excess = wp.max(0.0, wp.length(v_body) - speed_limit)
    speed = wp.exp(-excess * excess) - 1.0
    distance = wp.sqrt(distance_sq + 1.0e-12)
    terminal = terminal_reward / (1.0 + wp.exp(-(goal_radius - distance) / proximity_width))

    rewards[step, w] = (
        weights[0] * align
        + weights[1] * target
        + weights[2] * energy_term
        + weights[3] * heading
        + weights[4] * tilt
        + weights[5] * speed
        + weights[6] * terminal
    )


@wp.kernel
def propeller_clearance(
    terrain: wp.uint64,
    body_q: wp.array(dtype=wp.transform),
    arm_body: wp.array2d(dtype=int),
    rotor_position: wp.array(dtype=wp.vec3),
    propeller_radius: wp.array(dtype=float),
    step: int,
    rim_points: int,
    margin: float,
    width: float,
    penalty: float,
    # outputs
    rewards: wp.array2d(dtype=float),
):
    """Adds ``penalty * sigmoid((margin - d) / width)`` [-] to ``rewards[step, w]`` for each propeller point:
    the hub and ``rim_points`` points on the rim of each disc (as :func:`dbee.kernels.contact.propeller_strike`
    places them), d [m] the point's distance to the terrain mesh.

    The smooth stand-in for the task's collision penalty (``penalty`` < 0, the weighted -10): a step at
    d = ``margin`` becomes a sigmoid of width ``width`` [m], so the gradient pushes a propeller away from the
    terrain while it is within a few widths of it (distances beyond ``margin + 12 width`` count as far). Summed
    over points, not a minimum: a loop-carried minimum has no reliable adjoint, and a disc edge-on to a surface
    brings one to three points close, as a real strike does. One thread per (world, propeller point), shape
    (world_count, 2 * (rim_points + 1)).
    """
    w, j = wp.tid()
    per_disc = rim_points + 1
    k = j / per_disc
    i = j - k * per_disc
    local = rotor_position[k]  # i == rim_points: the hub
    if i < rim_points:
        local = propeller_rim_point(local, propeller_radius[k], i, rim_points)
    point = wp.transform_point(body_q[arm_body[w, k]], local)
    d = distance_to_terrain(terrain, point, margin + 12.0 * width)
    wp.atomic_add(rewards, step, w, penalty / (1.0 + wp.exp(-(margin - d) / width)))
