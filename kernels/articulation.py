"""The DoubleBee's rigid-body dynamics in reduced coordinates, one fused step per world: pure Warp.

The robot is a tree one joint deep: the base (a free body) carries four revolute joints about body axes, the two
tilt arms and the two wheels, each holding one body. Its generalised velocity is ``u = (v, w, qdot)``: the base's
centre-of-mass velocity v and angular velocity w, both in the world frame (Newton's free-joint convention), and the
four joint rates (left tilt, right tilt, left wheel, right wheel). Because no joint body carries another, the mass
matrix has the block form ``[[M_bb, B], [B^T, diag(d)]]`` and one step needs only 3x3 inverses: eliminate the four
joint rows (``d``), then solve the base's 6x6 block by its Schur complement (:func:`apply_inverse_mass`).

Forces come in as Newton's ``body_f`` (world wrenches at each body's centre of mass: thrust, servo and wheel
couples from the actuator kernels) plus gravity; Coriolis and gyroscopic terms are the bias wrenches of each body
at zero acceleration (:func:`bias_wrench`). Contacts are penalty springs against axis-aligned terrain boxes (the
task's own colliders), solved implicitly per contact: each contact's spring, damper and viscous friction act on the
velocity the step ends with, through the contact's effective inverse mass ``W = J M^-1 J^T``, and the result is
clamped to the friction cone. The two wheels' deepest contacts are solved together (:func:`wheel_pair_impulse`), the
others one after another (one Gauss-Seidel sweep). The implicit friction
is what allows millisecond steps: explicit viscous friction on a wheel, whose contact point weighs only
I_wheel / r^2 (about 0.05 kg), is stable only below 1e-4 s.

Colliders: each wheel a sphere (two contacts, its two deepest boxes: the tread and a riser's edge), the base box's
eight corners and four rim points of each propeller disc (one contact each, its deepest box): enough to land a
fallen robot on its frame or rotors as MuJoCo does, although a fall or a strike ends a task's episode.
"""

import warp as wp

mat34 = wp.types.matrix(shape=(3, 4), dtype=wp.float32)
"""Four 3-vectors as columns: the joints' coupling to the base's linear or angular rows."""

NO_BOX = -1
BASE_CORNERS = wp.constant(8)
"""Contact points of the base box: its corners."""
RIM_POINTS = wp.constant(4)
"""Contact points per propeller disc, on its rim."""

# Loops that carry the generalised velocity from contact to contact have constant bounds (BASE_CORNERS,
# RIM_POINTS; dbee.articulated builds its arrays to these sizes), so Warp unrolls them: a loop with a runtime bound
# that reassigns a variable gets an adjoint that reads the variable's value from before the loop (a repro gave
# d y / d a = [288, 48, 4] for [12, 8, 6]). Only the selection loops (deepest_boxes, deepest_box_for_point) run to a
# runtime bound; their results are indices.


@wp.func
def skew_square(r: wp.vec3):
    """[r]x [r]x = r r^T - |r|^2 I."""
    return wp.outer(r, r) - wp.dot(r, r) * wp.identity(n=3, dtype=float)


@wp.func
def columns4(c0: wp.vec3, c1: wp.vec3, c2: wp.vec3, c3: wp.vec3):
    """The mat34 whose columns are c0..c3."""
    return mat34(c0[0], c1[0], c2[0], c3[0], c0[1], c1[1], c2[1], c3[1], c0[2], c1[2], c2[2], c3[2])


@wp.func
def factor_mass(block_a: wp.mat33, block_b: wp.mat33, block_c: wp.mat33, joint_v: mat34, joint_w: mat34,
                d_inv: wp.vec4):  # fmt: skip
    """Factors of M = [[A, B, Jv], [B^T, C, Jw], [Jv^T, Jw^T, diag(d)]] (base rows (v, w), then the joints) for
    :func:`apply_inverse_mass`: the joint rows eliminated (A' = A - Jv D^-1 Jv^T, and so on), then A'^-1, B' and
    the inverse of the Schur complement S = C' - B'^T A'^-1 B'."""
    scaled_v = joint_v * wp.diag(d_inv)
    scaled_w = joint_w * wp.diag(d_inv)
    a_inv = wp.inverse(block_a - scaled_v * wp.transpose(joint_v))
    b_red = block_b - scaled_v * wp.transpose(joint_w)
    c_red = block_c - scaled_w * wp.transpose(joint_w)
    s_inv = wp.inverse(c_red - wp.transpose(b_red) * a_inv * b_red)
    return a_inv, b_red, s_inv


