"""Geometric contact sensing against the terrain mesh: wheel contact flags and propeller strikes.

The robot has no contact force sensor, so the paper computed its wheel flags on hardware from pose and
a terrain map; dbee does the same in simulation (one code path for training and deployment): a wheel is
in contact when its sphere reaches within ``margin`` of the terrain. Pure Warp.
"""

import warp as wp


@wp.func
def distance_to_terrain(terrain: wp.uint64, point: wp.vec3, max_distance: float):
    """Unsigned distance [m] from ``point`` to the terrain mesh, ``max_distance`` if nothing is closer."""
    query = wp.mesh_query_point_no_sign(terrain, point, max_distance)
    if not query.result:
        return max_distance
    closest = wp.mesh_eval_position(terrain, query.face, query.u, query.v)
    return wp.length(point - closest)


@wp.func
def propeller_rim_point(hub: wp.vec3, radius: float, i: int, rim_points: int):
    """Rim point ``i`` of ``rim_points`` [m, arm frame], evenly spaced on a disc of ``radius`` [m] around ``hub``
    in the arm's x-y plane; the propeller points of both the strike check and the clearance penalty."""
    angle = 2.0 * wp.pi * float(i) / float(rim_points)
    return hub + wp.vec3(radius * wp.cos(angle), radius * wp.sin(angle), 0.0)


@wp.func
def touches_terrain(terrain: wp.uint64, point: wp.vec3, margin: float, ray_height: float):
    """True if ``point`` lies within ``margin`` [m] of the terrain or inside it. The terrain has no
    overhangs, so a point is inside when the surface straight above it (a downward ray cast from
    ``ray_height`` [m] above the point) lies higher than the point."""
    hit = wp.mesh_query_ray(terrain, point + wp.vec3(0.0, 0.0, ray_height), wp.vec3(0.0, 0.0, -1.0), ray_height)
    if hit.result:
        return True
    return distance_to_terrain(terrain, point, 2.0 * margin) <= margin


@wp.kernel
def wheel_contact(
    terrain: wp.uint64,
    body_q: wp.array(dtype=wp.transform),
    wheel_body: wp.array2d(dtype=int),
    wheel_radius: wp.array(dtype=float),
    restart: wp.array(dtype=bool),
    margin: float,
    history: int,
    # outputs
    contact_bits: wp.array2d(dtype=int),
    flag: wp.array2d(dtype=float),
):
    """Wheel contact flags, shape (world_count, 2): 1 if the wheel touched the terrain within the last
    ``history`` control steps. ``contact_bits`` holds each wheel's history (bit 0 = this step), updated
    in place; worlds with ``restart`` (a new episode) start a fresh history.

    A wheel touches when its centre lies within ``wheel_radius + margin`` [m] of the terrain surface.
    """
    w, k = wp.tid()
    centre = wp.transform_get_translation(body_q[wheel_body[w, k]])
    r = wheel_radius[k]
    touching = int(0)
    if distance_to_terrain(terrain, centre, r + 1.0) <= r + margin:
        touching = int(1)
    before = int(contact_bits[w, k])
    if restart[w]:
        before = 0
    bits = ((before << 1) | touching) & ((1 << history) - 1)
    contact_bits[w, k] = bits
    value = float(0.0)
    if bits != 0:
        value = 1.0
    flag[w, k] = value


@wp.kernel
def propeller_strike(
    terrain: wp.uint64,
    body_q: wp.array(dtype=wp.transform),
    arm_body: wp.array2d(dtype=int),
    rotor_position: wp.array(dtype=wp.vec3),
    propeller_radius: wp.array(dtype=float),
    rim_points: int,
    margin: float,
    ray_height: float,
    # outputs
    strike: wp.array(dtype=int),
):
    """``strike[w]`` = 1 if any of ``rim_points`` points on either propeller disc's rim, or its hub, lies
    within ``margin`` [m] of the terrain or inside it (the propeller/arm collision of SPEC's terminations),
    else 0; ``ray_height`` [m] as in :func:`touches_terrain`.
    The disc lies in its arm's x-y plane around ``rotor_position`` [m] (arm frame). One thread per world."""
    w = wp.tid()
    hit = int(0)
    for k in range(2):
        X = body_q[arm_body[w, k]]
        hub = rotor_position[k]
        r = propeller_radius[k]
        if touches_terrain(terrain, wp.transform_point(X, hub), margin, ray_height):
            hit = int(1)
        for i in range(rim_points):
            local = propeller_rim_point(hub, r, i, rim_points)
            if touches_terrain(terrain, wp.transform_point(X, local), margin, ray_height):
                hit = int(1)
    strike[w] = hit
