"""The runtime's telemetry store: malformed, duplicated, out-of-order, foreign and invalid messages are
counted and dropped, never raised; wheel speeds come from consecutive encoder distances."""

from __future__ import annotations

import math

import numpy as np

from dbee.deploy.link import mavlink
from dbee.deploy.telemetry import TelemetryStore


class Sender:
    """Packs messages as one MAVLink system would send them; parses them as the runtime would receive them."""

    def __init__(self, system: int = 1):
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def packet(self, msg) -> bytes:
        return msg.pack(self.mav)

    def parse(self, data: bytes) -> list:
        return self.parser.parse_buffer(data) or []


def _heartbeat(s: Sender, armed: bool = False) -> bytes:
    mode = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return s.packet(
        s.mav.heartbeat_encode(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mode, 0, 4)
    )


def _feed(store: TelemetryStore, s: Sender, data: bytes, t_us: int) -> list[bool]:
    return [store.ingest(m, t_us) for m in s.parse(data)]


def test_duplicates_reordering_and_foreign_messages_are_counted_and_dropped():
    s, other = Sender(1), Sender(7)
    store = TelemetryStore()
    assert _feed(store, other, _heartbeat(other), 0) == [True]  # the first autopilot heard is the target...
    store = TelemetryStore(target_system=1, target_component=1)  # ...unless one is given
    assert _feed(store, s, _heartbeat(s, armed=True), 0) == [True] and store.armed
    a1 = s.packet(s.mav.attitude_encode(100, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    a2 = s.packet(s.mav.attitude_encode(120, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    a0 = s.packet(s.mav.attitude_encode(80, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    same_stamp = s.packet(s.mav.attitude_encode(120, 0.5, 0.2, 0.3, 0.0, 0.0, 0.0))
    assert _feed(store, s, a1, 1) == [True]
    assert _feed(store, s, a1, 2) == [False]  # the same bytes again
    assert _feed(store, s, a2, 3) == [True]
    assert _feed(store, s, a0, 4) == [False]  # older than the newest
    assert _feed(store, s, same_stamp, 5) == [False]  # a second sample for the same instant
    assert _feed(store, other, other.packet(other.mav.attitude_encode(500, 1, 1, 1, 0, 0, 0)), 6) == [False]
    assert store.latest["ATTITUDE"].msg.time_boot_ms == 120
    assert store.counts["duplicate"] == 2 and store.counts["out_of_order"] == 1 and store.counts["foreign"] == 1
    # An autopilot reboot (time stamps far back) is accepted as a new start, not as reordering.
    assert _feed(store, s, s.packet(s.mav.attitude_encode(50_000_000, 0, 0, 0, 0, 0, 0)), 7) == [True]
    assert _feed(store, s, s.packet(s.mav.attitude_encode(10, 0, 0, 0, 0, 0, 0)), 8) == [True]
    assert store.counts["time_reset"] == 1


def test_malformed_bytes_never_crash_and_valid_traffic_survives():
    s = Sender(1)
    store = TelemetryStore(target_system=1, target_component=1)
    rng = np.random.default_rng(0)
    good = s.packet(s.mav.attitude_encode(1000, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF  # CRC no longer matches
    truncated = good[:-5]
    noise = bytes(rng.integers(0, 256, 4000, dtype=np.uint8))
    nan = s.packet(s.mav.attitude_encode(1100, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0))
    for data in (nan, bytes(corrupt), truncated, noise):
        _feed(store, s, data, 10)
    assert store.counts["malformed"] >= 1 and store.counts["invalid"] == 1
    # The parser resynchronises: a frame length read from the noise swallows the next few packets (here
    # six), then traffic flows again.
    for stamp in range(1200, 1400, 20):
        _feed(store, s, s.packet(s.mav.attitude_encode(stamp, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0)), 20)
    assert store.latest["ATTITUDE"].msg.time_boot_ms == 1380


def test_wheel_speed_from_encoder_distances_and_ages():
    s = Sender(1)
    store = TelemetryStore(wheel_radius=(0.03, 0.03), target_system=1, target_component=1)
    _feed(store, s, _heartbeat(s), 0)
    _feed(store, s, s.packet(s.mav.wheel_distance_encode(1_000_000, 2, [0.0, 0.0] + [0.0] * 14)), 1_000)
    assert store.wheel_speed is None and store.robot_state() is None
    _feed(store, s, s.packet(s.mav.wheel_distance_encode(1_020_000, 2, [0.006, -0.003] + [0.0] * 14)), 21_000)
    assert np.allclose(store.wheel_speed, [10.0, -5.0], atol=1e-4)  # 6 mm in 20 ms on a 3 cm wheel
    _feed(store, s, s.packet(s.mav.attitude_encode(1020, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)), 21_000)
    _feed(store, s, s.packet(s.mav.local_position_ned_encode(1020, 1.0, 2.0, -0.03, 0.5, 0.0, 0.0)), 21_000)
    state = store.robot_state()
    assert np.allclose(state.position, [1.0, -2.0, 0.03], atol=1e-6)  # NED -> x north, y west, z up
    assert np.allclose(state.velocity, [0.5, 0.0, 0.0])
    assert store.ages_us(121_000) == {"ATTITUDE": 100_000, "POSITION": 100_000, "WHEEL_DISTANCE": 100_000}


def test_odometry_is_used_when_newer_and_its_body_velocity_is_rotated():
    s = Sender(1)
    store = TelemetryStore(target_system=1, target_component=1)
    yaw = math.radians(90)  # NED yaw 90 deg: facing east, i.e. the simulator's -y
    _feed(store, s, s.packet(s.mav.attitude_encode(1000, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)), 10)
    for stamp, t in ((1_000_000, 10), (1_020_000, 20)):
        _feed(store, s, s.packet(s.mav.wheel_distance_encode(stamp, 2, [0.0] * 16)), t)
    _feed(store, s, s.packet(s.mav.local_position_ned_encode(1000, 5.0, 5.0, 0.0, 0.0, 0.0, 0.0)), 20)
    q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]  # (w, x, y, z)
    odometry = s.mav.odometry_encode(1_000_000, 1, 12, 1.0, 2.0, -0.03, q, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0,
                                     [math.nan] * 21, [math.nan] * 21)  # fmt: skip
    assert _feed(store, s, s.packet(odometry), 30) == [True]
    state = store.robot_state()
    assert np.allclose(state.position, [1.0, -2.0, 0.03], atol=1e-6)
    assert np.allclose(state.velocity, [0.0, -0.4, 0.0], atol=1e-6)  # 0.4 m/s forward = east = -y
