"""kernels/articulation.py against closed forms: the block mass-matrix solve against a dense solve, the penetration
functions against hand values, and the solve's tape gradient against its transpose (d(w . M^-1 r)/dr = M^-T w)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from dbee.kernels.articulation import (
    apply_inverse_mass,
    columns4,
    factor_mass,
    point_box_penetration,
    sphere_box_penetration,
)


@wp.kernel
def solve_kernel(
    blocks: wp.array(dtype=wp.mat33),
    joint_v: wp.array(dtype=wp.vec3),
    joint_w: wp.array(dtype=wp.vec3),
    diagonal: wp.array(dtype=wp.vec4),
    rhs: wp.array(dtype=float),
    weights: wp.array(dtype=float),
    # outputs
    solution: wp.array(dtype=float),
    loss: wp.array(dtype=float),
):
    jv = columns4(joint_v[0], joint_v[1], joint_v[2], joint_v[3])
    jw = columns4(joint_w[0], joint_w[1], joint_w[2], joint_w[3])
    d = diagonal[0]
    d_inv = wp.vec4(1.0 / d[0], 1.0 / d[1], 1.0 / d[2], 1.0 / d[3])
    a_inv, b_red, s_inv = factor_mass(blocks[0], blocks[1], blocks[2], jv, jw, d_inv)
    rv = wp.vec3(rhs[0], rhs[1], rhs[2])
    rw = wp.vec3(rhs[3], rhs[4], rhs[5])
    rj = wp.vec4(rhs[6], rhs[7], rhs[8], rhs[9])
    xv, xw, xj = apply_inverse_mass(a_inv, b_red, s_inv, jv, jw, d_inv, rv, rw, rj)
    total = float(0.0)
    for i in range(3):
        solution[i] = xv[i]
        solution[3 + i] = xw[i]
        total += weights[i] * xv[i] + weights[3 + i] * xw[i]
    for j in range(4):
        solution[6 + j] = xj[j]
        total += weights[6 + j] * xj[j]
    loss[0] = total


def random_mass_matrix(rng) -> np.ndarray:
    """A symmetric positive-definite 10x10 matrix of the robot's block form: joints couple only to the base."""
    d = rng.uniform(1e-4, 1e-2, 4)
    cols = rng.normal(0.0, 0.01, (6, 4))
    root = rng.normal(0.0, 0.3, (6, 6))
    m = np.zeros((10, 10))
    m[:6, :6] = root @ root.T + 0.05 * np.eye(6) + cols @ np.diag(1.0 / d) @ cols.T
    m[:6, 6:], m[6:, :6] = cols, cols.T
    m[6:, 6:] = np.diag(d)
    return m


def run_solve(device, m, rhs, weights):
    blocks = np.stack([m[:3, :3], m[:3, 3:6], m[3:6, 3:6]]).astype(np.float32)
    arrays = dict(
        blocks=wp.array(blocks, dtype=wp.mat33, device=device),
        joint_v=wp.array(m[:3, 6:].T.astype(np.float32), dtype=wp.vec3, device=device),
        joint_w=wp.array(m[3:6, 6:].T.astype(np.float32), dtype=wp.vec3, device=device),
        diagonal=wp.array(np.diag(m)[6:][None].astype(np.float32), dtype=wp.vec4, device=device),
        rhs=wp.array(rhs.astype(np.float32), dtype=float, device=device, requires_grad=True),
        weights=wp.array(weights.astype(np.float32), dtype=float, device=device),
    )
    solution = wp.zeros(10, dtype=float, device=device, requires_grad=True)
    loss = wp.zeros(1, dtype=float, device=device, requires_grad=True)
    tape = wp.Tape()
    with tape:
        wp.launch(solve_kernel, 1, inputs=list(arrays.values()), outputs=[solution, loss], device=device)
    tape.backward(loss)
    return solution.numpy(), arrays["rhs"].grad.numpy()


def test_block_solve_matches_a_dense_solve_and_its_gradient_is_the_transpose(device):
    rng = np.random.default_rng(7)
    for _ in range(3):
        m = random_mass_matrix(rng)
        rhs, weights = rng.normal(size=10), rng.normal(size=10)
        solution, grad = run_solve(device, m, rhs, weights)
        exact = np.linalg.solve(m, rhs)
        assert solution == pytest.approx(exact, rel=2e-3, abs=2e-3 * np.abs(exact).max())
        adjoint = np.linalg.solve(m.T, weights)
        assert grad == pytest.approx(adjoint, rel=2e-3, abs=2e-3 * np.abs(adjoint).max())


