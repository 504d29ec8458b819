"""The scripted drive-and-hop controller (dbee.manoeuvre): its burst timing on hand-made observations, the
schedule's lookup and files, and its refusals. No simulator: the end-to-end run on the
stair is tests/scripts/test_riser_manoeuvres.py."""

from __future__ import annotations

import math

import pytest
import torch

from dbee.baseline import CommandToAction, load_default_robot
from dbee.manoeuvre import (
    COOLING,
    FIRING,
    IDLE,
    LATCHED,
    WAITING,
    DriveHopController,
    Manoeuvre,
    ManoeuvreConfig,
    ManoeuvreGrid,
    RiserSchedule,
    load_drive_hop,
    manoeuvre_tensors,
    write_schedule,
)
from dbee.observation import ObservationLayout
from dbee.sensors import HeightScanConfig

LAYOUT = ObservationLayout("scan6x6")
SCAN = HeightScanConfig()
BASE_HEIGHT = 0.05  # [m] above the terrain under the base: what the scan reads on level ground


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def observation(rise_by_row: dict[int, float] | None = None, worlds: int = 1) -> torch.Tensor:
    """Level, upright, goal straight ahead; the terrain at the given scan rows raised by the given rise [m]."""
    obs = torch.zeros(worlds, LAYOUT.size)
    s = LAYOUT.slices()
    obs[:, s["projected_gravity"]] = torch.tensor([0.0, 0.0, -1.0])
    obs[:, s["goal_command"]] = torch.tensor([1.0, 0.0, 0.0])
    scan = torch.full((worlds, SCAN.rows, SCAN.columns), BASE_HEIGHT)
    for row, rise in (rise_by_row or {}).items():
        scan[:, row, :] -= rise
    obs[:, s["height_scan"]] = scan.reshape(worlds, -1)
    return obs


def controller(robot, config: ManoeuvreConfig | None = None, **fields) -> DriveHopController:
    config = config if config is not None else ManoeuvreConfig()
    return DriveHopController(manoeuvre_tensors([Manoeuvre(**fields)], "cpu"), LAYOUT, config, robot=robot)


def test_a_burst_starts_where_the_trigger_row_sees_the_riser_and_lasts_its_steps(robot):
    config = ManoeuvreConfig(refractory_steps=3)
    c = controller(robot, config, trigger_row=4, burst_delay=2, burst_steps=3, burst_pwm=1800.0, burst_lean=0.2)
    to_action = CommandToAction(robot)
    stages, pwms, rotor_actions = [], [], []
    # Steps 0-1 level; 2-3 the riser in the front row only; from step 4 in rows 4 and 5.
    for step in range(14):
        rows = {} if step < 2 else ({5: 0.06} if step < 4 else {5: 0.06, 4: 0.06})
        action = c(observation(rows))
        stages.append(int(c.stage[0]))
        pwms.append(float(c.pwm[0]))
        rotor_actions.append(float(action[0, 4]))
    # Latched at step 2; armed at step 4; its two delay steps 4-5; firing 6-8; cooling 3 steps; then idle again.
    assert stages[:2] == [IDLE, IDLE]
    assert stages[2:4] == [LATCHED, LATCHED]
    assert stages[4:6] == [WAITING, WAITING]
    assert pwms[:6] == [config.idle_pwm] * 6
    assert pwms[6:9] == [1800.0] * 3 and pwms[9] == config.idle_pwm
    # The stage after each call: firing through step 7, cooling from the last burst step on for the 3 refractory
    # steps 9-11 (no latch in them), idle at the end of step 11. At step 12 the riser, still in rows 4 and 5,
    # latches and arms the next burst in the one call.
    assert stages[6:8] == [FIRING, FIRING]
    assert stages[8:11] == [COOLING] * 3 and stages[11] == IDLE
    assert stages[12] == WAITING
    assert int(c.bursts[0]) == 1
    expected = float(to_action.rotor_speed(torch.tensor(1800.0)) / to_action.mapping.rotor_scale)
    assert rotor_actions[6] == pytest.approx(expected)
    assert rotor_actions[0] == pytest.approx(float(to_action.rotor_speed(torch.tensor(1000.0))) / 500.0)


def test_the_burst_leans_the_arms_in_the_world_frame(robot):
    c = controller(robot, trigger_row=5, burst_delay=0, burst_steps=2, burst_lean=0.3)
    obs = observation({5: 0.06})
    pitch = math.radians(-20.0)  # leaning back: g_x = -sin(20 deg)
    obs[:, LAYOUT.slices()["projected_gravity"]] = torch.tensor([math.sin(pitch), 0.0, -math.cos(pitch)])
    action = c(obs)
    assert int(c.stage[0]) == FIRING
    tilt = float(action[0, 2]) * (math.pi / 2)
    assert tilt == pytest.approx(0.3 - pitch, abs=1e-5)  # sigma = lean - theta (no pitch rate)
    assert float(action[0, 2]) == float(action[0, 3])


