"""Episode starts on the device (SPEC §2): terrain and distance curricula, spawn and goal sampling, and
domain randomisation written into the model's per-world arrays. Pure Warp. One thread per world.
"""

import warp as wp
from dbee.kernels.reward import GOAL, NON_FINITE, RUNNING


@wp.func
def uniform_factor(u: float, spread: float):
    """1 + spread * (2u - 1): a multiplicative factor uniform in [1 - spread, 1 + spread] for u uniform in [0, 1).

    It takes the sample, not the generator: a ``wp.func`` gets its arguments by value, so ``wp.randf(state)``
    inside it would not advance the caller's state, and every call of one thread would return the same
    number (until 2026-12-22 it did: one factor for every body, the friction, both rotors and both servos of
    a world). Call it as ``uniform_factor(wp.randf(state), spread)`` in the kernel."""
    return 1.0 + spread * (2.0 * u - 1.0)


@wp.kernel
def advance_counter(
    # outputs
    counter: wp.array(dtype=int),
):
    """Advance the random-stream counter once per control step (keeps graph replays drawing fresh numbers)."""
    counter[0] = counter[0] + 1


@wp.kernel
def sample_episode(
    mask: wp.array(dtype=bool),
    reason: wp.array(dtype=int),
    body_q: wp.array(dtype=wp.transform),
    base_body: wp.array(dtype=int),
    goal_in: wp.array(dtype=wp.vec3),
    start_distance_in: wp.array(dtype=float),
    tile_origins: wp.array2d(dtype=wp.vec3),
    counter: wp.array(dtype=int),
    seed: int,
    terrain_curriculum: int,
    spawn_half_width: float,
    rest_height: float,
    random_yaw: int,
    goal_heading: float,
    goal_distance: float,
    distance_min: float,
    distance_scale: float,
    goal_extent: float,
    # outputs
    level: wp.array(dtype=int),
    variation: wp.array(dtype=int),
    episode_count: wp.array(dtype=int),
    episode_step: wp.array(dtype=int),
    tile_origin: wp.array(dtype=wp.vec3),
    spawn_position: wp.array(dtype=wp.vec3),
    spawn_orientation: wp.array(dtype=wp.quat),
    goal: wp.array(dtype=wp.vec3),
    start_distance: wp.array(dtype=float),
):
    """Start a new episode in every world with ``mask[w]``; other worlds are not touched.

    Terrain curriculum (``terrain_curriculum`` 1, over ``tile_origins`` (levels, variations) [m]): a world
    that reached its goal moves one level up (past the top: a random level), one that ended farther than
    half its start distance from the goal moves one level down; non-finite endings keep their level.
    Spawn: uniform within ``spawn_half_width`` [m] of the tile origin, ``rest_height`` [m] above it, yaw
    uniform (``random_yaw`` 1) or towards the goal. Goal: at ``goal_distance`` [m] if positive, else
    uniform in [distance_min, distance_scale * exp(-1 / (k + 1))] with k the world's finished episodes
    (the paper's curriculum); heading ``goal_heading`` [rad] if finite, else uniform; the goal is pulled
    in to lie within ``goal_extent`` [m] (max norm) of the tile origin, so it stays on the tile.
    """
    w = wp.tid()
    if not mask[w]:
        return
    state = wp.rand_init(seed, w + mask.shape[0] * counter[0])
    levels = tile_origins.shape[0]
    lv = int(level[w])
    why = reason[w]
    if terrain_curriculum != 0 and why != RUNNING and why != NON_FINITE:
        p = wp.transform_get_translation(body_q[base_body[w]])
        g = goal_in[w]
        left = wp.length(wp.vec2(p[0] - g[0], p[1] - g[1]))
        if why == GOAL:
            lv = lv + 1
            if lv >= levels:
                lv = int(wp.randi(state, 0, levels))
        elif left > 0.5 * start_distance_in[w]:
            lv = wp.max(lv - 1, 0)
    level[w] = lv
    var = int(wp.randi(state, 0, tile_origins.shape[1]))
    variation[w] = var
    o = tile_origins[lv, var]
    tile_origin[w] = o
    k = int(episode_count[w])
    if why != RUNNING:
        k = k + 1
    episode_count[w] = k
    episode_step[w] = 0

    sx = o[0] + spawn_half_width * (2.0 * wp.randf(state) - 1.0)
    sy = o[1] + spawn_half_width * (2.0 * wp.randf(state) - 1.0)
    spawn_position[w] = wp.vec3(sx, sy, o[2] + rest_height)

    heading = float(goal_heading)
    if not wp.isfinite(heading):
        heading = 2.0 * wp.pi * wp.randf(state) - wp.pi
    distance = float(goal_distance)
    if distance <= 0.0:
        upper = wp.max(distance_scale * wp.exp(-1.0 / (float(k) + 1.0)), distance_min)
        distance = distance_min + (upper - distance_min) * wp.randf(state)
    gx = sx + distance * wp.cos(heading)
    gy = sy + distance * wp.sin(heading)
    # Pull the goal back along its ray until it lies on the tile.
    reach = wp.max(wp.abs(gx - o[0]), wp.abs(gy - o[1]))
    if reach > goal_extent:
        lo = float(0.0)
        hi = float(distance)
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            mx = sx + mid * wp.cos(heading)
            my = sy + mid * wp.sin(heading)
            if wp.max(wp.abs(mx - o[0]), wp.abs(my - o[1])) > goal_extent:
                hi = mid
            else:
                lo = mid
        distance = lo
        gx = sx + distance * wp.cos(heading)
        gy = sy + distance * wp.sin(heading)
    goal[w] = wp.vec3(gx, gy, o[2])
    start_distance[w] = distance

    yaw = float(heading)
    if random_yaw != 0:
        yaw = 2.0 * wp.pi * wp.randf(state) - wp.pi
    spawn_orientation[w] = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)


