"""The stair task's reward terms and terminations (SPEC §2, paper Table tab:rewards). Pure Warp.

Terms, in the order of ``TERM_COUNT`` columns: align, target, energy, heading, tilt, speed, terminal.
Each dense term lies in [-1, 0] or [0, 1] before weighting; the reward is their weighted sum per control
step (not scaled by the control period).
"""

import warp as wp

TERM_COUNT = 7
# Episode end reasons written to ``reason``; dbee.tasks.stair names them.
RUNNING, GOAL, COLLISION, OUT_OF_BOUNDS, TIMEOUT, NON_FINITE = 0, 1, 2, 3, 4, 5
# Forms of the target term (``target_form``): SPEC's level exp(-d^2/sigma^2), or progress towards the goal.
TARGET_LEVEL, TARGET_PROGRESS = 0, 1
END_REASONS = ("running", "goal", "collision", "out_of_bounds", "timeout", "non_finite")  # indexed by reason


@wp.func
def all_finite(X: wp.transform, V: wp.spatial_vector):
    return (
        wp.isfinite(wp.transform_get_translation(X))
        and wp.isfinite(wp.transform_get_rotation(X))
        and wp.isfinite(wp.spatial_top(V))
        and wp.isfinite(wp.spatial_bottom(V))
    )


@wp.kernel
def task_reward(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    goal: wp.array(dtype=wp.vec3),
    tile_origin: wp.array(dtype=wp.vec3),
    start_distance: wp.array(dtype=float),
    goal_command: wp.array2d(dtype=float),
    energy: wp.array(dtype=float),
    energy_before: wp.array(dtype=float),
    distance_before: wp.array(dtype=float),
    strike: wp.array(dtype=int),
    episode_step_in: wp.array(dtype=int),
    weights: wp.array(dtype=float),
    max_episode_steps: int,
    goal_radius: float,
    out_of_bounds_height: float,
    out_of_bounds_extent: float,
    terminal_reward: float,
    align_speed: float,
    energy_scale: float,
    speed_limit: float,
    tilt_gain_x: float,
    tilt_gain_y: float,
    target_form: int,
    progress_step: float,
    # outputs
    reward: wp.array(dtype=float),
    terms: wp.array2d(dtype=float),
    reason: wp.array(dtype=int),
    done: wp.array(dtype=bool),
    time_out: wp.array(dtype=bool),
    episode_step_out: wp.array(dtype=int),
    distance_out: wp.array(dtype=float),
):
    """Reward [-] of this control step per world, shape (world_count,), its unweighted ``terms``
    (world_count, 7), and the episode end: ``reason`` (0 running, 1 goal, 2 propeller collision, 3 out of
    bounds, 4 timeout, 5 non-finite state), ``done`` and ``time_out`` (timeouts only, for bootstrapping).

    ``energy - energy_before`` [J] is this step's electrical energy E_t; ``goal_command`` holds
    (d_x^B, d_y^B, sin alpha) of the current pose; ``start_distance`` [m] is sigma of the target term.

    Target term: ``target_form`` TARGET_LEVEL is SPEC's exp(-d^2/sigma^2), paid every step (an episode that
    lingers near the goal collects it longer); TARGET_PROGRESS is the planar distance gained this step over
    ``progress_step`` [m], clipped to [-1, 1], whose episode sum is the distance covered over ``progress_step``
    however long it takes (``distance_before`` [m]: the distance after the previous step; at an episode's
    first step the spawn's ``start_distance``). ``distance_out`` [m] is this step's planar distance to the goal.
    """
    w = wp.tid()
    X = body_q[base_body[w]]
    V = body_qd[base_body[w]]
    step = episode_step_in[w] + 1
    episode_step_out[w] = step
    if not all_finite(X, V):
        distance_out[w] = start_distance[w]
        for i in range(TERM_COUNT):
            terms[w, i] = 0.0
        reward[w] = 0.0
        reason[w] = NON_FINITE
        done[w] = True
        time_out[w] = False
        return
    q = wp.transform_get_rotation(X)
    p = wp.transform_get_translation(X)
    v_body = wp.quat_rotate_inv(q, wp.spatial_top(V))
    gravity = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))

    # align: cosine between body-frame horizontal velocity and goal direction, scaled by speed.
    vx = v_body[0]
    vy = v_body[1]
    v_xy = wp.sqrt(vx * vx + vy * vy)
    align = float(0.0)
    if v_xy > 1.0e-6:
        align = (vx * goal_command[w, 0] + vy * goal_command[w, 1]) / v_xy * wp.clamp(v_xy / align_speed, 0.0, 1.0)
    g = goal[w]
    dx = p[0] - g[0]
    dy = p[1] - g[1]
    distance = wp.sqrt(dx * dx + dy * dy)
    distance_out[w] = distance
    target = float(0.0)
    if target_form == TARGET_PROGRESS:
        previous = distance_before[w]
        if step == 1:
            previous = start_distance[w]
        target = wp.clamp((previous - distance) / progress_step, -1.0, 1.0)
    else:
        sigma = wp.max(start_distance[w], 1.0e-3)
        target = wp.exp(-(distance * distance) / (sigma * sigma))
    step_energy = wp.max(energy[w] - energy_before[w], 0.0)
    energy_term = wp.exp(-step_energy / energy_scale) - 1.0
    heading = -wp.abs(goal_command[w, 2])
    tilt = wp.exp(-tilt_gain_x * wp.sqrt(wp.abs(gravity[0])) - tilt_gain_y * wp.sqrt(wp.abs(gravity[1]))) - 1.0
    excess = wp.max(0.0, wp.length(v_body) - speed_limit)
    speed = wp.exp(-excess * excess) - 1.0

    why = int(RUNNING)
    terminal = float(0.0)
    o = tile_origin[w]
    if distance < goal_radius:
        why = GOAL
        terminal = terminal_reward
    elif strike[w] != 0:
        why = COLLISION
        terminal = -terminal_reward
    elif (
        p[2] > out_of_bounds_height
        or wp.abs(p[0] - o[0]) > out_of_bounds_extent
        or wp.abs(p[1] - o[1]) > out_of_bounds_extent
    ):
        why = OUT_OF_BOUNDS
        terminal = -terminal_reward
    elif step >= max_episode_steps:
        why = TIMEOUT

    terms[w, 0] = align
    terms[w, 1] = target
    terms[w, 2] = energy_term
    terms[w, 3] = heading
    terms[w, 4] = tilt
    terms[w, 5] = speed
    terms[w, 6] = terminal
    total = float(0.0)
    for i in range(TERM_COUNT):
        total += weights[i] * terms[w, i]
    reward[w] = total
    reason[w] = why
    done[w] = why != RUNNING
    time_out[w] = why == TIMEOUT
