"""Geometric contact sensing against the terrain mesh: wheel contact flags and propeller strikes.

The paper's contact flags are a force test in its simulator (its commented-out definition: the contact
force's largest magnitude over a short history above 1 N); on hardware it says only that its height map was
computed "from the robot states and the known terrain", nothing of the flags. The robot has no contact force
sensor, so dbee computes the flags geometrically, from pose and the known terrain, in simulation as it would
on the robot (one code path for training and deployment): a wheel is in contact when its sphere reaches within
``margin`` of the terrain. The asymmetric-contact failure (the paper's second failure mode: one wheel on the
upper platform, the other below) is judged from the terrain height under each wheel. Pure Warp.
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


@wp.func
def terrain_height_below(terrain: wp.uint64, point: wp.vec3, ray_height: float, max_distance: float):
    """World z [m] of the terrain surface straight below ``point`` (a downward ray cast from ``ray_height`` [m]
    above it, so a point sunk into the terrain by less than that still finds the surface it is in), NaN where the
    ray finds nothing within ``max_distance`` [m] (off the tile)."""
    origin = point + wp.vec3(0.0, 0.0, ray_height)
    hit = wp.mesh_query_ray(terrain, origin, wp.vec3(0.0, 0.0, -1.0), max_distance)
    out = wp.nan
    if hit.result:
        out = origin[2] - hit.t
    return out


@wp.func
def is_asymmetric(height_left: float, height_right: float, threshold: float):
    """True if the terrain under the two wheels, ``height_left`` and ``height_right`` [m], differs by more than
    ``threshold`` [m]; False where either is NaN (a wheel off the tile) or the threshold is not finite."""
    return wp.abs(height_left - height_right) > threshold


@wp.kernel
def wheel_ground_height(
    terrain: wp.uint64,
    body_q: wp.array(dtype=wp.transform),
    wheel_body: wp.array2d(dtype=int),
    ray_height: float,
    max_distance: float,
    # outputs
    ground: wp.array2d(dtype=float),
):
    """``ground[w, k]`` [m]: world z of the terrain straight below wheel k's centre, shape (world_count, 2); NaN
    off the tile. Below the centre, not at the contact point: a wheel pressed against a riser touches the
    riser's face or edge but stands on the lower tread, which is what the asymmetry test asks. One thread per
    (world, wheel)."""
    w, k = wp.tid()
    centre = wp.transform_get_translation(body_q[wheel_body[w, k]])
    ground[w, k] = terrain_height_below(terrain, centre, ray_height, max_distance)


@wp.kernel
def wheel_riser_rise(
    terrain: wp.uint64,
    body_q: wp.array(dtype=wp.transform),
    wheel_body: wp.array2d(dtype=int),
    base_body: wp.array(dtype=int),
    wheel_radius: wp.array(dtype=float),
    reach_margin: float,
    ray_height: float,
    max_distance: float,
    # outputs
    rise: wp.array2d(dtype=float),
):
    """``rise[w, k]`` [m], shape (world_count, 2): terrain height ``wheel_radius[k] + reach_margin`` [m] ahead of
    wheel k's centre (along the base's heading, horizontal) minus the terrain height straight below the centre;
    NaN off the tile. A riser of height h >= r touches the wheel when its face is r ahead of the axle, a lower one
    nearer, sqrt(2 r h - h^2) ahead; so a rise of about h here marks the wheel meeting the riser, at most
    ``reach_margin`` before the touch for h >= r (r = 5.8 cm, margin 1 cm: 1 cm; at h = 2 cm: 2.4 cm). One thread
    per (world, wheel)."""
    w, k = wp.tid()
    centre = wp.transform_get_translation(body_q[wheel_body[w, k]])
    heading = wp.quat_rotate(wp.transform_get_rotation(body_q[base_body[w]]), wp.vec3(1.0, 0.0, 0.0))
    yaw = wp.atan2(heading[1], heading[0])
    reach = wheel_radius[k] + reach_margin
    front = centre + wp.vec3(reach * wp.cos(yaw), reach * wp.sin(yaw), 0.0)
    below = terrain_height_below(terrain, centre, ray_height, max_distance)
    rise[w, k] = terrain_height_below(terrain, front, ray_height, max_distance) - below


@wp.kernel
def asymmetric_contact(
    ground: wp.array2d(dtype=float),
    time_out: wp.array(dtype=bool),
    level: wp.array(dtype=int),
    level_threshold: wp.array(dtype=float),
    # outputs
    asymmetric: wp.array(dtype=int),
):
    """``asymmetric[w]`` = 1 if world w's episode ended by timeout (``time_out``) with the terrain under its two
    wheels (``ground`` (world_count, 2) [m], :func:`wheel_ground_height`) differing by more than the threshold of
    its difficulty level, ``level_threshold[level[w]]`` [m] (inf: never); else 0. One thread per world."""
    w = wp.tid()
    out = int(0)
    if time_out[w] and is_asymmetric(ground[w, 0], ground[w, 1], level_threshold[level[w]]):
        out = int(1)
    asymmetric[w] = out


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
