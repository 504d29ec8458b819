"""The simulated vehicle's ArduPilot semantics, over UDP from a bare MAVLink endpoint: arming with
COMMAND_ACK, message intervals, RC override ignore/release values, the sysid check, RC_OVERRIDE_TIME
and the SERVO_RC_FS_MSK failsafe, the battery telemetry of the power model."""

from __future__ import annotations

import numpy as np
import pytest

from dbee.deploy.ardupilot import UINT16_MAX
from dbee.deploy.hil import free_udp_port
from dbee.deploy.link import Link, ManualClock, mavlink
from dbee.deploy.sim_vehicle import SimVehicle, VehicleConfig
from dbee.deploy.vehicle_backend import StaticBackend


@pytest.fixture()
def pair():
    clock = ManualClock()
    port = free_udp_port()
    gcs = Link(f"udpin:127.0.0.1:{port}", clock, 255, 191)
    vehicle = SimVehicle(VehicleConfig(connect=f"udpout:127.0.0.1:{port}"), StaticBackend(), clock)
    vehicle.publish()  # gcs learns the vehicle's address from its first packet
    gcs.wait(1.0)
    gcs.receive()
    yield gcs, vehicle, clock
    vehicle.close()
    gcs.close()


def _exchange(gcs: Link, vehicle: SimVehicle, msg) -> list:
    gcs.send(msg)
    vehicle.service()
    vehicle.publish()
    gcs.wait(0.5)
    return [m for _, m in gcs.receive()]


def _override(gcs: Link, values: list[int]):
    fields = values + [UINT16_MAX] * (18 - len(values))
    return gcs.mav.rc_channels_override_encode(1, 1, *fields)


def test_arming_and_message_interval_are_acknowledged(pair):
    gcs, vehicle, clock = pair
    got = _exchange(gcs, vehicle, gcs.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert vehicle.armed and acks and acks[0].command == 400 and acks[0].result == 0
    clock.advance_us(1_000_000)
    got = _exchange(gcs, vehicle, gcs.mav.command_long_encode(1, 1, 511, 0, 30, 20_000, 0, 0, 0, 0, 0))
    assert vehicle.rates["ATTITUDE"] == pytest.approx(50.0)
    heartbeat = [m for m in got if m.get_type() == "HEARTBEAT"]
    assert heartbeat and heartbeat[0].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    got = _exchange(gcs, vehicle, gcs.mav.command_long_encode(1, 1, 511, 0, 9999, 20_000, 0, 0, 0, 0, 0))
    assert [m.result for m in got if m.get_type() == "COMMAND_ACK"] == [2]  # no such stream: denied
    got = _exchange(gcs, vehicle, gcs.mav.command_long_encode(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
    assert [m.result for m in got if m.get_type() == "COMMAND_ACK"] == [3]  # unsupported


def test_rc_override_semantics_and_failsafe_mask(pair):
    gcs, vehicle, clock = pair
    _exchange(gcs, vehicle, _override(gcs, [1300, 1400, 1600, 1550, 1700, 1200]))
    assert vehicle.update_outputs(clock.now_us())[:6].tolist() == [1300, 1400, 1600, 1550, 1700, 1200]
    assert np.allclose(vehicle.command()[:2], [150.0, -200.0])  # rotor 2 counter-rotates
    # UINT16_MAX leaves a channel alone, 0 releases it (channels 1-8).
    _exchange(gcs, vehicle, _override(gcs, [UINT16_MAX, 0, 1500]))
    out = vehicle.update_outputs(clock.now_us())[:6].tolist()
    assert out[0] == 1300 and out[1] == 0 and out[2] == 1500  # released with no receiver: no pulse
    # Overrides from another system id are dropped (ArduPilot accepts control only from SYSID_MYGCS).
    stranger = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    vehicle.link.conn.port.sendto(_override(gcs, [1900] * 6).pack(stranger), vehicle.link.conn.port.getsockname())
    vehicle.service()
    assert vehicle.counts["override_wrong_sysid"] == 1 and vehicle.update_outputs(clock.now_us())[0] == 1300
    # RC_OVERRIDE_TIME (0.2 s): the channels last refreshed more than 0.2 s ago drop out; with none left,
    # the RC failsafe puts the masked outputs to their trims: propellers idle, wheels stopped, tilts neutral.
    clock.advance_us(150_000)
    _exchange(gcs, vehicle, _override(gcs, [1250]))
    clock.advance_us(100_000)
    out = vehicle.update_outputs(clock.now_us())[:6].tolist()
    assert out == [1250, 0, 0, 0, 0, 0]  # only channel 1 is still live; the others send no pulse
    clock.advance_us(200_000)
    assert vehicle.update_outputs(clock.now_us())[:6].tolist() == [1000, 1000, 1500, 1500, 1500, 1500]
    # Without the mask the outputs hold their last value, which is why docs/deploy.md requires it.
    vehicle.params["SERVO_RC_FS_MSK"] = 0
    vehicle.outputs[:6] = [1400] * 6
    assert vehicle.update_outputs(clock.now_us())[:6].tolist() == [1400] * 6


def test_battery_telemetry_follows_the_power_model(pair):
    gcs, vehicle, clock = pair
    for name in ("BATTERY_STATUS", "SYS_STATUS"):
        vehicle.set_rate(name, 50.0)
    _exchange(gcs, vehicle, _override(gcs, [1500, 1500, 1500, 1500, 1500, 1500]))
    for _ in range(5):
        vehicle.advance()
        clock.advance_us(20_000)
        vehicle.publish()
    gcs.wait(0.5)
    msgs = [m for _, m in gcs.receive()]
    battery = [m for m in msgs if m.get_type() == "BATTERY_STATUS"][-1]
    status = [m for m in msgs if m.get_type() == "SYS_STATUS"][-1]
    power = battery.voltages[0] * 1e-3 * battery.current_battery * 1e-2
    assert power == pytest.approx(vehicle.state.power_w, rel=2e-3)  # V * I = the model's electrical power
    assert 10.0 < battery.voltages[0] * 1e-3 < 11.1 and status.voltage_battery == battery.voltages[0]
    assert vehicle.state.power_w > 20.0  # both rotors at 1500 µs
