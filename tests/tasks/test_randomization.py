"""Domain randomisation of a SemiImplicit simulator (the differentiable task's): the friction factor acts on the
robot/terrain pair, fixed bodies keep their nominal mass, spread 0 leaves the model as built. (The MuJoCo rule is
tested on the task in test_stair.py, the kernel's ranges and independent draws in tests/kernels.)"""

import numpy as np
import pytest
import warp as wp
from dbee.tasks.randomization import DomainRandomization

from dbee.sim import STATIC_SHAPE_FRICTION, SimConfig, Simulator


@pytest.fixture(scope="module")
def sim():
    return Simulator(SimConfig(world_count=8, device="cpu", solver="semi_implicit", physics_dt=5.0e-5))


def test_pair_friction_and_fixed_bodies(sim):
    model = sim.model
    mu0 = model.shape_material_mu.numpy().copy()
    mass0 = model.body_mass.numpy().copy()
    thrust0, servo0 = sim.params.thrust_scale.numpy().copy(), sim.params.servo_speed_limit.numpy().copy()
    shape_world, body_world = model.shape_world.numpy(), model.body_world.numpy()
    wheels = sim.index.wheel_body.numpy().ravel()
    try:
        randomizer = DomainRandomization(sim, 0.2, seed=3, fixed_bodies=wheels)
        randomizer.apply(wp.ones(8, dtype=bool, device="cpu"), wp.zeros(1, dtype=int, device="cpu"))
        mu = model.shape_material_mu.numpy()
        assert np.all(mu[shape_world == -1] == np.float32(STATIC_SHAPE_FRICTION))
        # SemiImplicit averages the pair: robot coefficient / 2 is the pair's, the nominal pair (the paper's
        # product 0.8 x 0.8) times the factor
        for w in range(8):
            pair = 0.5 * (mu[shape_world == w] + STATIC_SHAPE_FRICTION)
            assert np.ptp(pair) < 1e-6 and 0.64 * 0.8 - 1e-6 <= pair[0] <= 0.64 * 1.2 + 1e-6
        factor = model.body_mass.numpy() / mass0
        np.testing.assert_array_equal(factor[wheels], 1.0)
        others = np.setdiff1d(np.arange(body_world.size), wheels)
        assert factor[others].min() >= 0.8 - 1e-6 and factor[others].max() <= 1.2 + 1e-6
        assert factor[others].std() > 0.02
        # the per-episode record of each world's robot reads the same draws back
        drawn = randomizer.world_factors()
        for w in range(8):
            mine = others[body_world[others] == w]
            total = mass0[mine] @ factor[mine] / mass0[mine].sum()
            np.testing.assert_allclose(drawn["mass_factor"][w], total, rtol=1e-6)
            np.testing.assert_allclose(
                drawn["friction_factor"][w], 0.5 * (mu[shape_world == w][0] + STATIC_SHAPE_FRICTION) / 0.64, rtol=2e-4
            )
        np.testing.assert_allclose(drawn["thrust_scale"], sim.params.thrust_scale.numpy())
        assert drawn["servo_speed_factor"].shape == (8, 2)
        assert drawn["servo_speed_factor"].min() >= 0.8 - 1e-6 and drawn["servo_speed_factor"].max() <= 1.2 + 1e-6
    finally:
        model.shape_material_mu.assign(mu0)
        model.body_mass.assign(mass0)
        sim.params.thrust_scale.assign(thrust0)
        sim.params.servo_speed_limit.assign(servo0)


def test_spread_zero_changes_nothing(sim):
    mu0, mass0 = sim.model.shape_material_mu.numpy().copy(), sim.model.body_mass.numpy().copy()
    DomainRandomization(sim, 0.0, seed=3).apply(
        wp.ones(8, dtype=bool, device="cpu"), wp.zeros(1, dtype=int, device="cpu")
    )
    np.testing.assert_array_equal(sim.model.shape_material_mu.numpy(), mu0)
    np.testing.assert_array_equal(sim.model.body_mass.numpy(), mass0)
    for name, value in DomainRandomization(sim, 0.0, seed=3).world_factors().items():
        np.testing.assert_allclose(value, 1.0, err_msg=name)
    with pytest.raises(ValueError, match="randomization"):
        DomainRandomization(sim, 1.0, seed=3)
