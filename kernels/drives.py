"""Joint drive kernels: wheel PI speed loop and servo position loop, applied as body couples.

Pure Warp. One thread per (world, joint). Measured joint angle and rate come from the two bodies'
poses and twists (so the same kernel serves reduced- and maximal-coordinate solvers), and the torque
goes into ``body_f`` as an equal and opposite couple on child and parent about the joint axis: for
a revolute joint that is the joint torque, and a per-physics-step State array keeps it on a tape.

The wheel kernel also carries two switchable wheel effects, off at a parameter of 0 (the asset's default,
torques bit-identical to the declared model), with the laws of their identification candidates in
``dbee.sysid.effects`` so a fitted parameter means the same thing in the simulator:
the back-EMF torque limit (``BackEmfTorqueLimit``) and rolling resistance (``RollingResistance``).
"""

import warp as wp
from dbee.kernels.contact import distance_to_terrain
from dbee.kernels.rotor import delayed


@wp.func
def joint_rate(
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    parent: int,
    child: int,
    axis_local: wp.vec3,
):
    """Relative angular rate [rad/s] of child about the joint axis (axis given in the parent frame)."""
    axis = wp.transform_vector(body_q[parent], axis_local)
    omega_child = wp.spatial_bottom(body_qd[child])
    omega_parent = wp.spatial_bottom(body_qd[parent])
    return wp.dot(omega_child - omega_parent, axis)


@wp.func
def joint_angle(body_q: wp.array(dtype=wp.transform), parent: int, child: int, axis_local: wp.vec3):
    """Relative rotation angle [rad] of child about the joint axis, in (-pi, pi]."""
    q_rel = wp.mul(wp.quat_inverse(wp.transform_get_rotation(body_q[parent])), wp.transform_get_rotation(body_q[child]))
    along = q_rel[0] * axis_local[0] + q_rel[1] * axis_local[1] + q_rel[2] * axis_local[2]
    # q and -q are one rotation: take the representative with w >= 0 so the angle lands in (-pi, pi].
    if q_rel[3] < 0.0:
        along = -along
    return 2.0 * wp.atan2(along, wp.abs(q_rel[3]))


@wp.func
def joint_couple(body_q: wp.array(dtype=wp.transform), parent: int, axis_local: wp.vec3, torque: float):
    """The couple [N*m, world frame] of a joint torque about ``axis_local`` (parent frame): the kernel adds it to the
    child's ``body_f`` and takes it from the parent's. The kernel, not a function, does the atomics: Warp 1.19 replays
    a function's ``atomic_add`` when it runs the function's adjoint, so every backward pass added the couples to
    ``body_f`` once more and a second backward on the same tape read them doubled (measured 2026-12-25: -0.0300
    against 0.0241 on the first; a 10-line repro leaves f = 4 instead of 2); atomics in a kernel's body are not
    replayed."""
    return wp.transform_vector(body_q[parent], axis_local) * torque


@wp.func
def wheel_clearance(centre: wp.vec3, ground_mode: int, ground_height: float, terrain: wp.uint64, max_distance: float):
    """Distance [m] from a wheel centre (world frame) to the ground: ``ground_mode`` 1: height above the flat
    plane z = ``ground_height`` [m]; 2: the closest point of the ``terrain`` mesh (unsigned, so a step's nose
    counts as well as the tread under the wheel; :func:`dbee.kernels.contact.distance_to_terrain`, the contact
    flags' measure), ``max_distance`` [m] if nothing is closer; 0 (no ground): ``max_distance``."""
    if ground_mode == 1:
        return centre[2] - ground_height
    if ground_mode == 2:
        return distance_to_terrain(terrain, centre, max_distance)
    return max_distance