@wp.func
def apply_inverse_mass(
    a_inv: wp.mat33,
    b_red: wp.mat33,
    s_inv: wp.mat33,
    joint_v: mat34,
    joint_w: mat34,
    d_inv: wp.vec4,
    rhs_v: wp.vec3,
    rhs_w: wp.vec3,
    rhs_j: wp.vec4,
):
    """``M^-1 (rhs_v, rhs_w, rhs_j)`` from the factors of :func:`factor_mass`: joint rows eliminated, then the
    base's reduced 6x6 block [[A', B'], [B'^T, C']] by its Schur complement S = C' - B'^T A'^-1 B'."""
    scaled = wp.cw_mul(rhs_j, d_inv)
    g_v = rhs_v - joint_v * scaled
    g_w = rhs_w - joint_w * scaled
    x_w = s_inv * (g_w - wp.transpose(b_red) * (a_inv * g_v))
    x_v = a_inv * (g_v - b_red * x_w)
    x_j = wp.cw_mul(rhs_j - wp.transpose(joint_v) * x_v - wp.transpose(joint_w) * x_w, d_inv)
    return x_v, x_w, x_j


@wp.func
def joint_column(mass: float, inertia: wp.mat33, axis: wp.vec3, lever: wp.vec3, offset: wp.vec3):
    """A joint's coupling to the base rows, (linear, angular), and its diagonal entry: ``lever`` [m] from the joint
    axis to the body's centre of mass, ``offset`` [m] from the base's centre of mass to the body's."""
    s = wp.cross(axis, lever)
    column_v = mass * s
    column_w = mass * wp.cross(offset, s) + inertia * axis
    diagonal = mass * wp.dot(s, s) + wp.dot(axis, inertia * axis)
    return column_v, column_w, diagonal


@wp.func
def generalized_force(
    force: wp.vec3,
    torque: wp.vec3,
    point: wp.vec3,
    base_com: wp.vec3,
    pivot: wp.vec3,
    axis: wp.vec3,
    select: wp.vec4,
):
    """The generalised force (v, w, joints) of ``force`` [N] at ``point`` [m] plus ``torque`` [N*m] on a body;
    ``select`` is the one-hot of the joint that carries it (zero for the base)."""
    q_w = wp.cross(point - base_com, force) + torque
    q_j = select * wp.dot(axis, wp.cross(point - pivot, force) + torque)
    return force, q_w, q_j


@wp.func
def point_velocity(
    u_v: wp.vec3,
    u_w: wp.vec3,
    u_j: wp.vec4,
    point: wp.vec3,
    base_com: wp.vec3,
    pivot: wp.vec3,
    axis: wp.vec3,
    select: wp.vec4,
):
    """World velocity [m/s] of ``point`` on the body ``select`` names, for generalised velocity (u_v, u_w, u_j)."""
    return u_v + wp.cross(u_w, point - base_com) + wp.dot(select, u_j) * wp.cross(axis, point - pivot)


@wp.func
def point_box_penetration(point: wp.vec3, box_centre: wp.vec3, box_half: wp.vec3):
    """Depth [m] of ``point`` inside an axis-aligned box through its nearest face (negative outside) and that face's
    outward normal."""
    local = point - box_centre
    depth = box_half[0] - wp.abs(local[0])
    normal = wp.vec3(wp.sign(local[0]), 0.0, 0.0)
    depth_y = box_half[1] - wp.abs(local[1])
    if depth_y < depth:
        depth = depth_y
        normal = wp.vec3(0.0, wp.sign(local[1]), 0.0)
    depth_z = box_half[2] - wp.abs(local[2])
    if depth_z < depth:
        depth = depth_z
        normal = wp.vec3(0.0, 0.0, wp.sign(local[2]))
    return depth, normal


