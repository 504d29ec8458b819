"""The observation the runtime builds from MAVLink telemetry equals the task's observation for the same
simulator state: the simulated vehicle encodes the task's state as ArduPilot would send it (packed and
parsed, so float32 fields and frame conversions are exercised), the runtime's TelemetryStore and
ObservationBuilder rebuild the observation, step after step on the 8 cm gap."""

from __future__ import annotations

import numpy as np
import pytest
from dbee.tasks.stair import StairTask, StairTaskConfig

from dbee.deploy.contract import RobotGeometry, SensingConfig
from dbee.deploy.link import ManualClock, mavlink
from dbee.deploy.observer import ObservationBuilder, RobotState
from dbee.deploy.sim_vehicle import SimVehicle, VehicleConfig
from dbee.deploy.telemetry import TelemetryStore
from dbee.deploy.vehicle_backend import NewtonBackend
from dbee.observation import NO_SENSING_NOISE
from dbee.sim import FIVE_INCH_ASSET

STEPS = 30
# A drive that moves, pitches, spins and touches: wheels forward, tilts back, some thrust, then a turn.
ACTIONS = [np.array([0.04, 0.04, -0.2, -0.2, 0.3, 0.3])] * 15 + [np.array([0.02, 0.05, 0.1, 0.1, 0.2, 0.25])] * 15


def _roundtrip(vehicle: SimVehicle, parser, name: str):
    """Encode, pack with a sequence number and parse back: the bytes the runtime would receive."""
    packet = vehicle.encode(name).pack(vehicle.link.mav)
    vehicle.link.mav.seq = (vehicle.link.mav.seq + 1) % 256
    return parser.parse_char(packet)


@pytest.fixture(scope="module")
def task():
    cfg = StairTaskConfig(
        world_count=1,
        device="cpu",
        terrain="gap8",
        stair_distance=0.35,
        micro_geometry=False,
        randomization=0.0,
        physics_dt=2.0e-3,
        use_cuda_graph=False,
        # The 5-inch robot: it rests on its wheels through this open-loop drive; the paper's robot, an inverted
        # pendulum, topples and the task restarts the episode halfway through the comparison.
        asset=FIVE_INCH_ASSET,
        sensing=NO_SENSING_NOISE,  # the runtime builds the exact observation; the task's noise is training's
    )
    return StairTask(cfg)


@pytest.mark.parametrize("variant", ["scan6x6"])
def test_observation_from_mavlink_equals_the_task_observation(task, variant):
    clock = ManualClock()
    vehicle = SimVehicle(VehicleConfig(connect="udpout:127.0.0.1:9"), NewtonBackend(sim=task.sim), clock)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    geometry = RobotGeometry.from_asset(FIVE_INCH_ASSET)
    store = TelemetryStore(geometry.wheel_radius)
    sensing = SensingConfig(
        scan=task.cfg.scan, contact_margin=task.cfg.contact_margin, contact_history=task.cfg.contact_history
    )
    builder = ObservationBuilder(task.layout, task.terrain, task.goal.numpy()[0], geometry, sensing)
    task.reset()
    store.ingest(_heartbeat(vehicle, parser), 0)

    # Step 0 (reset): one encoder sample gives no speed yet; the robot is at rest, so build from the state.
    vehicle.state = vehicle.backend.state()
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "WHEEL_DISTANCE"):
        assert store.ingest(_roundtrip(vehicle, parser, name), clock.now_us())
    s = vehicle.state
    at_rest = RobotState(s.position, s.quaternion, s.velocity, s.angular_velocity, np.zeros(2))
    obs = builder.build(at_rest, np.zeros(6), restart=True)
    np.testing.assert_allclose(obs, task.obs_t[0].numpy(), atol=2e-5)

    slices = task.layout.slices()
    others = np.ones(task.layout.size, bool)
    others[slices["wheel_speed"]] = False
    worst, worst_encoder, worst_instant, contacts = 0.0, 0.0, 0.0, set()
    angle = vehicle.state.wheel_angle
    for k in range(STEPS):
        action = ACTIONS[k]
        task.step(np.asarray(action, np.float32).reshape(1, 6))
        clock.advance_us(20_000)
        vehicle.state = vehicle.backend.state()
        encoder = (vehicle.state.wheel_angle - angle) / 0.02  # [rad/s] the mean joint rate over the period
        angle = vehicle.state.wheel_angle
        for name in ("ATTITUDE", "LOCAL_POSITION_NED", "WHEEL_DISTANCE"):
            assert store.ingest(_roundtrip(vehicle, parser, name), clock.now_us()), name
        ours = builder.build(store.robot_state(), np.clip(action, -1.0, 1.0))
        theirs = task.obs_t[0].numpy()
        worst = max(worst, float(np.abs(ours - theirs)[others].max()))
        wheel = ours[slices["wheel_speed"]]
        worst_encoder = max(worst_encoder, float(np.abs(wheel - encoder).max()))
        # The task observes the instantaneous joint rate; an encoder gives the mean over its sample interval.
        worst_instant = max(worst_instant, float(np.abs(wheel - theirs[slices["wheel_speed"]]).max()))
        contacts.add(tuple(theirs[slices["wheel_contact"]]))
    assert worst < 1e-4, f"observation terms other than wheel speed differ by {worst:.3g}"
    assert worst_encoder < 1e-3, f"wheel speed differs from the mean joint rate by {worst_encoder:.3g} rad/s"
    assert len(contacts) > 1, "the drive should lift a wheel off the terrain at some point"
    print(
        f"max |MAVLink - task| {worst:.2e} (terms but wheel speed); wheel speed vs mean joint rate "
        f"{worst_encoder:.1e} rad/s, vs instantaneous {worst_instant:.2f} rad/s; contact flags seen {contacts}"
    )


def _heartbeat(vehicle: SimVehicle, parser):
    msg = vehicle.link.mav.heartbeat_encode(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
    return parser.parse_char(msg.pack(vehicle.link.mav))