@wp.func
def wheel_normal_load(
    body_q: wp.array(dtype=wp.transform),
    body_mass: wp.array(dtype=float),
    thrust: wp.array2d(dtype=float),
    base_body: wp.array(dtype=int),
    wheel_body: wp.array2d(dtype=int),
    arm_body: wp.array2d(dtype=int),
    w: int,
    k: int,
    radius: float,
    gravity: float,
    ground_mode: int,
    ground_height: float,
    terrain: wp.uint64,
    margin: float,
):
    """Quasi-static normal load N_k [N] of wheel k of world w: max(0, (m g - F_z) / 2) while the wheel touches
    the ground, else 0.

    m [kg] is the world's total mass (base + both wheels + both arms, read from ``body_mass`` so a per-world
    randomised mass counts), g [m/s^2] ``gravity``, F_z [N] the vertical component of both rotors' thrust
    (``thrust`` (N, 2) along each arm's +z axis, this physics step's rotor kernel output). The wheel touches
    when its centre lies within ``radius + margin`` [m] of the ground (:func:`wheel_clearance`).
    Exact on flat ground at steady state with the two wheels sharing the load equally; wrong wherever the
    ground reaction is not the weight less the thrust: bumps, impacts and take-off/landing transients, a
    pitching or accelerating base, one wheel lifted (the other still gets half), another body on the ground
    (driving on idle rotors tips the base onto its box edge, which then carries part of the weight), slopes
    (N = m g cos(a) there) and stair edges (the edge takes part of the load sideways).
    """
    centre = wp.transform_get_translation(body_q[wheel_body[w, k]])
    clearance = wheel_clearance(centre, ground_mode, ground_height, terrain, 2.0 * (radius + margin))
    load = float(0.0)
    if clearance <= radius + margin:
        up = wp.vec3(0.0, 0.0, 1.0)
        arm0 = arm_body[w, 0]
        arm1 = arm_body[w, 1]
        lift = thrust[w, 0] * wp.dot(wp.transform_vector(body_q[arm0], up), up)
        lift = lift + thrust[w, 1] * wp.dot(wp.transform_vector(body_q[arm1], up), up)
        mass = body_mass[base_body[w]] + body_mass[wheel_body[w, 0]] + body_mass[wheel_body[w, 1]]
        mass = mass + body_mass[arm0] + body_mass[arm1]
        load = wp.max(0.5 * (mass * gravity - lift), 0.0)
    return load


@wp.func
def slew_limited(previous: float, demand: float, step: float, smooth: int):
    """``demand`` reached from ``previous`` by at most ``step`` [N*m]: the hard clamp, or (``smooth`` 1) the C^inf
    ``previous + step * x / (1 + x^4)^(1/4)``, x = (demand - previous) / step, which moves by the demand within
    1 % for |x| < 0.5 and by the full step far beyond it (84 % of it at |x| = 1). The hard clamp's slope is 0 or 1
    step by step; a PI loop riding the limit toggles between them, and a closed-loop return summed over such
    steps has a tape gradient that jumps from point to point (2026-12-25: 0.11 to 0.93, once -2.2, across a
    +-1e-3 wheel action; 0.1746 +- 0.0003 with the limit off)."""
    if smooth == 0:
        return wp.clamp(demand, previous - step, previous + step)
    x = (demand - previous) / step
    return previous + step * x / wp.pow(1.0 + x * x * x * x, 0.25)