@wp.func
def sphere_box_penetration(centre: wp.vec3, radius: float, box_centre: wp.vec3, box_half: wp.vec3):
    """Depth [m] a sphere sinks into an axis-aligned box (negative: the gap) and the box's outward normal there."""
    lo = box_centre - box_half
    hi = box_centre + box_half
    closest = wp.vec3(
        wp.clamp(centre[0], lo[0], hi[0]), wp.clamp(centre[1], lo[1], hi[1]), wp.clamp(centre[2], lo[2], hi[2])
    )
    gap = centre - closest
    distance = wp.length(gap)
    depth = float(0.0)
    normal = wp.vec3(0.0, 0.0, 1.0)
    if distance > 1.0e-9:
        depth = radius - distance
        normal = gap / distance
    else:  # the centre inside the box: out through the nearest face
        depth, normal = point_box_penetration(centre, box_centre, box_half)
        depth = depth + radius
    return depth, normal


@wp.func
def deepest_boxes(
    centre: wp.vec3,
    radius: float,
    box_centre: wp.array(dtype=wp.vec3),
    box_half: wp.array(dtype=wp.vec3),
):
    """Indices of the two boxes a sphere sinks deepest into (``NO_BOX`` where fewer touch). Selection only: its
    float comparisons carry no gradient, which flows through the contacts evaluated afterwards."""
    first = int(NO_BOX)
    second = int(NO_BOX)
    first_depth = float(0.0)
    second_depth = float(0.0)
    for b in range(box_centre.shape[0]):
        depth, normal = sphere_box_penetration(centre, radius, box_centre[b], box_half[b])
        if depth > first_depth:
            second = first
            second_depth = first_depth
            first = b
            first_depth = depth
        elif depth > second_depth:
            second = b
            second_depth = depth
    return first, second


@wp.func
def deepest_box_for_point(point: wp.vec3, box_centre: wp.array(dtype=wp.vec3), box_half: wp.array(dtype=wp.vec3)):
    """Index of the box ``point`` lies deepest inside, ``NO_BOX`` if none."""
    best = int(NO_BOX)
    best_depth = float(0.0)
    for b in range(box_centre.shape[0]):
        depth, normal = point_box_penetration(point, box_centre[b], box_half[b])
        if depth > best_depth:
            best = b
            best_depth = depth
    return best


@wp.func
def mobility(
    point_from: wp.vec3,
    pivot_from: wp.vec3,
    axis_from: wp.vec3,
    select_from: wp.vec4,
    point_to: wp.vec3,
    pivot_to: wp.vec3,
    axis_to: wp.vec3,
    select_to: wp.vec4,
    base_com: wp.vec3,
    a_inv: wp.mat33,
    b_red: wp.mat33,
    s_inv: wp.mat33,
    joint_v: mat34,
    joint_w: mat34,
    d_inv: wp.vec4,
):
    """The 3x3 block J_to M^-1 J_from^T [m/(N*s)]: the acceleration of ``point_to`` per unit force at
    ``point_from``, each on the body its ``select`` names, built column by column."""
    zero3 = wp.vec3(0.0)
    fv, fw, fj = generalized_force(wp.vec3(1.0, 0.0, 0.0), zero3, point_from, base_com, pivot_from, axis_from,
                                   select_from)  # fmt: skip
    xv, xw, xj = apply_inverse_mass(a_inv, b_red, s_inv, joint_v, joint_w, d_inv, fv, fw, fj)
    c0 = point_velocity(xv, xw, xj, point_to, base_com, pivot_to, axis_to, select_to)
    fv, fw, fj = generalized_force(wp.vec3(0.0, 1.0, 0.0), zero3, point_from, base_com, pivot_from, axis_from,
                                   select_from)  # fmt: skip
    xv, xw, xj = apply_inverse_mass(a_inv, b_red, s_inv, joint_v, joint_w, d_inv, fv, fw, fj)
    c1 = point_velocity(xv, xw, xj, point_to, base_com, pivot_to, axis_to, select_to)
    fv, fw, fj = generalized_force(wp.vec3(0.0, 0.0, 1.0), zero3, point_from, base_com, pivot_from, axis_from,
                                   select_from)  # fmt: skip
    xv, xw, xj = apply_inverse_mass(a_inv, b_red, s_inv, joint_v, joint_w, d_inv, fv, fw, fj)
    c2 = point_velocity(xv, xw, xj, point_to, base_com, pivot_to, axis_to, select_to)
    return wp.matrix_from_cols(c0, c1, c2)


