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
from dbee.deploy.vehicle_backend import Battery, StaticBackend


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
    # The paper's robot (the default asset): its rotors are fitted at 22.2 V, a 6S pack, which sags under load.
    assert vehicle.battery.cells == 6 and vehicle.battery.capacity_mah == 5000.0
    assert 21.0 < battery.voltages[0] * 1e-3 < 22.2 and status.voltage_battery == battery.voltages[0]
    assert battery.voltages[1:] == [UINT16_MAX] * 9  # the pack's voltage in the first field, as ArduPilot sends it
    assert vehicle.state.power_w > 200.0  # both rotors at 1500 µs: 2 x 277 W on PWM2TE.csv


def test_battery_follows_the_asset():
    """The pack comes from the asset's dbee:rotor:referenceVoltage (the rotor fit's supply): 22.2 V = 6S for the
    paper's robot, 11.1 V = 3S for the 5-inch one; an explicit VehicleConfig.battery wins."""
    from dbee.asset import load_robot_params, open_stage
    from dbee.sim import DEFAULT_ASSET, FIVE_INCH_ASSET

    paper = Battery.for_robot(load_robot_params(open_stage(DEFAULT_ASSET)))
    five = Battery.for_robot(load_robot_params(open_stage(FIVE_INCH_ASSET)))
    assert (paper.cells, paper.open_circuit_voltage) == (6, pytest.approx(22.2))
    assert (five.cells, five.open_circuit_voltage) == (3, pytest.approx(11.11, abs=0.01))
    assert paper.capacity_mah > five.capacity_mah and paper.internal_resistance == pytest.approx(0.021)
    clock = ManualClock()
    vehicle = SimVehicle(
        VehicleConfig(connect=f"udpout:127.0.0.1:{free_udp_port()}"), StaticBackend(asset=FIVE_INCH_ASSET), clock
    )
    own = SimVehicle(VehicleConfig(connect=f"udpout:127.0.0.1:{free_udp_port()}", battery=paper),
                     StaticBackend(asset=FIVE_INCH_ASSET), clock)  # fmt: skip
    try:
        assert vehicle.battery == five and own.battery is paper
    finally:
        vehicle.close()
        own.close()


def test_battery_current_is_clamped_to_the_int16_field(pair):
    """current_battery is int16 in cA: a current beyond 327.67 A is sent as 32767, as ArduPilot's
    send_battery_status constrains it; before, pymavlink's struct.pack raised (the hil demo's struct.error)."""
    gcs, vehicle, clock = pair
    vehicle.voltage, vehicle.current = 11.0, 400.0
    battery, status = vehicle.encode("BATTERY_STATUS"), vehicle.encode("SYS_STATUS")
    battery.pack(vehicle.link.mav), status.pack(vehicle.link.mav)  # raised struct.error before the clamp
    assert battery.current_battery == status.current_battery == 32767
    vehicle.current = 31.5
    assert vehicle.encode("BATTERY_STATUS").current_battery == 3150


# --- standard ground-station protocol (issue 39 §2): parameters, data streams, broadcast targets, modes -----------


def _replies(gcs: Link, vehicle: SimVehicle, msg, kind: str) -> list:
    return [m for m in _exchange(gcs, vehicle, msg) if m.get_type() == kind]


def test_parameter_protocol(pair):
    """PARAM_REQUEST_LIST / READ / SET as ArduPilot answers them; before issue 39 nothing answered, and
    dronekit's connect() waited for ever for the first PARAM_VALUE."""
    gcs, vehicle, clock = pair
    listed = _replies(gcs, vehicle, gcs.mav.param_request_list_encode(1, 1), "PARAM_VALUE")
    names = list(vehicle.params)
    assert [m.param_index for m in listed] == list(range(len(names))) and {m.param_count for m in listed} == {
        len(names)
    }
    values = {m.param_id: m.param_value for m in listed}
    assert values["SERVO1_FUNCTION"] == 51 and values["SYSID_MYGCS"] == 255 and values["SYSID_THISMAV"] == 1
    assert values["RC_OVERRIDE_TIME"] == pytest.approx(0.2) and len(names) > 60
    types = {m.param_id: m.param_type for m in listed}
    assert types["RC_OVERRIDE_TIME"] == mavlink.MAV_PARAM_TYPE_REAL32 == types["WENC_RADIUS"]
    assert types["SERVO1_FUNCTION"] == mavlink.MAV_PARAM_TYPE_INT32
    (by_name,) = _replies(gcs, vehicle, gcs.mav.param_request_read_encode(1, 1, b"SYSID_MYGCS", -1), "PARAM_VALUE")
    (by_index,) = _replies(gcs, vehicle, gcs.mav.param_request_read_encode(1, 1, b"", 3), "PARAM_VALUE")
    assert (by_name.param_index, by_index.param_id) == (names.index("SYSID_MYGCS"), names[3])
    assert _replies(gcs, vehicle, gcs.mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1), "PARAM_VALUE") == []
    # PARAM_SET answers with the value set (an integer parameter rounds), and the vehicle acts on it.
    real = mavlink.MAV_PARAM_TYPE_REAL32
    (timeout,) = _replies(gcs, vehicle, gcs.mav.param_set_encode(1, 1, b"RC_OVERRIDE_TIME", 1.0, real), "PARAM_VALUE")
    assert timeout.param_id == "RC_OVERRIDE_TIME" and timeout.param_value == 1.0 and timeout.param_count == len(names)
    (mask,) = _replies(gcs, vehicle, gcs.mav.param_set_encode(1, 1, b"SERVO_RC_FS_MSK", 62.6, real), "PARAM_VALUE")
    assert mask.param_value == 63.0 and vehicle.params["SERVO_RC_FS_MSK"] == 63.0
    for bad in (gcs.mav.param_set_encode(1, 1, b"RC_OVERRIDE_TIME", float("nan"), real),
                gcs.mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, real)):  # fmt: skip
        assert _replies(gcs, vehicle, bad, "PARAM_VALUE") == []
    assert vehicle.params["RC_OVERRIDE_TIME"] == 1.0 and vehicle.counts["param_set_refused"] == 2
    _exchange(gcs, vehicle, _override(gcs, [1300]))
    clock.advance_us(500_000)  # past the default 0.2 s, within the 1 s just set
    assert vehicle.update_outputs(clock.now_us())[0] == 1300


