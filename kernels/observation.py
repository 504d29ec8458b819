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


@wp.kernel
def perturb_observation(
    exact: wp.array2d(dtype=float),
    restart: wp.array(dtype=bool),
    episode_step: wp.array(dtype=int),
    counter: wp.array(dtype=int),
    white: wp.array(dtype=float),
    bias_width: wp.array(dtype=float),
    seed: int,
    delay_max: int,
    # outputs
    history: wp.array3d(dtype=float),
    bias: wp.array2d(dtype=float),
    delay: wp.array(dtype=int),
    observed: wp.array2d(dtype=float),
):
    """What the policy reads: the observation ``exact`` (N, D) as it was ``delay[w]`` control periods ago, plus a
    per-episode ``bias`` (N, D) and a fresh uniform draw of half-width ``white`` (D,) [each value's unit]. One thread
    per (world, value). ``history`` (N, delay_max + 1, D) holds the last exact observations by ``episode_step``
    (mod delay_max + 1); a world of ``restart`` fills it with this step's, draws its bias in +-``bias_width`` (D,)
    and its delay in 0..``delay_max`` [control periods], so an episode never reads its predecessor's.
    ``counter`` (1,): the task's random stream index (advanced once per step by the caller)."""
    w, i = wp.tid()
    # Seed offsets (primes a million apart, 7919 per value) keep these streams apart from each other and from the
    # episode sampler's (seed) and the randomiser's (seed + 7919) on the same stream index.
    slots = delay_max + 1
    n = exact.shape[0]
    x = exact[w, i]
    stream = w + n * counter[0]
    d = int(0)
    if restart[w]:
        # One delay per world: every thread of world w seeds the same stream and takes its first draw.
        d = int(wp.randi(wp.rand_init(seed + 1000003, stream), 0, slots))
        if i == 0:
            delay[w] = d
        bias[w, i] = bias_width[i] * (2.0 * wp.randf(wp.rand_init(seed + 2000003 + 7919 * i, stream)) - 1.0)
        for k in range(slots):
            history[w, k, i] = x
    else:
        d = delay[w]
        history[w, episode_step[w] % slots, i] = x
    past = history[w, (episode_step[w] - d + slots) % slots, i]
    draw = wp.randf(wp.rand_init(seed + 3000017 + 7919 * i, stream))
    observed[w, i] = past + bias[w, i] + white[i] * (2.0 * draw - 1.0)