@wp.func
def contact_response(normal: wp.vec3, active: float, stiffness: float, damping: float, friction_damping: float,
                     dt: float):  # fmt: skip
    """D = (kd + dt ke) n n^T + kf (I - n n^T) [N*s/m], zero for an inactive contact (``active`` 0)."""
    nn = wp.outer(normal, normal)
    return active * ((damping + dt * stiffness) * nn + friction_damping * (wp.identity(n=3, dtype=float) - nn))


@wp.func
def friction_cone(force: wp.vec3, normal: wp.vec3, friction: float):
    """``force`` [N] made to push only (normal part >= 0) and held inside the Coulomb cone of ``friction``."""
    push = wp.max(wp.dot(force, normal), 0.0)
    slide = force - wp.dot(force, normal) * normal
    slide_norm = wp.length(slide)
    limit = friction * push
    if slide_norm > limit:
        slide = slide * (limit / slide_norm)
    return push * normal + slide


@wp.func
def contact_impulse(
    depth: float,
    normal: wp.vec3,
    point: wp.vec3,
    friction: float,
    u_v: wp.vec3,
    u_w: wp.vec3,
    u_j: wp.vec4,
    base_com: wp.vec3,
    pivot: wp.vec3,
    axis: wp.vec3,
    select: wp.vec4,
    a_inv: wp.mat33,
    b_red: wp.mat33,
    s_inv: wp.mat33,
    joint_v: mat34,
    joint_w: mat34,
    d_inv: wp.vec4,
    stiffness: float,
    damping: float,
    friction_damping: float,
    dt: float,
):
    """One contact, implicit: the force f = ke*depth*n - D v' (:func:`contact_response`) on the velocity
    v' = v + dt W f the step ends with (W = J M^-1 J^T), then :func:`friction_cone`; returns the generalised
    velocity after it."""
    if depth <= 0.0:
        return u_v, u_w, u_j
    w = mobility(point, pivot, axis, select, point, pivot, axis, select, base_com, a_inv, b_red, s_inv, joint_v,
                 joint_w, d_inv)  # fmt: skip
    response = contact_response(normal, 1.0, stiffness, damping, friction_damping, dt)
    velocity = point_velocity(u_v, u_w, u_j, point, base_com, pivot, axis, select)
    system = wp.identity(n=3, dtype=float) + dt * response * w
    force = friction_cone(wp.inverse(system) * (stiffness * depth * normal - response * velocity), normal, friction)
    fv, fw, fj = generalized_force(force, wp.vec3(0.0), point, base_com, pivot, axis, select)
    xv, xw, xj = apply_inverse_mass(a_inv, b_red, s_inv, joint_v, joint_w, d_inv, fv, fw, fj)
    return u_v + dt * xv, u_w + dt * xw, u_j + dt * xj


