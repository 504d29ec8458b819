"""The fused solver (dbee/articulated.py): closed-form flight, a robot at rest, the trajectory gap to MuJoCo (the
judge) on the same commands, and its refusals. Its tape gradients: tests/dbee/test_articulated_gradients.py."""

from __future__ import annotations

import numpy as np
import pytest

from dbee import terrain as terrains
from dbee.actuation import rotor_speed_for_pwm
from dbee.articulated import ArticulatedSolverError, FusedSolver
from dbee.sim import SimConfig, Simulator

WORLDS = 4


@pytest.fixture(scope="module")
def fused(device):
    return Simulator(SimConfig(world_count=WORLDS, device=device, solver="fused"))


def pitch_deg(body_q: np.ndarray) -> float:
    x, y, z, w = body_q[3:7]
    return float(np.degrees(np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))))


def angular_momentum(sim: Simulator, state) -> np.ndarray:
    """Total angular momentum [kg*m^2/s] of world 0 about its centre of mass, from the bodies' poses and twists."""
    m = sim.model
    count = m.body_count // sim.world_count
    q, qd = state.physics.body_q.numpy()[:count], state.physics.body_qd.numpy()[:count]
    mass, com, inertia = m.body_mass.numpy()[:count], m.body_com.numpy()[:count], m.body_inertia.numpy()[:count]
    total = np.zeros(3)
    centres = []
    for i in range(count):
        x, y, z, w = q[i, 3:7]
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])  # fmt: skip
        centres.append((q[i, :3] + rot @ com[i], rot @ inertia[i] @ rot.T))
    system_com = sum(mass[i] * centres[i][0] for i in range(count)) / mass.sum()
    for i in range(count):
        v, omega = qd[i, :3], qd[i, 3:]
        total += mass[i] * np.cross(centres[i][0] - system_com, v) + centres[i][1] @ omega
    return total


def test_free_fall_is_semi_implicit_euler(fused):
    """Rotors without thrust, 0.1 s from 1 m at rest: z_n = z_0 - g dt^2 n (n + 1) / 2, every body alike."""
    fused.reset(base_position=(0.0, 0.0, 1.0))
    fused.params.thrust_scale.zero_()
    try:
        fused.set_command(np.zeros(6))
        for _ in range(5):
            state = fused.step()
    finally:
        fused.params.thrust_scale.fill_(1.0)
    n, dt = 5 * fused.decimation, fused.config.physics_dt
    expected = 1.0 - fused.config.gravity * dt * dt * n * (n + 1) / 2
    z = state.physics.body_q.numpy()[:, 2].reshape(WORLDS, -1)[:, 0]
    assert z == pytest.approx(np.full(WORLDS, expected), abs=2e-6)
    vz = state.physics.body_qd.numpy()[:, 2]
    assert vz == pytest.approx(np.full(len(vz), -fused.config.gravity * n * dt), abs=1e-5)


def test_swinging_arms_in_flight_conserve_angular_momentum(fused):
    """Servos swing both arms by 0.6 rad with no thrust: internal torques only, so the total angular momentum about
    the centre of mass stays zero while the base counter-rotates."""
    fused.reset(base_position=(0.0, 0.0, 2.0))
    fused.params.thrust_scale.zero_()
    try:
        fused.set_command(np.array([0.0, 0.0, 0.0, 0.0, 0.6, 0.6]))
        peak_arm, worst = 0.0, 0.0
        for _ in range(10):
            state = fused.step()
            worst = max(worst, float(np.linalg.norm(angular_momentum(fused, state))))
            arm = fused.index.arm_body.numpy()[0, 0]
            inertia_y = float(fused.model.body_inertia.numpy()[arm][1, 1])
            rate = abs(state.physics.body_qd.numpy()[arm, 4] - state.physics.body_qd.numpy()[0, 4])
            peak_arm = max(peak_arm, inertia_y * rate)
        base_pitch = pitch_deg(state.physics.body_q.numpy()[0])
    finally:
        fused.params.thrust_scale.fill_(1.0)
    assert peak_arm > 1e-4  # the arms really swung (their own momentum about the pivot, kg*m^2/s)
    assert abs(base_pitch) > 0.5  # and the base answered
    assert worst < 0.01 * peak_arm