@wp.kernel
def wheel_step(
    command: wp.array2d(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    wheel_body: wp.array2d(dtype=int),
    integral_in: wp.array2d(dtype=float),
    torque_in: wp.array2d(dtype=float),
    kp: wp.array(dtype=float),
    ki: wp.array(dtype=float),
    torque_limit: wp.array(dtype=float),
    torque_rate_limit: wp.array(dtype=float),
    torque_speed_slope: wp.array(dtype=float),
    rolling_resistance: wp.array(dtype=float),
    wheel_radius: wp.array(dtype=float),
    thrust: wp.array2d(dtype=float),
    arm_body: wp.array2d(dtype=int),
    body_mass: wp.array(dtype=float),
    axis_local: wp.vec3,
    command_offset: int,
    dt: float,
    gravity: float,
    rolling_deadband: float,
    ground_mode: int,
    ground_height: float,
    terrain: wp.uint64,
    contact_margin: float,
    smooth_slew: int,
    # outputs
    integral_out: wp.array2d(dtype=float),
    torque_out: wp.array2d(dtype=float),
    wheel_speed: wp.array2d(dtype=float),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """PI wheel-speed loop (eq. wheel_speed_pi) with anti-windup, torque saturation and slew limit
    (:func:`slew_limited`, hard or, ``smooth_slew`` 1, smooth).

    ``command[w, command_offset + k]`` is the wheel speed reference [rad/s]; outputs (world_count, 2):
    the PI integral [rad], the applied motor torque [N·m] and the encoder (relative) wheel speed [rad/s].
    Per-wheel parameters have shape (2,).

    Back-EMF torque limit (``torque_speed_slope`` b [N·m·s/rad] = k_t k_e / R > 0; 0: off): the motor torque
    is clamped to [-tau_s - b w, tau_s - b w] instead of [-tau_s, tau_s], tau_s = ``torque_limit`` [N·m] and
    w the encoder speed [rad/s] (dbee.sysid.effects.BackEmfTorqueLimit): the PI demand is clamped to the band
    (the anti-windup holds the integral while the demand lies beyond it on the side the error pushes to), then
    slew-limited, and the applied torque clamped to the band again, so it never leaves it. Explicit in w:
    converges for b dt / I < 2 (monotonically below 1), I the inertia the torque drives: the wheel's own
    6.75e-6 kg·m² in the air, b < 1.35e-2 N·m·s/rad at dt = 1 ms; on the ground about 25 times more (the
    robot's mass reflected through the contact). Beyond that it rings, bounded by the slew limit and the PI.

    Rolling resistance (``rolling_resistance`` C_rr [-] > 0; 0: off): an external torque on the wheel body
    alone (the ground's on the wheel; the base feels it only through the contact friction) about the axle,
    tau_rr = -C_rr N_k r clamp(w_roll / ``rolling_deadband``, -1, 1) [N·m], r = ``wheel_radius`` [m], N_k the
    quasi-static normal load [N] (:func:`wheel_normal_load`: ``gravity`` [m/s^2], the ``thrust`` (N, 2) [N]
    of this step on the arms ``arm_body`` (N, 2), ``body_mass`` [kg]; contact within ``contact_margin`` [m]
    of the ground given by ``ground_mode``/``ground_height`` [m]/``terrain`` as in :func:`wheel_clearance`),
    and w_roll [rad/s] the wheel's absolute angular rate about its axle (its rolling rate over the static
    ground, not the encoder speed, which includes the base's pitch rate); ``rolling_deadband`` [rad/s]
    replaces sign(w_roll) by a linear ramp near standstill (dbee.sysid.effects.RollingResistance).
    It is not added to ``torque_out`` (the motor torque). Inside the deadband the ramp is an explicit viscous
    torque of slope C_rr N r / w_db: with the simulator's 1 mm/s deadband it settles a resting wheel under
    MuJoCo at 1 ms up to C_rr = 0.1 (measured) and leaves a ~0.07 rad/s (2 mm/s) limit cycle at C_rr = 0.3.
    """
    w, k = wp.tid()
    parent = base_body[w]
    child = wheel_body[w, k]
    speed = joint_rate(body_q, body_qd, parent, child, axis_local)
    wheel_speed[w, k] = speed
    error = command[w, command_offset + k] - speed
    integral = integral_in[w, k]
    limit = torque_limit[k]
    lower = -limit
    upper = limit
    slope = torque_speed_slope[k]
    if slope > 0.0:
        # Back-EMF: the band [-tau_s, tau_s] shifts by -b*w (the driver's voltage minus the motor's EMF).
        drop = slope * speed
        lower = -limit - drop
        upper = limit - drop
    candidate = kp[k] * error + ki[k] * (integral + error * dt)
    # Conditional integration: stop integrating while saturated and the error pushes further out. For the
    # symmetric band this is exactly the test |candidate| < limit or candidate * error < 0.
    inside = candidate > lower and candidate < upper
    unwinding = (candidate >= upper and error < 0.0) or (candidate <= lower and error > 0.0)
    if inside or unwinding:
        integral = integral + error * dt
    integral_out[w, k] = integral
    demand = wp.clamp(kp[k] * error + ki[k] * integral, lower, upper)
    step = torque_rate_limit[k] * dt
    previous = torque_in[w, k]
    torque = slew_limited(previous, demand, step, smooth_slew)
    if slope > 0.0:
        # The motor cannot leave the band while the slew limit lags a falling band edge (with the constant
        # limit this clamp is a no-op: demand and previous torque both lie in [-tau_s, tau_s]).
        torque = wp.clamp(torque, lower, upper)
    torque_out[w, k] = torque
    couple = joint_couple(body_q, parent, axis_local, torque)
    wp.atomic_add(body_f, child, wp.spatial_vector(wp.vec3(0.0), couple))
    wp.atomic_sub(body_f, parent, wp.spatial_vector(wp.vec3(0.0), couple))

    c_rr = rolling_resistance[k]
    if c_rr > 0.0:
        r = wheel_radius[k]
        load = wheel_normal_load(
            body_q,
            body_mass,
            thrust,
            base_body,
            wheel_body,
            arm_body,
            w,
            k,
            r,
            gravity,
            ground_mode,
            ground_height,
            terrain,
            contact_margin,
        )
        axis = wp.transform_vector(body_q[parent], axis_local)
        rolling = wp.dot(wp.spatial_bottom(body_qd[child]), axis)
        resisting = -c_rr * load * r * wp.clamp(rolling / rolling_deadband, -1.0, 1.0)
        wp.atomic_add(body_f, child, wp.spatial_vector(wp.vec3(0.0), axis * resisting))


@wp.kernel
def servo_step(
    command: wp.array2d(dtype=float),
    previous_command: wp.array2d(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    base_body: wp.array(dtype=int),
    arm_body: wp.array2d(dtype=int),
    setpoint_in: wp.array2d(dtype=float),
    kp: wp.array(dtype=float),
    kd: wp.array(dtype=float),
    torque_limit: wp.array(dtype=float),
    speed_limit: wp.array2d(dtype=float),
    delay: wp.array(dtype=float),
    lower_limit: wp.array(dtype=float),
    upper_limit: wp.array(dtype=float),
    axis_local: wp.vec3,
    command_offset: int,
    time_since_command: float,
    dt: float,
    # outputs
    setpoint_out: wp.array2d(dtype=float),
    tilt: wp.array2d(dtype=float),
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """Servo position loop: delayed reference -> slew-limited setpoint -> saturated PD torque.

    ``command[w, command_offset + k]`` is the tilt reference [rad]; ``speed_limit`` (world_count, 2)
    [rad/s] so it can be randomised per world. Outputs (world_count, 2): internal setpoint [rad],
    measured tilt [rad].
    """
    w, k = wp.tid()
    parent = base_body[w]
    child = arm_body[w, k]
    reference = delayed(
        previous_command[w, command_offset + k], command[w, command_offset + k], time_since_command, delay[k]
    )
    reference = wp.clamp(reference, lower_limit[k], upper_limit[k])
    setpoint = setpoint_in[w, k]
    step = speed_limit[w, k] * dt
    setpoint = setpoint + wp.clamp(reference - setpoint, -step, step)
    setpoint_out[w, k] = setpoint
    angle = joint_angle(body_q, parent, child, axis_local)
    rate = joint_rate(body_q, body_qd, parent, child, axis_local)
    tilt[w, k] = angle
    limit = torque_limit[k]
    torque = wp.clamp(kp[k] * (setpoint - angle) - kd[k] * rate, -limit, limit)
    couple = joint_couple(body_q, parent, axis_local, torque)
    wp.atomic_add(body_f, child, wp.spatial_vector(wp.vec3(0.0), couple))
    wp.atomic_sub(body_f, parent, wp.spatial_vector(wp.vec3(0.0), couple))