@wp.func
def wheel_pair_impulse(
    depth_1: float,
    normal_1: wp.vec3,
    point_1: wp.vec3,
    centre_1: wp.vec3,
    axis_1: wp.vec3,
    friction_1: float,
    depth_2: float,
    normal_2: wp.vec3,
    point_2: wp.vec3,
    centre_2: wp.vec3,
    axis_2: wp.vec3,
    friction_2: float,
    u_v: wp.vec3,
    u_w: wp.vec3,
    u_j: wp.vec4,
    base_com: wp.vec3,
    a_inv: wp.mat33,
    b_red: wp.mat33,
    s_inv: wp.mat33,
    joint_v: mat34,
    joint_w: mat34,
    d_inv: wp.vec4,
    stiffness: float,
    damping: float,
    friction_damping: float,
    dt: float,
):
    """The two wheels' deepest contacts solved together, implicitly, as :func:`contact_impulse` solves one: the
    6x6 system [[I + dt D1 W11, dt D1 W12], [dt D2 W21, I + dt D2 W22]] f = (ke d n - D v), by its 3x3 Schur
    complement, then each force to its cone. Together, because one after the other would be asymmetric: the first
    wheel's impulse rolls the body before the second's is found, and a robot standing still crept sideways at
    1.3 mm/s (left first, rightwards; right first, leftwards). An inactive contact (depth <= 0) contributes none."""
    active_1 = float(0.0)
    if depth_1 > 0.0:
        active_1 = 1.0
    active_2 = float(0.0)
    if depth_2 > 0.0:
        active_2 = 1.0
    if active_1 + active_2 == 0.0:
        return u_v, u_w, u_j
    s1 = wp.vec4(0.0, 0.0, 1.0, 0.0)
    s2 = wp.vec4(0.0, 0.0, 0.0, 1.0)
    w11 = mobility(point_1, centre_1, axis_1, s1, point_1, centre_1, axis_1, s1, base_com, a_inv, b_red, s_inv,
                   joint_v, joint_w, d_inv)  # fmt: skip
    w21 = mobility(point_1, centre_1, axis_1, s1, point_2, centre_2, axis_2, s2, base_com, a_inv, b_red, s_inv,
                   joint_v, joint_w, d_inv)  # fmt: skip
    w12 = mobility(point_2, centre_2, axis_2, s2, point_1, centre_1, axis_1, s1, base_com, a_inv, b_red, s_inv,
                   joint_v, joint_w, d_inv)  # fmt: skip
    w22 = mobility(point_2, centre_2, axis_2, s2, point_2, centre_2, axis_2, s2, base_com, a_inv, b_red, s_inv,
                   joint_v, joint_w, d_inv)  # fmt: skip
    d1 = contact_response(normal_1, active_1, stiffness, damping, friction_damping, dt)
    d2 = contact_response(normal_2, active_2, stiffness, damping, friction_damping, dt)
    r1 = active_1 * stiffness * wp.max(depth_1, 0.0) * normal_1 - d1 * point_velocity(
        u_v, u_w, u_j, point_1, base_com, centre_1, axis_1, s1
    )
    r2 = active_2 * stiffness * wp.max(depth_2, 0.0) * normal_2 - d2 * point_velocity(
        u_v, u_w, u_j, point_2, base_com, centre_2, axis_2, s2
    )
    eye = wp.identity(n=3, dtype=float)
    p_inv = wp.inverse(eye + dt * d1 * w11)
    q = dt * d1 * w12
    r = dt * d2 * w21
    f2 = wp.inverse(eye + dt * d2 * w22 - r * p_inv * q) * (r2 - r * (p_inv * r1))
    f1 = p_inv * (r1 - q * f2)
    f1 = friction_cone(f1, normal_1, friction_1)
    f2 = friction_cone(f2, normal_2, friction_2)
    gv1, gw1, gj1 = generalized_force(f1, wp.vec3(0.0), point_1, base_com, centre_1, axis_1, s1)
    gv2, gw2, gj2 = generalized_force(f2, wp.vec3(0.0), point_2, base_com, centre_2, axis_2, s2)
    xv, xw, xj = apply_inverse_mass(a_inv, b_red, s_inv, joint_v, joint_w, d_inv, gv1 + gv2, gw1 + gw2, gj1 + gj2)
    return u_v + dt * xv, u_w + dt * xw, u_j + dt * xj


@wp.func
def bias_wrench(mass: float, inertia: wp.mat33, omega: wp.vec3, accel: wp.vec3, alpha: wp.vec3):
    """The wrench (force, torque) [N, N*m] a body needs for its velocity-dependent acceleration ``accel`` and
    angular acceleration ``alpha`` at zero generalised acceleration, plus its gyroscopic torque."""
    return mass * accel, inertia * alpha + wp.cross(omega, inertia * omega)


@wp.func
def joint_select(j: int):
    """One-hot vec4 of joint ``j``."""
    s = wp.vec4(0.0)
    s[j] = 1.0
    return s