def test_standing_robot_holds_still_at_its_sag(fused):
    """At rest on flat ground for 1 s: no creep (the wheels' contacts are solved together) and the wheels sink by
    (weight - idle thrust) / (2 ke), the penalty spring's static deflection."""
    fused.reset()
    fused.set_command(np.zeros(6))
    for _ in range(50):
        state = fused.step()
    base = state.physics.body_q.numpy()[fused.index.base_body.numpy()]
    assert np.abs(base[:, :2]).max() < 1e-6
    weight = fused.robot.total_mass * fused.config.gravity
    idle = float(state.actuators.thrust.numpy()[0].sum())  # the table's 2.3 N per rotor at 1000 us
    wheel = fused.index.wheel_body.numpy()[0, 0]
    ke = float(fused.model.shape_material_ke.numpy()[fused.solver.wheel_shapes.numpy()[0, 0]])
    radius = fused.solver.wheel_radius
    sag = radius - state.physics.body_q.numpy()[wheel, 2]
    assert sag == pytest.approx((weight - idle) / (2.0 * ke), rel=0.02)


def run_commands(sim: Simulator, command: np.ndarray, steps: int) -> np.ndarray:
    """World 0's base (x, z, pitch [deg]) after each control step holding ``command`` from the default start."""
    sim.reset()
    sim.set_command(command)
    rows = []
    for _ in range(steps):
        q = sim.step().physics.body_q.numpy()[sim.index.base_body.numpy()[0]]
        rows.append((q[0], q[2], pitch_deg(q)))
    return np.array(rows)


@pytest.mark.parametrize("sim", ["default"], indirect=True)  # the judge: the MuJoCo task's simulator
def test_driving_on_flat_ground_tracks_mujoco(fused, sim):
    """Both wheels at 10 rad/s from rest for 0.4 s: the robot drives off and falls back (an inverted pendulum without
    a balancing controller). Measured 2026-12-25 (CPU): x 0.152 m both, pitch -72.02 deg against MuJoCo's -72.05."""
    assert sim.config.solver == "mujoco"
    command = np.array([0.0, 0.0, 10.0, 10.0, 0.0, 0.0])
    judge, ours = run_commands(sim, command, 20), run_commands(fused, command, 20)
    assert judge[-1, 2] < -60.0  # it did fall back
    assert np.abs(ours[:, 0] - judge[:, 0]).max() < 2e-3
    assert np.abs(ours[:, 2] - judge[:, 2]).max() < 0.5


@pytest.fixture(scope="module")
def gap_terrain(tmp_path_factory):
    path = tmp_path_factory.mktemp("fused") / "gap8.usda"
    terrains.write_usd(terrains.single_stair(0.08, 0.3), path)
    return path


def test_thrust_assisted_climb_tracks_mujoco(device, gap_terrain):
    """An 8 cm riser 0.3 m ahead: wheels at 12 rad/s, rotors at 0.9 of hover speed, servos at 0.3 rad. The robot
    meets the riser near 0.4 s and mounts it; measured 2026-12-25 (CPU) at 0.6 s: x 0.207 vs MuJoCo 0.214 m, z 0.071
    vs 0.078 m, pitch 31.9 vs 32.6 deg; by 0.8 s both stand on the tread (z 0.128-0.138 m)."""
    judge = Simulator(SimConfig(world_count=1, device=device, terrain=gap_terrain))
    ours = Simulator(SimConfig(world_count=1, device=device, terrain=gap_terrain, solver="fused"))
    w = 0.9 * float(rotor_speed_for_pwm(judge.robot.hover_pwm(), judge.robot))
    command = np.array([w, -w, 12.0, 12.0, 0.3, 0.3])
    a, b = run_commands(judge, command, 40), run_commands(ours, command, 40)
    assert a[-1, 1] > 0.12 and b[-1, 1] > 0.12  # both are up on the 8 cm tread (wheel centre 0.058 m above it)
    assert np.abs(b[:30, :2] - a[:30, :2]).max() < 0.012
    assert np.abs(b[:30, 2] - a[:30, 2]).max() < 3.0


def test_refuses_terrain_it_cannot_collide():
    static = np.array([0])
    shape_type = np.array([8])  # newton.GeoType.MESH: a triangle mesh collider
    with pytest.raises(ArticulatedSolverError, match="MESH.*boxes and the ground plane only"):
        FusedSolver._terrain_boxes(static, shape_type, np.ones((1, 3)), np.zeros((1, 7)), np.array([-1]))
    rotated = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.3826834, 0.9238795]])
    with pytest.raises(ArticulatedSolverError, match="rotated"):
        FusedSolver._terrain_boxes(static, np.array([7]), np.ones((1, 3)), rotated, np.array([-1]))
