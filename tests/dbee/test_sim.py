"""dbee.sim physics on the shared simulators (conftest: the default SimConfig, i.e. MuJoCo-Warp at 1 ms, and
Featherstone at 0.5 ms; conftest.WORLD_COUNT worlds each).

Every test resets the shared simulator first. One control step is 20 ms. Measured values quoted in comments
are "MuJoCo / Featherstone" on the CPU.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp
from conftest import assert_reproduced

from dbee.actuation import rotor_speed_for_pwm
from dbee.asset import AssetError
from dbee.calibration import rpm_from_rad_per_s
from dbee.sim import STATIC_SHAPE_FRICTION, SimConfig, SimulationError, Simulator, pair_friction, read_base


def hover_command(sim) -> np.ndarray:
    w = float(rotor_speed_for_pwm(sim.robot.hover_pwm(), sim.robot))
    return np.array([w, -w, 0.0, 0.0, 0.0, 0.0])


def run(sim, steps: int) -> dict[str, np.ndarray]:
    """Step ``steps`` control periods with the current command; per-step host copies, shape (steps, ...)."""
    log: dict[str, list] = {k: [] for k in ("position", "velocity", "quaternion", "wheel_speed")}
    for _ in range(steps):
        state = sim.step()
        base = read_base(sim, state)
        log["position"].append(base.base_position.copy())
        log["velocity"].append(base.base_velocity.copy())
        log["quaternion"].append(base.base_quaternion.copy())
        log["wheel_speed"].append(state.actuators.wheel_speed.numpy().copy())
    sim.check_finite()
    return {k: np.array(v) for k, v in log.items()}


def test_hover_holds_altitude(sim):
    # At the hover PWM the two rotors carry the weight (to the 0.1 us PWM grid of hover_pwm); starting at
    # hover speed, the robot should stay put. Measured drift 3.2 / 3.3 mm in 2 s; 1 cm allowed.
    sim.reset(base_position=(0.0, 0.0, 0.5), command=hover_command(sim))
    log = run(sim, 100)
    z = log["position"][:, :, 2]
    assert np.abs(z - 0.5).max() < 0.01
    assert np.abs(log["position"][:, :, :2]).max() < 0.01  # symmetric thrust: no sideways drift either


def test_free_fall_with_idle_motors(sim):
    # Motors idle (PWM 1000) still make T_idle = thrust(1000) each, so a = g - 2 T_idle / m.
    # With a horizontal start velocity (reset's base_velocity), which nothing acts on.
    sim.reset(base_position=(0.0, 0.0, 1.0), base_velocity=(1.0, -0.5, 0.0))
    robot = sim.robot
    a = sim.config.gravity - 2.0 * robot.thrust(1000.0) / robot.total_mass
    log = run(sim, 10)  # 0.2 s, 0.2 m of fall: no contact
    t = sim.control_dt * np.arange(1, 11)
    z = log["position"][:, :, 2]
    # Continuous solution: semi-implicit Euler (velocity first) lags it by 0.5*a*dt*t, 0.98 mm at 1 ms and
    # 0.49 mm at 0.5 ms after 0.2 s; allowed: that lag + 0.2 mm.
    lag = 0.5 * a * sim.config.physics_dt * t[-1]
    np.testing.assert_allclose(z, (1.0 - 0.5 * a * t**2)[:, None].repeat(sim.world_count, 1), atol=lag + 2e-4)
    # The integrator's own discrete solution z_n = z0 - a dt^2 n(n+1)/2, within 50 um (float32 position
    # sums over 200-400 steps): this tells a wrong force apart from the integrator's known lag.
    n = np.arange(1, 11) * sim.decimation
    discrete = 1.0 - a * sim.config.physics_dt**2 * n * (n + 1) / 2
    np.testing.assert_allclose(z, discrete[:, None].repeat(sim.world_count, 1), atol=5e-5)
    # Horizontal: uniform motion, x = t, y = -0.5 t (float32 sums: 10 um).
    np.testing.assert_allclose(log["position"][:, :, 0], t[:, None].repeat(sim.world_count, 1), atol=1e-5)
    np.testing.assert_allclose(log["position"][:, :, 1], -0.5 * t[:, None].repeat(sim.world_count, 1), atol=1e-5)


def test_wheel_speed_tracking_and_rolling(five_inch_sim):
    # Each world starts with its own heading (yaw), so reset's base_orientation is exercised too: the robot
    # must roll along its own body x axis. On the 5-inch robot, which rests on its wheels (conftest).
    sim = five_inch_sim
    yaw = np.array([0.0, np.pi / 2, -3 * np.pi / 4, np.pi])[np.arange(sim.world_count) % 4]
    quat = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    sim.reset(base_orientation=quat)
    sim.set_command([0.0, 0.0, 20.0, 20.0, 0.0, 0.0])
    log = run(sim, 75)  # 1.5 s
    last = slice(-25, None)  # the last 0.5 s; the body pitches and the speed ripples, so use the mean
    wheel = log["wheel_speed"][last].mean(axis=0)
    # PI tracking of the 20 rad/s reference: measured (20.01, 20.01) / (20.05, 19.74) rad/s; 5 % allowed.
    np.testing.assert_allclose(wheel, 20.0, rtol=0.05)
    # Rolling without slip on flat ground: v = w * r = 0.6 m/s along the body's current heading (measured
    # 0.599 / 0.592); 5 % allowed. No side slip: measured < 3e-5 m/s across it; 5 mm/s allowed.
    q = log["quaternion"][last]  # (steps, world, xyzw)
    x, y, z, w = (q[..., i] for i in range(4))
    heading = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w)], axis=-1)  # body x axis, world xy
    heading /= np.linalg.norm(heading, axis=-1, keepdims=True)
    lateral = np.stack([-heading[..., 1], heading[..., 0]], axis=-1)
    v = log["velocity"][last, :, :2]
    np.testing.assert_allclose((v * heading).sum(-1).mean(0), 20.0 * sim.robot.wheel_radius[0], rtol=0.05)
    np.testing.assert_allclose((v * lateral).sum(-1).mean(0), 0.0, atol=5e-3)
    # And the heading is still the one reset gave: measured drift 0 / <= 0.015 rad (Featherstone's wheels run
    # 1.5 % apart) after 1.5 s; 0.05 rad allowed.
    start = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    assert np.all((heading[-1] * start).sum(-1) > np.cos(0.05))


def test_servo_tracks_within_its_speed_limit(sim):
    # In free fall from 2 m (0.6 s, no contact): the tilt is the arm's angle relative to the base, whatever the
    # base does, and the paper's robot would topple on the ground.
    sim.reset(base_position=(0.0, 0.0, 2.0))
    sim.set_command([0.0, 0.0, 0.0, 0.0, 0.8, 0.8])
    states = sim.rollout([sim.command] * 30)  # every physics step of 0.6 s
    tilt = np.array([s.actuators.tilt.numpy() for s in states[1:]])  # (steps, world, joint)
    dt = sim.config.physics_dt
    limit = sim.robot.servo_speed_limit[0]
    # The setpoint slews at 2 rad/s and the PD follows it with a small lag; the arm's rate overshoots
    # the slew rate by a few % at most; 10 % allowed.
    rate = np.diff(tilt, axis=0) / dt
    assert np.abs(rate).max() <= limit * 1.10
    # The slew really binds: the arm moves near its limit at some point (so the bound above is tested).
    assert np.abs(rate).max() >= limit * 0.9
    # Reached within 0.03 rad after slew time + command delay + 0.1 s for the PD to settle (no gravity droop in
    # free fall).
    settle = 0.8 / limit + sim.robot.servo_delay[0] + 0.1
    after = int(np.ceil(settle / dt))
    assert np.abs(tilt[after:] - 0.8).max() < 0.03


def test_reset_with_tilt_command_starts_settled(sim):
    # Regression: reset(command=...) once set the servo setpoints to the tilt references but left the arms at
    # 0 rad, so the PD snapped them over at 37 rad/s, 3.5x the servo's speed limit.
    sim.reset(command=[0.0, 0.0, 0.0, 0.0, 0.5, -0.3])
    states = sim.rollout([sim.command])
    tilt = np.array([s.actuators.tilt.numpy() for s in states[1:]])
    # A command long in force has the arms at their references (to the 0.03 rad of gravity droop and PD
    # settling used in test_servo_tracks_within_its_speed_limit) and moving no faster than the servo can.
    np.testing.assert_allclose(tilt[0], np.tile([0.5, -0.3], (sim.world_count, 1)), atol=0.03)
    rate = np.abs(np.diff(tilt, axis=0)).max() / sim.config.physics_dt
    assert rate <= 1.1 * sim.robot.servo_speed_limit[0]


def test_energy_is_the_integral_of_power(sim):
    # Hover with wheels spinning in the air: both power models contribute.
    command = hover_command(sim)
    command[2:4] = (20.0, -20.0)
    sim.reset(base_position=(0.0, 0.0, 0.5), command=command)
    states = sim.rollout([sim.command] * 3)
    dt = sim.config.physics_dt
    power = np.array(
        [s.actuators.rotor_power.numpy().sum(1) + s.actuators.wheel_power.numpy().sum(1) for s in states[1:]],
        np.float64,
    )
    energy = states[-1].actuators.energy.numpy().astype(np.float64)
    # Sum of power*dt over the 60 / 120 physics steps vs the float32 running energy: as many roundings of
    # a ~4 J sum (~2.4e-7 J each), relative 1e-5 allowed.
    np.testing.assert_allclose(energy, power.sum(axis=0) * dt, rtol=1e-5)
    # And the power is the bench fit at the hover PWM plus P_rpm of the wheels (the rotors start at their
    # commanded speed, so the PWM is constant): float32 polynomial evaluation, 1e-4 relative.
    robot = sim.robot
    x = (robot.hover_pwm() - 1500.0) / 500.0
    rotor = sum(np.polyval(robot.power_polynomial[k], x) for k in range(2))
    rpm = rpm_from_rad_per_s(20.0)
    wheel = sum(np.polyval(robot.wheel_power_polynomial[k], rpm) for k in range(2))
    t = 3 * sim.control_dt
    np.testing.assert_allclose(energy, (rotor + wheel) * t, rtol=1e-4)
    assert energy.min() > 3.0  # ~73 W for 60 ms = 4.4 J: a real integral, not zeros


def _trajectory(sim, commands, base_position=None, steps=10) -> np.ndarray:
    sim.reset(base_position=base_position)
    sim.set_command(commands)
    out = []
    for _ in range(steps):
        out.append(sim.step().physics.body_q.numpy().copy())
    return np.array(out).reshape(steps, sim.world_count, -1, 7)  # (step, world, body, 7)


def test_worlds_are_independent_and_runs_are_deterministic(sim):
    # Driving on the ground (contacts in play) with tilted arms.
    n = sim.world_count
    assert n >= 3
    command = np.tile([0.0, 0.0, 20.0, 15.0, 0.3, -0.2], (n, 1))
    start = np.tile([0.0, 0.0, 0.03], (n, 1))
    reference = _trajectory(sim, command, start)
    # Determinism: the same inputs give bit-identical poses (on CUDA: to the atomics' rounding, conftest).
    again = _trajectory(sim, command, start)
    assert_reproduced(again, reference, sim.device)
    # Perturb world n-2's command and world n-1's start height: the other worlds do not change by one bit.
    command2, start2 = command.copy(), start.copy()
    command2[n - 2, 2:4] = (-10.0, 25.0)
    start2[n - 1, 2] = 0.05
    perturbed = _trajectory(sim, command2, start2)
    assert_reproduced(perturbed[:, : n - 2], reference[:, : n - 2], sim.device)
    # ... while the perturbed worlds did change (the check above could fail).
    for w in (n - 2, n - 1):
        assert np.abs(perturbed[:, w] - reference[:, w]).max() > 1e-3


def test_graph_replay_matches_eager_steps(sim):
    """Simulator.step replays a graph from its second call on (a CUDA graph, or Warp's CPU graph): the same
    trajectory as an eager twin (to the last bit on the CPU, to the atomics' rounding on CUDA), across a reset,
    a new command and a parameter write."""
    from dataclasses import replace

    eager = Simulator(replace(sim.config, use_cpu_graph=False, use_cuda_graph=False))
    n = sim.world_count
    command = np.tile([0.0, 0.0, 20.0, 15.0, 0.3, -0.2], (n, 1))
    hover = np.tile(hover_command(sim), (n, 1))
    start = np.tile([0.0, 0.0, 0.03], (n, 1))
    runs = []
    for s in (sim, eager):
        first = _trajectory(s, command, start)
        s.params.wheel_kp.assign(s.params.wheel_kp.numpy() * 0.5)  # in place: the graph sees it
        second = _trajectory(s, hover, start + [0.0, 0.0, 0.2], steps=5)
        s.params.wheel_kp.assign(s.params.wheel_kp.numpy() * 2.0)
        runs.append((first, second))
    assert sim._stepper.captured and not eager._stepper.captured
    for a, b in zip(runs[0], runs[1], strict=True):
        assert_reproduced(a, b, sim.device)
    assert np.abs(runs[0][1][-1] - runs[0][1][0]).max() > 1e-4  # it moved: the check could fail


def test_torch_views_are_zero_copy(sim):
    sim.reset()
    views = sim.views
    assert views.command.data_ptr() == sim.command.ptr  # same memory, not a copy
    views.command.zero_()
    views.command[:, 2:4] = torch.tensor([20.0, 20.0], device=views.command.device)
    np.testing.assert_array_equal(sim.command.numpy()[:, 2:4], 20.0)
    assert float(views.energy.sum()) == 0.0  # reset clears energy
    sim.step()
    state = sim.state.actuators
    # The views read the state after step: energy, wheel speed and pwm equal the state's arrays.
    np.testing.assert_array_equal(views.energy.cpu().numpy(), state.energy.numpy())
    np.testing.assert_array_equal(views.wheel_speed.cpu().numpy(), state.wheel_speed.numpy())
    # One 20 ms step at idle rotors (2 x 1.45 W) plus two wheels at 20 rad/s (2 x 1.13 W): ~0.1 J.
    assert np.all(views.energy.cpu().numpy() > 0.05)
    assert np.all(views.wheel_speed.cpu().numpy() > 1.0)  # the torch-written reference drove the wheels


def test_bad_command_is_rejected(sim):
    sim.reset()
    with pytest.raises(SimulationError, match=r"shape \(5,\)"):
        sim.set_command(np.zeros(5))
    with pytest.raises(SimulationError, match="shape"):
        sim.set_command(np.zeros((sim.world_count + 1, 6)))
    bad = np.zeros((sim.world_count, 6))
    bad[1, 3] = np.nan
    with pytest.raises(SimulationError, match=r"command\[1, 3\] is not finite"):
        sim.set_command(bad)
    with pytest.raises(SimulationError, match="not finite"):
        sim.reset(command=[np.inf, 0, 0, 0, 0, 0])
    sim.reset()
    np.testing.assert_array_equal(sim.command.numpy(), 0.0)  # nothing bad got through


def test_check_finite_names_the_diverged_world(sim):
    sim.reset()
    q = sim.state.physics.body_q.numpy()
    q[sim.index.base_body.numpy()[1], 2] = np.nan
    sim.state.physics.body_q.assign(q)
    with pytest.raises(SimulationError, match=r"1 world\(s\), first \[1\]"):
        sim.check_finite()
    sim.reset()
    sim.check_finite()


def test_bad_config_is_refused(tmp_path):
    # All of these are refused before any model is built (cheap).
    with pytest.raises(ValueError, match="physics_dt"):
        Simulator(SimConfig(physics_dt=0.02 / 3, device="cpu"))  # 3 physics steps per control step: odd
    with pytest.raises(ValueError, match="physics_dt"):
        Simulator(SimConfig(physics_dt=3.0e-3, device="cpu"))  # 6.67 steps: not a whole multiple
    with pytest.raises(AssetError, match="not found"):
        Simulator(SimConfig(asset=tmp_path / "missing.usda", device="cpu"))
    with pytest.raises(ValueError, match="solver"):
        Simulator(SimConfig(solver="bullet", device="cpu"))
    with pytest.raises(ValueError, match="not differentiable"):
        Simulator(SimConfig(solver="mujoco", requires_grad=True, device="cpu"))
    with pytest.raises(ValueError, match="friction_combination"):
        Simulator(SimConfig(friction_combination="max", device="cpu"))


def test_pair_friction_rules():
    assert pair_friction(0.8, 0.8) == pytest.approx(0.64)  # the paper's product (SPEC §2)
    assert pair_friction(0.8, 0.5, "solver", "mujoco") == pytest.approx(0.8)  # MuJoCo: the larger
    assert pair_friction(0.8, 0.5, "solver", "semi_implicit") == pytest.approx(0.65)  # Newton's contacts: the mean


@pytest.mark.parametrize("combination, expected", [("product", 0.64), ("solver", 0.8)])
def test_mujoco_contacts_carry_the_combined_friction(combination, expected):
    """The wheels' contacts with the ground, as MuJoCo solves them, carry the pair's coefficient."""
    sim = Simulator(SimConfig(world_count=1, device="cpu", friction_combination=combination))
    for _ in range(3):
        sim.step()
    data = sim.solver.mjw_data
    count = int(data.nacon.numpy()[0])
    assert count >= 2 and sim.pair_friction == pytest.approx(expected)
    np.testing.assert_allclose(data.contact.friction.numpy()[:count, 0], expected, rtol=1e-6)


def test_averaging_solvers_get_twice_the_pair_on_the_robot():
    sim = Simulator(SimConfig(world_count=2, device="cpu", solver="semi_implicit", physics_dt=5.0e-5))
    mu, static = sim.model.shape_material_mu.numpy(), sim.model.shape_body.numpy() < 0
    assert np.all(mu[static] == np.float32(STATIC_SHAPE_FRICTION))
    np.testing.assert_allclose(0.5 * (mu[~static] + STATIC_SHAPE_FRICTION), 0.64, rtol=1e-6)  # the pair's mean


@pytest.mark.parametrize("bad", [0, -1])
def test_world_count_must_be_positive(bad):
    with pytest.raises(ValueError, match="world_count"):
        Simulator(SimConfig(world_count=bad, device="cpu"))


def test_thrust_scale_changes_only_its_world(sim):
    # Domain randomisation hook: thrust_scale is per (world, rotor). 1.1x thrust in world 0 lifts it.
    sim.reset(base_position=(0.0, 0.0, 0.5), command=hover_command(sim))
    scale = np.ones((sim.world_count, 2), np.float32)
    scale[0] = 1.1
    sim.params.thrust_scale.assign(scale)
    try:
        log = run(sim, 10)
    finally:
        sim.params.thrust_scale.assign(np.ones((sim.world_count, 2), np.float32))
    z = log["position"][-1, :, 2]
    # 10 % extra thrust: a = 0.1 g ~ 0.98 m/s^2, 0.5 a t^2 = 2 cm after 0.2 s; others hover (< 3 mm).
    assert z[0] - 0.5 > 0.015
    assert np.abs(z[1:] - 0.5).max() < 0.003


def test_reset_worlds_touches_only_the_masked_worlds(sim):
    # Drive every world for 0.2 s, then reset world 1 only on the device.
    sim.reset()
    for _ in range(10):
        sim.set_command([0.0, 0.0, 20.0, 20.0, 0.3, 0.3])
        sim.step()
    before_q = sim.state.physics.body_q.numpy().reshape(sim.world_count, -1, 7).copy()
    before_e = sim.state.actuators.energy.numpy().copy()
    mask = np.zeros(sim.world_count, bool)
    mask[1] = True
    spawn = np.tile([0.0, 0.0, 0.0], (sim.world_count, 1)).astype(np.float32)
    spawn[1] = [1.0, -2.0, sim.robot.wheel_radius[0] + 0.01]
    sim.reset_worlds(wp.array(mask, dtype=bool, device=sim.device), wp.array(spawn, dtype=wp.vec3, device=sim.device))
    after_q = sim.state.physics.body_q.numpy().reshape(sim.world_count, -1, 7)
    after_e = sim.state.actuators.energy.numpy()
    others = ~mask
    np.testing.assert_array_equal(after_q[others], before_q[others])  # bit-identical: not touched
    np.testing.assert_array_equal(after_e[others], before_e[others])
    base = int(sim.index.base_body.numpy()[0])  # base is body 0 of each world's block
    np.testing.assert_allclose(after_q[1, base, :3], spawn[1], atol=1e-6)
    np.testing.assert_allclose(after_q[1, base, 3:], [0, 0, 0, 1], atol=1e-6)  # upright, arms at 0
    assert after_e[1] == 0.0 and before_e[1] > 0.0
    np.testing.assert_array_equal(sim.state.actuators.rotor_speed.numpy()[1], 0.0)
    assert not sim.state.physics.body_qd.numpy().reshape(sim.world_count, -1, 6)[1].any()  # at rest
    # It then simulates like a fresh world: it settles on its wheels where it was put.
    sim.set_command(np.zeros(6))
    for _ in range(10):
        sim.step()
    z = read_base(sim).base_position[1, 2]
    assert abs(z - sim.robot.wheel_radius[0]) < 1e-3


def test_an_identified_voltage_effect_enters_the_simulation(device, tmp_path):
    """The loop sysid closes: an override with fitted exponents (written through the editing API, as
    scripts/sysid.py --asset does) makes thrust and power follow each world's supply voltage."""
    from dbee.asset import write_override
    from dbee.sim import DEFAULT_ASSET

    edits = {f"{s}_arm.dbee:rotor:{n}": v for s in ("left", "right")
             for n, v in (("thrustVoltageExponent", "1.6"), ("powerVoltageExponent", "2.3"))}  # fmt: skip
    override = tmp_path / "sysid.usda"
    write_override(DEFAULT_ASSET, edits, override)
    sim = Simulator(SimConfig(asset=override, world_count=2, device=device, solver="featherstone", physics_dt=5e-4))
    v_ref = sim.robot.reference_voltage[0]
    sim.params.supply_voltage.assign(np.array([v_ref, 0.8 * v_ref], np.float32))
    w = float(rotor_speed_for_pwm(1500.0, sim.robot))
    sim.reset(command=np.array([w, -w, 0, 0, 0, 0]))
    sim.set_command(np.array([w, -w, 0, 0, 0, 0]))
    sim.step()
    thrust = sim.state.actuators.thrust.numpy()
    power = sim.state.actuators.rotor_power.numpy()
    np.testing.assert_allclose(thrust[1] / thrust[0], 0.8**1.6, rtol=1e-4)
    np.testing.assert_allclose(power[1] / power[0], 0.8**2.3, rtol=1e-4)


# ------------------------------------------------------------------------------------------------------
# switchable wheel effects (dbee:wheel:rollingResistance, dbee:wheel:torqueSpeedSlope) and the asset's rotor
# drag-torque switch, each an optional asset attribute written through the editing API

ROLLING_COEFFICIENT = 0.1  # [-] C_rr: between hard floors (0.01-0.05) and soft ground (0.3), for a clear signal
# [N*m*s/rad] b: no-load speed tau_s / b = 0.15 / 3.75e-3 = 40 rad/s; b dt / I_wheel = 0.56 at 1 ms (stable)
TORQUE_SPEED_SLOPE = 3.75e-3


@pytest.fixture(scope="module")
def wheel_effects_sim(device, tmp_path_factory):
    """The default simulator (MuJoCo-Warp, 1 ms; its implicit contacts hold a steady rolling torque, where
    Featherstone's explicit friction chatters by 4e-3 N*m) of the 5-inch robot plus both wheel effects."""
    from dbee.asset import write_override
    from dbee.sim import FIVE_INCH_ASSET

    # The 5-inch robot: it rests on its wheels while they spin in place (conftest.five_inch_sim says why).
    values = {"rollingResistance": ROLLING_COEFFICIENT, "torqueSpeedSlope": TORQUE_SPEED_SLOPE}
    edits = {f"{s}_wheel_joint.dbee:wheel:{n}": str(v) for s in ("left", "right") for n, v in values.items()}
    override = tmp_path_factory.mktemp("wheel_effects") / "wheels.usda"
    write_override(FIVE_INCH_ASSET, edits, override)
    return Simulator(SimConfig(asset=override, world_count=4, device=device))


def test_rolling_resistance_is_the_steady_drive_torque(wheel_effects_sim):
    # Spinning in place (wheel references +-10 rad/s): the base stays upright (the two motor couples cancel on it,
    # measured pitch < 1e-4 rad), the sphere wheels roll without scrub and nothing else resists, so at steady state
    # each motor supplies exactly the rolling torque C_rr * N * r, N = (m g - F_z) / 2. Without the effect the
    # steady torque is 3e-5 N*m (measured). World 1 spins the other way; worlds 2 and 3 carry 30 % and 60 % of
    # the weight on the rotors (F_z = the thrust: arms at 0 rad on an upright base), which takes it off the wheels.
    sim = wheel_effects_sim
    r = sim.robot
    assert sim.robot.wheel_rolling_resistance == (ROLLING_COEFFICIENT,) * 2
    np.testing.assert_allclose(sim.params.wheel_rolling_resistance.numpy(), ROLLING_COEFFICIENT, rtol=1e-6)
    grid = np.linspace(1000.0, 2000.0, 20001)
    thrust_curve = np.array([r.thrust(p) for p in grid])
    command = np.zeros((sim.world_count, 6))
    for w, share in enumerate((0.0, 0.0, 0.3, 0.6)):
        pwm = grid[np.argmax(thrust_curve >= share * r.total_mass * 9.81 / 2)] if share else 1000.0
        speed = float(rotor_speed_for_pwm(pwm, r))
        command[w, :2] = (speed, -speed)
    spin = np.array([1.0, -1.0, 1.0, 1.0])
    command[:, 2:4] = 10.0 * np.stack([spin, -spin], axis=1)
    sim.reset(command=command)
    sim.set_command(command)
    torque, thrust, pitch = [], [], []
    for _ in range(60):  # 1.2 s: the yaw spin-up settles (PI overshoot) within ~1 s
        state = sim.step()
        torque.append(state.actuators.wheel_torque.numpy().copy())
        thrust.append(state.actuators.thrust.numpy().sum(axis=1))
        pitch.append(2.0 * np.arcsin(read_base(sim, state).base_quaternion[:, 1]))
    sim.check_finite()
    tail = slice(-15, None)  # the last 0.3 s
    load = 0.5 * (r.total_mass * sim.config.gravity - np.mean(thrust[tail], axis=0))  # [N] per wheel
    expected = ROLLING_COEFFICIENT * load * r.wheel_radius[0]  # [N*m] 5.56e-3 at the full weight
    assert np.abs(pitch).max() < 1e-3
    # Measured within 0.8 % of C_rr N r (5.530e-3 vs 5.559e-3 N*m at full weight, 3.883e-3 vs 3.914e-3 at 30 % and
    # 2.251e-3 vs 2.236e-3 at 60 % thrust); 3 % allowed. The sign follows each wheel's rolling direction.
    mean = np.mean(torque[tail], axis=0)
    np.testing.assert_allclose(mean, (expected * spin)[:, None] * [1.0, -1.0], rtol=0.03)
    assert mean[0, 0] == pytest.approx(ROLLING_COEFFICIENT * r.total_mass * 9.81 / 2 * r.wheel_radius[0], rel=0.03)


def test_back_emf_caps_the_wheel_speed_at_the_no_load_speed(wheel_effects_sim):
    # In free fall (idle rotors, from 1 m: no contact for 0.44 s, so no load and no rolling resistance) a wheel
    # under full command (100 rad/s, near the 105 rad/s top speed the asset declares) speeds up until the
    # back-EMF band's top tau_s - b*w reaches zero: w = tau_s / b = 40 rad/s. A 30 rad/s reference lies inside
    # the band and is tracked. Worlds 0-2 counter-rotate their wheels so the base feels no net couple; world 3
    # does not (its base turns, but the band acts on the encoder's relative speed, so the cap is the same).
    sim = wheel_effects_sim
    tau_s, b = sim.robot.wheel_torque_limit[0], TORQUE_SPEED_SLOPE
    np.testing.assert_allclose(sim.params.wheel_torque_speed_slope.numpy(), b, rtol=1e-6)
    sim.reset(base_position=(0.0, 0.0, 1.0))
    references = np.array([[100.0, -100.0], [-100.0, 100.0], [30.0, -30.0], [100.0, -30.0]])
    command = np.zeros((sim.world_count, 6))
    command[:, 2:4] = references
    sim.set_command(command)
    states = sim.rollout([sim.command] * 15)  # every physics step of 0.3 s
    sim.check_finite(states[-1])
    speed = np.array([s.actuators.wheel_speed.numpy() for s in states[1:]])  # (steps, world, wheel)
    torque = np.array([s.actuators.wheel_torque.numpy() for s in states[1:]])
    assert read_base(sim, states[-1]).base_position[:, 2].min() > 0.5  # still falling, far from the ground
    no_load = tau_s / b
    full = np.abs(references) == 100.0
    # After 0.2 s: the saturated wheels sit at the no-load speed (measured within 6e-5 rad/s; 1e-3 relative
    # allowed), the others near their reference (the PI's integral still settling them: 0.7 %; 2 % allowed).
    last = speed[200:]
    np.testing.assert_allclose(np.abs(last[:, full]), no_load, rtol=1e-3)
    np.testing.assert_allclose(last[:, ~full], np.broadcast_to(references[~full], last[:, ~full].shape), rtol=0.02)
    # Every applied torque lies in the band at the speed it was computed from (the encoder speed of the same
    # physics step): -tau_s - b*w <= tau <= tau_s - b*w, float32 rounding 1e-6 N*m.
    assert np.all(torque <= tau_s - b * speed + 1e-6) and np.all(torque >= -tau_s - b * speed - 1e-6)
    # And the band binds (the check above could fail): the torque ramps at the 5 N*m/s slew limit up to ~27 rad/s,
    # meets the falling top of the band and follows it from there (measured from 33 rad/s on) down to zero at 40.
    binding = full[None] & (np.abs(speed) > 30.0) & (np.abs(speed) < 39.9)
    assert binding.sum() >= 24  # 4 physics steps or more for each of the 6 wheels under full command
    np.testing.assert_allclose(np.abs(torque[binding]), tau_s - b * np.abs(speed[binding]), atol=1e-6)


def test_asset_switches_the_rotor_drag_torque_on(device, tmp_path):
    # dbee:rotor:dragTorqueEnabled (unauthored: off) written through the editing API turns on the same kernel term
    # as SimConfig.rotor_drag_torque: with unequal rotor speeds (net drag yaw torque -k (T_left - T_right)) the
    # trajectory equals the config-switched one bit for bit and differs from the declared model's.
    from dbee.asset import write_override
    from dbee.sim import DEFAULT_ASSET

    override = tmp_path / "drag.usda"
    write_override(
        DEFAULT_ASSET, {f"{s}_arm.dbee:rotor:dragTorqueEnabled": "true" for s in ("left", "right")}, override
    )
    common = dict(world_count=1, device=device, solver="featherstone", physics_dt=5.0e-4)
    sims = {
        "off": Simulator(SimConfig(**common)),
        "config": Simulator(SimConfig(rotor_drag_torque=True, **common)),
        "asset": Simulator(SimConfig(asset=override, **common)),
    }
    assert {k: s.rotor_drag_torque for k, s in sims.items()} == {"off": False, "config": True, "asset": True}
    assert sims["asset"].robot.drag_torque_enabled and not sims["off"].robot.drag_torque_enabled
    command = np.array([700.0, -450.0, 0.0, 0.0, 0.0, 0.0])  # [rad/s] PWM 2000 (clipped) and 1900 us: 4.03, 3.42 N
    poses, yaw_rate = {}, {}
    for name, sim in sims.items():
        sim.reset(base_position=(0.0, 0.0, 1.0), command=command)
        sim.set_command(command)
        for _ in range(5):  # 0.1 s in the air from 1 m: no contact
            state = sim.step()
        poses[name] = state.physics.body_q.numpy()
        yaw_rate[name] = state.physics.body_qd.numpy()[sim.index.base_body.numpy()[0], 5]
    np.testing.assert_array_equal(poses["asset"], poses["config"])
    # The left rotor (spin +1) makes more thrust, so the net reaction -k (T_left - T_right) = -7.3e-3 N*m turns the
    # robot clockwise: measured yaw rate -0.139 rad/s after 0.1 s, where the declared model has 0.
    assert abs(yaw_rate["off"]) < 1e-4
    assert yaw_rate["config"] < -0.1


def test_the_papers_robot_is_an_inverted_pendulum(sim):
    """Its CoM 0.14 m above the axle (SPEC §6): unpowered and nudged back by 2 degrees, it falls back, and the
    fall starts as a pendulum's: theta'' = m g h sin(theta) / I_contact, so the lean at least doubles in 0.3 s
    (e-folding time sqrt(I / (m g h)) ~ 0.1 s) and passes 30 degrees within 1 s."""
    nudge = np.radians(-2.0)
    quat = (0.0, np.sin(nudge / 2), 0.0, np.cos(nudge / 2))  # about body y: negative leans back
    sim.reset(base_orientation=np.tile(quat, (sim.world_count, 1)))
    log = run(sim, 50)
    q = log["quaternion"]
    pitch = 2.0 * np.arctan2(q[..., 1], q[..., 3])  # (steps, worlds), pure rotation about y
    assert np.all(pitch[15] < 2.0 * nudge)  # after 0.3 s
    assert np.all(pitch.min(axis=0) < np.radians(-30.0))
