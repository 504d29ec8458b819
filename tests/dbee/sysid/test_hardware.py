"""dbee.sysid.hardware: the paper's hardware figures against the model, and the identified effect's override."""

from __future__ import annotations

import numpy as np
import pytest

from dbee.asset import load_robot_params, open_stage, robot_heights
from dbee.sim import DEFAULT_ASSET
from dbee.sysid.hardware import PAPER_TRIALS, decouple_1_hold_thrust, explain, write_both_rotors_override


@pytest.fixture(scope="module")
def robot():
    return load_robot_params(open_stage(DEFAULT_ASSET))


def hold(robot) -> float:
    heights = robot_heights(open_stage(DEFAULT_ASSET))
    return decouple_1_hold_thrust(robot, heights.com[2], heights.pivot, robot.wheel_radius[0])


def test_the_static_balance_at_minus_80_degrees(robot):
    # m g h sin(80) = F (d sin(75) + r sin(5)): 31.57 * 0.14 * 0.985 / (0.40 * 0.966 - 0.058 * 0.087) = 11.4 N
    assert hold(robot) == pytest.approx(31.57 * 0.14 * np.sin(np.radians(80)) / (0.4 * np.sin(np.radians(75))
                                        - 0.058 * np.sin(np.radians(5))), rel=2e-3)  # fmt: skip


def test_the_table_read_per_rotor_is_refuted_by_every_trial(robot):
    """Even with nothing else drawing power, two rotors at the trials' mean PWMs draw more than the whole robot
    measured: the residual is not the wheels'."""
    by_name = {e.candidate: e for e in explain(robot, hold(robot))}
    per_rotor = by_name["per_rotor"]
    assert per_rotor.aux_power == 0.0
    assert min(per_rotor.error.values()) > 60.0
    # Read for both rotors, the table explains the decoupled trials with 21 W for the rest of the robot and
    # predicts the RL trial within 10 W, with no parameter fitted to it.
    both = by_name["both_rotors"]
    assert 0.0 < both.aux_power < 40.0
    assert abs(both.error["rl"]) < 10.0 and max(abs(v) for v in both.error.values()) < 12.0
    # Every candidate is checked on the RL trial it was not fitted on.
    assert {t.name for t in PAPER_TRIALS} == set(both.predicted)


def test_the_override_halves_each_rotors_table(robot, tmp_path):
    out = tmp_path / "both.usda"
    write_both_rotors_override(DEFAULT_ASSET, out)
    halved = load_robot_params(open_stage(out))
    for k in range(2):
        np.testing.assert_allclose(halved.thrust_polynomial[k], 0.5 * np.array(robot.thrust_polynomial[k]))
        np.testing.assert_allclose(halved.power_polynomial[k], 0.5 * np.array(robot.power_polynomial[k]))
    # Under this reading the robot barely lifts itself at full throttle: thrust/weight 1.05 at 2000 us.
    assert 2.0 * halved.thrust(2000.0) / (halved.total_mass * 9.81) == pytest.approx(1.05, abs=0.01)
