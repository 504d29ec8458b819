"""Policy action -> simulator command on the device (SPEC §2 action mapping). One thread per world."""

import warp as wp


@wp.kernel
def action_to_command(
    action: wp.array2d(dtype=float),
    wheel_scale: float,
    tilt_scale: float,
    rotor_scale: float,
    wheels_enabled: float,
    servos_enabled: float,
    rotors_enabled: float,
    # outputs
    command: wp.array2d(dtype=float),
):
    """``action`` (world_count, 6) = [a_L^w, a_R^w, a_L^s, a_R^s, a_L^p, a_R^p], clipped to [-1, 1], ->
    ``command`` (world_count, 6) = [w_p1, w_p2, w_ref_1, w_ref_2, tilt_1, tilt_2] [rad/s, rad/s, rad].

    Counter-rotation: w_p1 = +rotor_scale a_L^p, w_p2 = -rotor_scale a_R^p. A disabled group (enable 0)
    is held at its neutral: rotors at zero speed, tilts at 0 rad, wheels at a zero speed reference.
    """
    w = wp.tid()
    a_wl = wp.clamp(action[w, 0], -1.0, 1.0)
    a_wr = wp.clamp(action[w, 1], -1.0, 1.0)
    a_sl = wp.clamp(action[w, 2], -1.0, 1.0)
    a_sr = wp.clamp(action[w, 3], -1.0, 1.0)
    a_pl = wp.clamp(action[w, 4], -1.0, 1.0)
    a_pr = wp.clamp(action[w, 5], -1.0, 1.0)
    command[w, 0] = rotors_enabled * rotor_scale * a_pl
    command[w, 1] = -rotors_enabled * rotor_scale * a_pr
    command[w, 2] = wheels_enabled * wheel_scale * a_wl
    command[w, 3] = wheels_enabled * wheel_scale * a_wr
    command[w, 4] = servos_enabled * tilt_scale * a_sl
    command[w, 5] = servos_enabled * tilt_scale * a_sr