@wp.kernel
def penetration_kernel(
    points: wp.array(dtype=wp.vec3),
    radius: float,
    box_centre: wp.vec3,
    box_half: wp.vec3,
    # outputs
    depth: wp.array(dtype=float),
    normal: wp.array(dtype=wp.vec3),
    point_depth: wp.array(dtype=float),
):
    i = wp.tid()
    d, n = sphere_box_penetration(points[i], radius, box_centre, box_half)
    depth[i] = d
    normal[i] = n
    pd, pn = point_box_penetration(points[i], box_centre, box_half)
    point_depth[i] = pd


def test_penetration_against_hand_values(device):
    # a 1 x 1 x 0.1 m slab with its top at z = 0 (the flat tile) and a 5.8 cm wheel
    r, centre, half = 0.058, wp.vec3(0.0, 0.0, -0.05), wp.vec3(0.5, 0.5, 0.05)
    points = np.array(
        [
            [0.1, 0.2, 0.050],  # above the top face: depth r - 0.05
            [0.5 + 0.03, 0.0, 0.04],  # beyond the x = 0.5 edge: the edge's distance sqrt(0.03^2 + 0.04^2) = 0.05
            [0.1, 0.0, -0.01],  # centre inside, 1 cm below the top: out through the top, depth r + 0.01
        ],
        np.float32,
    )
    n = len(points)
    depth, normal, point_depth = (wp.zeros(n, dtype=t, device=device) for t in (float, wp.vec3, float))
    wp.launch(penetration_kernel, n, inputs=[wp.array(points, dtype=wp.vec3, device=device), r, centre, half],
              outputs=[depth, normal, point_depth], device=device)  # fmt: skip
    assert depth.numpy() == pytest.approx([r - 0.05, r - 0.05, r + 0.01], abs=1e-6)
    assert normal.numpy()[0] == pytest.approx([0.0, 0.0, 1.0], abs=1e-6)
    assert normal.numpy()[1] == pytest.approx([0.6, 0.0, 0.8], abs=1e-5)  # from the edge to the centre
    assert normal.numpy()[2] == pytest.approx([0.0, 0.0, 1.0], abs=1e-6)
    # a point outside: minus its largest per-axis separation (0.05 above; 0.04 above beats 0.03 beyond the edge)
    assert point_depth.numpy() == pytest.approx([-0.05, -0.04, 0.01], abs=1e-6)


@pytest.mark.parametrize("posture", ["frame", "rotors"])
def test_step_adjoint_through_frame_and_rotor_contacts_matches_finite_differences(device, posture):
    """articulated_step's adjoint against central differences where the contacts that run in loops carry the load:
    the base box's bottom corners 2 mm into the ground (the wheels' contact material zeroed, else their deeper
    spring lifts the frame off), or a rim point of each propeller disc 2 mm in (leaning back 80 degrees, as a fallen
    robot lies). Those loops carry the generalised velocity from contact to contact, and Warp differentiates such a
    loop right only with a constant bound (kernels/articulation.py): with the arrays' lengths as bounds the rotor
    posture's Jacobian of the twist read -29.5 where central differences give -76.9."""
    from conftest import assert_adjoints_match
    from dbee.kernels.articulation import articulated_step

    from dbee.sim import SimConfig, Simulator

    sim = Simulator(SimConfig(world_count=1, device=device, solver="fused", requires_grad=True))
    fused, model = sim.solver, sim.model
    if posture == "frame":
        sim.reset(base_position=(0.0, 0.0, 0.018), base_velocity=(0.3, 0.0, -0.2))
        for name in ("ke", "kd", "kf"):
            values = getattr(model, f"shape_material_{name}").numpy()
            values[fused.wheel_shapes.numpy().ravel()] = 0.0
            getattr(model, f"shape_material_{name}").assign(values)
    else:
        leaning = (0.0, -np.sin(np.radians(40.0)), 0.0, np.cos(np.radians(40.0)))  # -80 deg about y
        sim.reset(base_position=(0.0, 0.0, 0.071), base_orientation=leaning, base_velocity=(0.3, 0.0, -0.2))
    state, out = sim.states[0].physics, sim.new_state().physics
    inputs = fused.kernel_inputs(state, sim.config.physics_dt)
    outputs = [out.joint_q, out.joint_qd, out.body_q, out.body_qd]
    wp.launch(articulated_step, 1, inputs=inputs, outputs=outputs, device=device)
    base_v = out.joint_qd.numpy()[2]
    assert base_v > -0.2 + 0.01  # the contacts pushed back: the fall's 0.2 m/s slowed within one 1 ms step
    assert_adjoints_match(articulated_step, 1, inputs, outputs, {"joint_qd": 1e-3, "joint_q": 1e-4},
                          ("joint_qd_out",), device, atol=0.2)  # fmt: skip