def test_request_data_stream_sets_the_group_rates(pair):
    """MAVProxy --streamrate and dronekit's connect(rate=4) use REQUEST_DATA_STREAM; before, ATTITUDE stayed at
    its 4 Hz default."""
    gcs, vehicle, clock = pair
    _exchange(gcs, vehicle, gcs.mav.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 20, 1))
    assert vehicle.rates["ATTITUDE"] == 20.0 == vehicle.rates["WHEEL_DISTANCE"] and vehicle.rates["SYS_STATUS"] == 1.0
    got = []
    for _ in range(50):  # one second at the 50 Hz step
        clock.advance_us(20_000)
        vehicle.publish()
        gcs.wait(0.05)
        got += [m.get_type() for _, m in gcs.receive()]
    assert got.count("ATTITUDE") == 20 and got.count("BATTERY_STATUS") == 1
    _exchange(gcs, vehicle, gcs.mav.request_data_stream_encode(0, 0, mavlink.MAV_DATA_STREAM_ALL, 10, 1))
    assert {vehicle.rates[n] for n in vehicle.rates if n != "SYSTEM_TIME"} == {10.0}
    _exchange(gcs, vehicle, gcs.mav.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 10, 0))
    assert vehicle.rates["LOCAL_POSITION_NED"] == 0.0 and vehicle.rates["ATTITUDE"] == 10.0
    (interval,) = _replies(gcs, vehicle, gcs.mav.command_long_encode(1, 1, 510, 0, 30, 0, 0, 0, 0, 0, 0),
                           "MESSAGE_INTERVAL")  # fmt: skip
    assert interval.message_id == 30 and interval.interval_us == 100_000


def test_messages_addressed_as_ardupilot_routes_them(pair):
    """target_system 0 is a broadcast, taken as ArduPilot's router takes it: dronekit sends RC overrides so.
    Before issue 39 such an override was dropped; one addressed to another system or component still is."""
    gcs, vehicle, clock = pair
    fields = [1600] + [UINT16_MAX] * 17
    _exchange(gcs, vehicle, gcs.mav.rc_channels_override_encode(0, 0, *fields))
    assert vehicle.update_outputs(clock.now_us())[0] == 1600
    _exchange(gcs, vehicle, gcs.mav.rc_channels_override_encode(7, 1, *([1100] + fields[1:])))
    _exchange(gcs, vehicle, gcs.mav.rc_channels_override_encode(1, 5, *([1100] + fields[1:])))
    assert (
        vehicle.update_outputs(clock.now_us())[0] == 1600 and vehicle.counts["rc_channels_override_wrong_target"] == 2
    )
    assert _replies(gcs, vehicle, gcs.mav.command_long_encode(1, 5, 400, 0, 1, 0, 0, 0, 0, 0, 0), "COMMAND_ACK") == []
    assert not vehicle.armed
    (ack,) = _replies(gcs, vehicle, gcs.mav.command_int_encode(0, 0, 0, 400, 0, 0, 1, 0, 0, 0, 0, 0, 0), "COMMAND_ACK")
    assert ack.result == 0 and vehicle.armed  # COMMAND_INT too


def test_flight_modes(pair):
    """MAV_CMD_DO_SET_MODE (pymavlink's and dronekit's set_mode) and SET_MODE: Rover's mode numbers, reported in
    the heartbeat; before issue 39 DO_SET_MODE was acknowledged UNSUPPORTED."""
    gcs, vehicle, clock = pair
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    (ack,) = _replies(gcs, vehicle, gcs.mav.command_long_encode(1, 1, 176, 0, custom, 4, 0, 0, 0, 0, 0), "COMMAND_ACK")
    assert (ack.command, ack.result) == (176, 0) and vehicle.mode == 4
    clock.advance_us(1_000_000)
    (heartbeat,) = _replies(gcs, vehicle, gcs.mav.command_long_encode(1, 1, 176, 0, custom, 99, 0, 0, 0, 0, 0),
                            "HEARTBEAT")  # fmt: skip
    assert heartbeat.custom_mode == 4  # mode 99 refused (MAV_RESULT_FAILED), HOLD kept
    (ack,) = _replies(gcs, vehicle, gcs.mav.set_mode_encode(1, custom, 15), "COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAVLINK_MSG_ID_SET_MODE, 0) and vehicle.mode == 15  # GUIDED
    (ack,) = _replies(gcs, vehicle, gcs.mav.command_long_encode(1, 1, 176, 0, custom, 99, 0, 0, 0, 0, 0), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_FAILED
