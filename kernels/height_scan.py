"""Terrain height scan: a yaw-aligned grid of downward rays around each robot (SPEC §2 observation).

Pure Warp. One thread per (world, ray).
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
    """The paper's single speed-aligned height, shape (world_count, 1) [m]: base height minus terrain
    height ``distance`` [m] ahead along the horizontal velocity, or along the heading below ``min_speed``
    [m/s]."""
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