@wp.kernel
def articulated_step(
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    body_f: wp.array(dtype=wp.spatial_vector),
    body_mass: wp.array(dtype=float),
    body_inertia: wp.array(dtype=wp.mat33),
    body_com: wp.array(dtype=wp.vec3),
    shape_mu: wp.array(dtype=float),
    shape_ke: wp.array(dtype=float),
    shape_kd: wp.array(dtype=float),
    shape_kf: wp.array(dtype=float),
    free_q: wp.array(dtype=int),
    free_qd: wp.array(dtype=int),
    joint_q_index: wp.array2d(dtype=int),
    joint_qd_index: wp.array2d(dtype=int),
    bodies: wp.array2d(dtype=int),
    wheel_shapes: wp.array2d(dtype=int),
    base_shape: wp.array(dtype=int),
    rotor_shapes: wp.array2d(dtype=int),
    pivot: wp.array(dtype=wp.vec3),
    joint_axis: wp.array(dtype=wp.vec3),
    box_centre: wp.array(dtype=wp.vec3),
    box_half: wp.array(dtype=wp.vec3),
    base_corner: wp.array(dtype=wp.vec3),
    rotor_rim: wp.array(dtype=wp.vec3),
    wheel_radius: float,
    terrain_friction: float,
    gravity: wp.vec3,
    dt: float,
    # outputs
    joint_q_out: wp.array(dtype=float),
    joint_qd_out: wp.array(dtype=float),
    body_q_out: wp.array(dtype=wp.transform),
    body_qd_out: wp.array(dtype=wp.spatial_vector),
):
    """One physics step of world ``w``: forces -> generalised accelerations -> implicit contacts -> semi-implicit
    Euler -> forward kinematics of the five bodies. ``bodies[w]`` = (base, left arm, right arm, left wheel, right
    wheel); joints j = 0..3 in that order after the base, about ``joint_axis[j]`` through ``pivot[j]`` (base frame
    [m]); ``joint_q_index`` / ``joint_qd_index`` (N, 4) locate them in Newton's joint arrays. Pair friction is the
    mean of the robot shape's and ``terrain_friction`` (the Simulator writes robot shapes for an averaging rule);
    stiffness ke [N/m], damping kd [N*s/m] and viscous friction kf [N*s/m] are the robot shape's (the terrain
    carries the robot's contact material, dbee.sim)."""
    w = wp.tid()
    q0 = free_q[w]
    d0 = free_qd[w]
    position = wp.vec3(joint_q[q0], joint_q[q0 + 1], joint_q[q0 + 2])
    rotation = wp.normalize(wp.quat(joint_q[q0 + 3], joint_q[q0 + 4], joint_q[q0 + 5], joint_q[q0 + 6]))
    u_v = wp.vec3(joint_qd[d0], joint_qd[d0 + 1], joint_qd[d0 + 2])
    u_w = wp.vec3(joint_qd[d0 + 3], joint_qd[d0 + 4], joint_qd[d0 + 5])
    angle = wp.vec4(0.0)
    u_j = wp.vec4(0.0)
    for j in range(4):
        angle[j] = joint_q[joint_q_index[w, j]]
        u_j[j] = joint_qd[joint_qd_index[w, j]]

    rot = wp.quat_to_matrix(rotation)
    base = bodies[w, 0]
    base_mass = body_mass[base]
    base_com = position + rot * body_com[base]
    base_inertia = rot * body_inertia[base] * wp.transpose(rot)

    # the base's own rows and its wrenches: body_f, gravity, gyroscopic bias (its com accelerates only with u')
    f_base = body_f[base]
    rhs_v = wp.spatial_top(f_base) + base_mass * gravity
    rhs_w = wp.spatial_bottom(f_base) - wp.cross(u_w, base_inertia * u_w)
    rhs_j = wp.vec4(0.0)
    total_mass = base_mass
    block_b = wp.mat33(0.0)
    block_c = base_inertia
    # per joint: world pivot, axis, body com, inertia; its rows; the joint couplings, filled column by column
    jv0 = wp.vec3(0.0)
    jv1 = wp.vec3(0.0)
    jv2 = wp.vec3(0.0)
    jv3 = wp.vec3(0.0)
    jw0 = wp.vec3(0.0)
    jw1 = wp.vec3(0.0)
    jw2 = wp.vec3(0.0)
    jw3 = wp.vec3(0.0)
    diagonal = wp.vec4(0.0)
    for j in range(4):
        body = bodies[w, j + 1]
        m = body_mass[body]
        axis = rot * joint_axis[j]
        pivot_w = position + rot * pivot[j]
        child_rot = rot * wp.quat_to_matrix(wp.quat_from_axis_angle(joint_axis[j], angle[j]))
        com = pivot_w + child_rot * body_com[body]
        inertia = child_rot * body_inertia[body] * wp.transpose(child_rot)
        offset = com - base_com
        lever = com - pivot_w
        omega = u_w + u_j[j] * axis
        total_mass += m
        block_b = block_b - m * wp.skew(offset)
        block_c = block_c + inertia - m * skew_square(offset)
        cv, cw, dj = joint_column(m, inertia, axis, lever, offset)
        diagonal[j] = dj
        if j == 0:
            jv0 = cv
            jw0 = cw
        elif j == 1:
            jv1 = cv
            jw1 = cw
        elif j == 2:
            jv2 = cv
            jw2 = cw
        else:
            jv3 = cv
            jw3 = cw
        # velocity-dependent accelerations at zero generalised acceleration (Coriolis, centripetal)
        spin = u_j[j] * wp.cross(u_w, axis)
        accel = (
            wp.cross(u_w, wp.cross(u_w, pivot_w - base_com))
            + wp.cross(spin, lever)
            + wp.cross(omega, wp.cross(omega, lever))
        )
        bias_f, bias_t = bias_wrench(m, inertia, omega, accel, spin)
        f_body = body_f[body]
        force = wp.spatial_top(f_body) + m * gravity - bias_f
        torque = wp.spatial_bottom(f_body) - bias_t
        gv, gw, gj = generalized_force(force, torque, com, base_com, pivot_w, axis, joint_select(j))
        rhs_v += gv
        rhs_w += gw
        rhs_j += gj
    joint_v = columns4(jv0, jv1, jv2, jv3)
    joint_w = columns4(jw0, jw1, jw2, jw3)
    d_inv = wp.vec4(1.0 / diagonal[0], 1.0 / diagonal[1], 1.0 / diagonal[2], 1.0 / diagonal[3])

    a_inv, b_red, s_inv = factor_mass(total_mass * wp.identity(n=3, dtype=float), block_b, block_c, joint_v,
                                      joint_w, d_inv)  # fmt: skip

    acc_v, acc_w, acc_j = apply_inverse_mass(a_inv, b_red, s_inv, joint_v, joint_w, d_inv, rhs_v, rhs_w, rhs_j)
    u_v = u_v + dt * acc_v
    u_w = u_w + dt * acc_w
    u_j = u_j + dt * acc_j

    # contacts on the updated velocity: the wheels' deepest together, then their second boxes (a riser's edge
    # beside the tread), the base's corners and the rotor rims one after another
    centre_1 = position + rot * pivot[2]
    centre_2 = position + rot * pivot[3]
    axis_1 = rot * joint_axis[2]
    axis_2 = rot * joint_axis[3]
    shape_1 = wheel_shapes[w, 0]
    shape_2 = wheel_shapes[w, 1]
    mu_1 = 0.5 * (shape_mu[shape_1] + terrain_friction)
    mu_2 = 0.5 * (shape_mu[shape_2] + terrain_friction)
    first_1, second_1 = deepest_boxes(centre_1, wheel_radius, box_centre, box_half)
    first_2, second_2 = deepest_boxes(centre_2, wheel_radius, box_centre, box_half)
    depth_1 = float(0.0)
    depth_2 = float(0.0)
    normal_1 = wp.vec3(0.0, 0.0, 1.0)
    normal_2 = wp.vec3(0.0, 0.0, 1.0)
    if first_1 != NO_BOX:
        depth_1, normal_1 = sphere_box_penetration(centre_1, wheel_radius, box_centre[first_1], box_half[first_1])
    if first_2 != NO_BOX:
        depth_2, normal_2 = sphere_box_penetration(centre_2, wheel_radius, box_centre[first_2], box_half[first_2])
    # the pair takes the left wheel's material (both wheels carry the asset's one)
    u_v, u_w, u_j = wheel_pair_impulse(depth_1, normal_1, centre_1 - wheel_radius * normal_1, centre_1, axis_1, mu_1,
                                       depth_2, normal_2, centre_2 - wheel_radius * normal_2, centre_2, axis_2, mu_2,
                                       u_v, u_w, u_j, base_com, a_inv, b_red, s_inv, joint_v, joint_w, d_inv,
                                       shape_ke[shape_1], shape_kd[shape_1], shape_kf[shape_1], dt)  # fmt: skip
    for k in range(2):
        j = k + 2
        axis = rot * joint_axis[j]
        centre = position + rot * pivot[j]
        shape = wheel_shapes[w, k]
        second = second_1
        if k == 1:
            second = second_2
        if second != NO_BOX:
            depth, normal = sphere_box_penetration(centre, wheel_radius, box_centre[second], box_half[second])
            u_v, u_w, u_j = contact_impulse(depth, normal, centre - wheel_radius * normal,
                                            0.5 * (shape_mu[shape] + terrain_friction), u_v, u_w, u_j, base_com,
                                            centre, axis, joint_select(j), a_inv, b_red, s_inv, joint_v, joint_w,
                                            d_inv, shape_ke[shape], shape_kd[shape], shape_kf[shape], dt)  # fmt: skip
    up = wp.vec3(0.0, 0.0, 1.0)
    shape = base_shape[w]
    mu_base = 0.5 * (shape_mu[shape] + terrain_friction)
    for c in range(BASE_CORNERS):  # constant bounds: see the note at NO_BOX
        corner = position + rot * base_corner[c]
        b = deepest_box_for_point(corner, box_centre, box_half)
        if b != NO_BOX:
            depth, normal = point_box_penetration(corner, box_centre[b], box_half[b])
            u_v, u_w, u_j = contact_impulse(depth, normal, corner, mu_base, u_v, u_w, u_j, base_com, base_com, up,
                                            wp.vec4(0.0), a_inv, b_red, s_inv, joint_v, joint_w, d_inv,
                                            shape_ke[shape], shape_kd[shape], shape_kf[shape], dt)  # fmt: skip
    for k in range(2):
        axis = rot * joint_axis[k]
        pivot_w = position + rot * pivot[k]
        arm_rot = rot * wp.quat_to_matrix(wp.quat_from_axis_angle(joint_axis[k], angle[k]))
        shape = rotor_shapes[w, k]
        mu = 0.5 * (shape_mu[shape] + terrain_friction)
        for r in range(RIM_POINTS):
            rim = pivot_w + arm_rot * rotor_rim[r]
            b = deepest_box_for_point(rim, box_centre, box_half)
            if b != NO_BOX:
                depth, normal = point_box_penetration(rim, box_centre[b], box_half[b])
                u_v, u_w, u_j = contact_impulse(depth, normal, rim, mu, u_v, u_w, u_j, base_com, pivot_w, axis,
                                                joint_select(k), a_inv, b_red, s_inv, joint_v, joint_w, d_inv,
                                                shape_ke[shape], shape_kd[shape], shape_kf[shape], dt)  # fmt: skip

    # semi-implicit Euler: the base's com and attitude, then the joints; positions from the new velocities
    new_com = base_com + dt * u_v
    spin_q = wp.quat(u_w[0], u_w[1], u_w[2], 0.0) * rotation
    new_rotation = wp.normalize(
        wp.quat(
            rotation[0] + 0.5 * dt * spin_q[0],
            rotation[1] + 0.5 * dt * spin_q[1],
            rotation[2] + 0.5 * dt * spin_q[2],
            rotation[3] + 0.5 * dt * spin_q[3],
        )
    )
    new_rot = wp.quat_to_matrix(new_rotation)
    new_position = new_com - new_rot * body_com[base]
    for i in range(3):
        joint_q_out[q0 + i] = new_position[i]
        joint_qd_out[d0 + i] = u_v[i]
        joint_qd_out[d0 + 3 + i] = u_w[i]
    for i in range(4):
        joint_q_out[q0 + 3 + i] = new_rotation[i]
    body_q_out[base] = wp.transform(new_position, new_rotation)
    body_qd_out[base] = wp.spatial_vector(u_v, u_w)
    for j in range(4):
        new_angle = angle[j] + dt * u_j[j]
        joint_q_out[joint_q_index[w, j]] = new_angle
        joint_qd_out[joint_qd_index[w, j]] = u_j[j]
        body = bodies[w, j + 1]
        axis = new_rot * joint_axis[j]
        pivot_w = new_position + new_rot * pivot[j]
        child_rotation = new_rotation * wp.quat_from_axis_angle(joint_axis[j], new_angle)
        omega = u_w + u_j[j] * axis
        lever = wp.quat_rotate(child_rotation, body_com[body])
        velocity = u_v + wp.cross(u_w, pivot_w - new_com) + wp.cross(omega, lever)
        body_q_out[body] = wp.transform(pivot_w, child_rotation)
        body_qd_out[body] = wp.spatial_vector(velocity, omega)