def test_a_zero_step_burst_only_drives_and_the_wheels_slew(robot):
    config = ManoeuvreConfig(wheel_acceleration=30.0)
    c = controller(robot, config, wheel_speed=40.0, trigger_row=5, burst_steps=0)
    for _ in range(3):
        action = c(observation({5: 0.06}))
        assert float(c.pwm[0]) == config.idle_pwm
    assert int(c.bursts[0]) == 0
    # 30 rad/s^2 over three 20 ms steps: 1.8 rad/s on both wheels, straight ahead.
    assert float(action[0, 0]) * 500.0 == pytest.approx(1.8, abs=1e-5)
    assert float(action[0, 1]) == pytest.approx(float(action[0, 0]))


def test_reset_clears_only_the_masked_worlds(robot):
    points = [Manoeuvre(trigger_row=5, burst_steps=4)] * 2
    c = DriveHopController(manoeuvre_tensors(points, "cpu"), LAYOUT, robot=robot)
    c(observation({5: 0.06}, worlds=2))
    assert c.stage.tolist() == [FIRING, FIRING]
    c.reset(torch.tensor([True, False]))
    assert c.stage.tolist() == [IDLE, FIRING]
    assert c.bursts.tolist() == [0, 1]


def test_the_schedule_sizes_the_burst_by_the_measured_rise(robot):
    schedule = RiserSchedule(
        (0.03, 0.06, 0.09),
        (Manoeuvre(burst_steps=3), Manoeuvre(burst_steps=6), Manoeuvre(burst_steps=9, burst_pwm=2000.0)),
    )
    chosen = schedule.lookup(torch.tensor([0.02, 0.034, 0.036, 0.07, 0.3]))
    assert chosen["burst_steps"].tolist() == [3, 3, 6, 9, 9]  # 5 mm tolerance; above the table: the tallest
    assert chosen["burst_pwm"].tolist()[-1] == 2000.0
    c = DriveHopController(manoeuvre_tensors([Manoeuvre(burst_steps=1)], "cpu"), LAYOUT, schedule=schedule, robot=robot)
    c(observation({5: 0.05}))
    assert int(c.latched["burst_steps"][0]) == 6
    assert float(c.latched_rise[0]) == pytest.approx(0.05, abs=1e-6)
    assert RiserSchedule.from_dict(schedule.to_dict()) == schedule


def test_schedule_files_round_trip_and_bad_ones_are_refused(tmp_path, robot):
    schedule = RiserSchedule((0.05,), (Manoeuvre(burst_steps=5),))
    path = tmp_path / "schedule.json"
    write_schedule(path, 35.0, schedule, ManoeuvreConfig(), {"test": True})
    c, data = load_drive_hop(path, LAYOUT, 3, "cpu")
    assert c.world_count == 3 and c.schedule == schedule
    assert c.manoeuvres["wheel_speed"].tolist() == [35.0] * 3 and data["source"] == {"test": True}
    with pytest.raises(ValueError, match="no such file"):
        load_drive_hop(tmp_path / "missing.json", LAYOUT, 1, "cpu")
    (tmp_path / "bad.json").write_text('{"schedule": {}}')
    with pytest.raises(ValueError, match="wheel_speed"):
        load_drive_hop(tmp_path / "bad.json", LAYOUT, 1, "cpu")


def test_bad_inputs_are_refused_with_the_field(robot):
    with pytest.raises(ValueError, match="6x6 height scan"):
        DriveHopController(manoeuvre_tensors([Manoeuvre()], "cpu"), ObservationLayout("paper23"), robot=robot)
    with pytest.raises(ValueError, match="trigger_row"):
        controller(robot, trigger_row=6)
    with pytest.raises(ValueError, match="observation has shape"):
        controller(robot)(torch.zeros(1, 23))
    with pytest.raises(ValueError, match="ascending"):
        RiserSchedule((0.06, 0.03), (Manoeuvre(), Manoeuvre()))
    with pytest.raises(ValueError, match="rise_threshold"):
        ManoeuvreConfig(rise_threshold=0.0)
    with pytest.raises(ValueError, match="burst_steps"):
        Manoeuvre(burst_steps=-1)
    with pytest.raises(ValueError, match="burst_pwm"):
        Manoeuvre(burst_pwm=float("nan"))


def test_the_grid_is_the_full_product():
    grid = ManoeuvreGrid(wheel_speed=(30.0, 50.0), trigger_row=(5,), burst_delay=(0, 1, 2), burst_steps=(4,),
                         burst_pwm=(1800.0, 2000.0), burst_lean=(0.0,))  # fmt: skip
    points = grid.points()
    assert len(points) == 12 and len(set(points)) == 12
    tensors = manoeuvre_tensors(points, "cpu")
    assert tensors["trigger_row"].dtype == torch.int64 and tensors["burst_pwm"].dtype == torch.float32
