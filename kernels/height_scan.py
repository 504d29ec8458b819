"""Terrain height scan: a yaw-aligned grid of downward rays around each robot (SPEC §2 observation), and the
single terrain value of the paper's 23-value observation: the scan point best aligned with the velocity (the
paper's rule, :func:`height_aligned`) or one fixed ray ahead (dbee's earlier choice, :func:`height_ahead`).

Pure Warp. One thread per (world, ray), or per world for the single value.
"""

import warp as wp


@wp.kernel
def height_scan(
    terrain: wp.uint64,
    body_q: wp.array(dtype=wp.transform),
    base_body: wp.array(dtype=int),
    ray_offsets: wp.array(dtype=wp.vec2),
    ray_start_height: float,
    max_distance: float,
    miss_value: float,
    # outputs
    scan: wp.array2d(dtype=float),
):
    """``scan[w, i]`` = base height minus terrain height [m] under ray i, shape (world_count, ray_count).

    Ray i starts ``ray_start_height`` [m] above the base at the base's position plus ``ray_offsets[i]``
    [m] rotated by the base's yaw only (roll and pitch do not tilt the grid), and points straight down.
    A ray that hits nothing within ``max_distance`` [m] reports ``miss_value``.
    """
    w, i = wp.tid()
    X = body_q[base_body[w]]
    p = wp.transform_get_translation(X)
    heading = wp.quat_rotate(wp.transform_get_rotation(X), wp.vec3(1.0, 0.0, 0.0))
    yaw = wp.atan2(heading[1], heading[0])
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    o = ray_offsets[i]
    origin = wp.vec3(p[0] + c * o[0] - s * o[1], p[1] + s * o[0] + c * o[1], p[2] + ray_start_height)
    hit = wp.mesh_query_ray(terrain, origin, wp.vec3(0.0, 0.0, -1.0), max_distance)
    value = miss_value
    if hit.result:
        value = p[2] - (origin[2] - hit.t)
    scan[w, i] = value


@wp.kernel
def height_ahead(
    terrain: wp.uint64,
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    distance: float,
    min_speed: float,
    ray_start_height: float,
    max_distance: float,
    miss_value: float,
    # outputs
    value: wp.array2d(dtype=float),
):
    """dbee's earlier single terrain value (``HeightScanConfig.ahead_rule = "fixed_ray"``), shape (world_count, 1)
    [m]: base height minus terrain height ``distance`` [m] ahead along the horizontal world-frame velocity, or
    along the heading below ``min_speed`` [m/s]. Not the paper's rule (:func:`height_aligned` is)."""
    w = wp.tid()
    b = base_body[w]
    X = body_q[b]
    p = wp.transform_get_translation(X)
    v = wp.spatial_top(body_qd[b])
    direction = wp.vec3(v[0], v[1], 0.0)
    if wp.length(direction) < min_speed:
        heading = wp.quat_rotate(wp.transform_get_rotation(X), wp.vec3(1.0, 0.0, 0.0))
        direction = wp.vec3(heading[0], heading[1], 0.0)
    direction = wp.normalize(direction)
    origin = wp.vec3(p[0] + distance * direction[0], p[1] + distance * direction[1], p[2] + ray_start_height)
    hit = wp.mesh_query_ray(terrain, origin, wp.vec3(0.0, 0.0, -1.0), max_distance)
    out = miss_value
    if hit.result:
        out = p[2] - (origin[2] - hit.t)
    value[w, 0] = out


# [-] cosines closer than this are a tie: exact ties (two rays on one line from the base, or mirror images about
# the direction) differ by float32 rounding, ~1e-7, which would otherwise pick between them at random.
ALIGNMENT_TIE = wp.constant(1.0e-6)


@wp.func
def aligned_ray(ray_offsets: wp.array(dtype=wp.vec2), direction: wp.vec2):
    """Index j* of the scan point best aligned with the unit planar ``direction``: the paper's
    argmax_j direction . p_j / |p_j| over the ray offsets p_j [m] (yaw frame). On a tie (within ALIGNMENT_TIE) the
    first ray in the layout's order wins (row-major from rear-right, as numpy's argmax), so along a line of rays the
    nearest; rays at the origin are skipped (no direction). -1 if every ray is at the origin."""
    best = int(-1)
    best_cos = float(-2.0)
    for j in range(ray_offsets.shape[0]):
        o = ray_offsets[j]
        norm = wp.length(o)
        if norm > 0.0:
            c = wp.dot(direction, o) / norm
            if c > best_cos + ALIGNMENT_TIE:
                best_cos = c
                best = j
    return best


@wp.kernel
def height_aligned(
    terrain: wp.uint64,
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    ray_offsets: wp.array(dtype=wp.vec2),
    min_speed: float,
    ray_start_height: float,
    max_distance: float,
    miss_value: float,
    # outputs
    value: wp.array2d(dtype=float),
):
    """The paper's single speed-aligned terrain value, shape (world_count, 1) [m]: base height minus terrain
    height at scan point j* = argmax_j v_hat . p_j / |p_j| (its commented-out observation text), v_hat the unit
    planar body-frame velocity (v_x^B, v_y^B) / |.|, p_j the scan's ``ray_offsets`` [m] (the grid of
    :func:`height_scan`, yaw-aligned: the body's planar axes when it is level). Below ``min_speed`` [m/s] v_hat
    is undefined (0/0), and the body's +x (the heading) stands in. The ray is the scan's ray j*: same origin,
    ``ray_start_height`` [m] above the base, ``max_distance`` [m], ``miss_value`` [m] off the terrain."""
    w = wp.tid()
    b = base_body[w]
    X = body_q[b]
    p = wp.transform_get_translation(X)
    q = wp.transform_get_rotation(X)
    v = wp.quat_rotate_inv(q, wp.spatial_top(body_qd[b]))
    direction = wp.vec2(v[0], v[1])
    if wp.length(direction) < min_speed:
        direction = wp.vec2(1.0, 0.0)
    j = aligned_ray(ray_offsets, wp.normalize(direction))
    out = miss_value
    if j >= 0:
        heading = wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0))
        yaw = wp.atan2(heading[1], heading[0])
        c = wp.cos(yaw)
        s = wp.sin(yaw)
        o = ray_offsets[j]
        origin = wp.vec3(p[0] + c * o[0] - s * o[1], p[1] + s * o[0] + c * o[1], p[2] + ray_start_height)
        hit = wp.mesh_query_ray(terrain, origin, wp.vec3(0.0, 0.0, -1.0), max_distance)
        if hit.result:
            out = p[2] - (origin[2] - hit.t)
    value[w, 0] = out