@wp.kernel
def randomize_world(
    mask: wp.array(dtype=bool),
    counter: wp.array(dtype=int),
    world_bodies: wp.array2d(dtype=int),
    world_shapes: wp.array2d(dtype=int),
    nominal_mass: wp.array(dtype=float),
    nominal_inertia: wp.array(dtype=wp.mat33),
    nominal_friction: wp.array(dtype=float),
    nominal_servo_speed_limit: wp.array(dtype=float),
    seed: int,
    spread: float,
    # outputs
    body_mass: wp.array(dtype=float),
    body_inv_mass: wp.array(dtype=float),
    body_inertia: wp.array(dtype=wp.mat33),
    body_inv_inertia: wp.array(dtype=wp.mat33),
    shape_friction: wp.array(dtype=float),
    thrust_scale: wp.array2d(dtype=float),
    servo_speed_limit: wp.array2d(dtype=float),
):
    """Domain randomisation for every world with ``mask[w]``: each body's mass [kg] and inertia [kg m^2]
    scaled by one factor in [1 - spread, 1 + spread] (radius of gyration kept), the robot shapes' friction
    [-] by one factor per world, each rotor's thrust scale and each servo's speed limit [rad/s] by their
    own. Nominal values are indexed like the model arrays (body, shape) and per side (servo)."""
    w = wp.tid()
    if not mask[w]:
        return
    # A separate stream from sample_episode's (offset by one world count).
    state = wp.rand_init(seed + 7919, w + mask.shape[0] * counter[0])
    for j in range(world_bodies.shape[1]):
        b = world_bodies[w, j]
        f = uniform_factor(wp.randf(state), spread)
        m = nominal_mass[b] * f
        inertia = nominal_inertia[b] * f
        body_mass[b] = m
        body_inv_mass[b] = 1.0 / m
        body_inertia[b] = inertia
        body_inv_inertia[b] = wp.inverse(inertia)
    f_mu = uniform_factor(wp.randf(state), spread)
    for j in range(world_shapes.shape[1]):
        s = world_shapes[w, j]
        shape_friction[s] = nominal_friction[s] * f_mu
    for k in range(2):
        thrust_scale[w, k] = uniform_factor(wp.randf(state), spread)
        servo_speed_limit[w, k] = nominal_servo_speed_limit[k] * uniform_factor(wp.randf(state), spread)
