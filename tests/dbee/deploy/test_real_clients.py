"""The simulated vehicle against a ground-station library nobody on this project wrote (issue 39 §2): dronekit2's
Python API, as a user runs it, over loopback UDP to the vehicle serving in real time on a test stand. Each step
has its own deadline; the package is the [test] extra (pyproject.toml), and the test skips where it is absent."""

from __future__ import annotations

import threading
import time

import pytest

from dbee.deploy.hil import free_udp_port
from dbee.deploy.link import MonotonicClock
from dbee.deploy.sim_vehicle import SimVehicle, VehicleConfig
from dbee.deploy.vehicle_backend import StaticBackend

dronekit = pytest.importorskip(
    "dronekit", reason="dronekit2 (a [test] extra) is not installed: .venv/bin/pip install -e '.[test]'"
)


def until(condition, timeout_s: float, what: str) -> None:
    """Wait up to ``timeout_s`` [s] of wall time for ``condition()``; fail naming ``what`` otherwise."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s} s")
        time.sleep(0.05)


def rate_hz(stamps: list[float]) -> float:
    return (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0


@pytest.fixture()
def served():
    port = free_udp_port()
    vehicle = SimVehicle(VehicleConfig(connect=f"udpout:127.0.0.1:{port}"), StaticBackend(), MonotonicClock())
    stop = threading.Event()
    thread = threading.Thread(target=vehicle.serve, kwargs={"stop": stop.is_set}, daemon=True)
    thread.start()
    yield vehicle, port
    stop.set()
    thread.join(5)
    vehicle.close()


def test_dronekit_reads_parameters_arms_streams_overrides_and_disarms(served):
    vehicle, port = served
    started = time.monotonic()
    # connect() as the dronekit documentation writes it: it returns once parameters, GPS, mode, armed state and
    # attitude have arrived. Before issue 39 it never returned: its first wait, for a PARAM_VALUE, has no deadline,
    # so it runs on a thread here and the test fails, rather than hangs, when it does not return in time.
    result: dict = {}

    def connect() -> None:
        try:
            result["client"] = dronekit.connect(f"udpin:127.0.0.1:{port}", wait_ready=True, timeout=20,
                                                heartbeat_timeout=20)  # fmt: skip
        except Exception as error:  # noqa: BLE001 - reported by the test below
            result["error"] = error

    connecting = threading.Thread(target=connect, daemon=True)
    connecting.start()
    connecting.join(40.0)
    if "client" not in result:
        pytest.fail(f"dronekit.connect(wait_ready=True) did not return within 40 s: {result.get('error', 'blocked')}")
    client = result["client"]
    try:
        assert time.monotonic() - started < 40
        assert len(client.parameters) == len(vehicle.params)
        assert client.parameters["SERVO1_FUNCTION"] == 51 and client.parameters["SYSID_MYGCS"] == 255
        assert client.mode.name == "MANUAL" and not client.armed and client.gps_0.fix_type == 0
        client.parameters["RC_OVERRIDE_TIME"] = 0.5  # dronekit waits for the PARAM_VALUE echo
        assert vehicle.params["RC_OVERRIDE_TIME"] == 0.5 and client.parameters["RC_OVERRIDE_TIME"] == 0.5

        # rates: ATTITUDE by REQUEST_DATA_STREAM (EXTRA1), BATTERY_STATUS by MAV_CMD_SET_MESSAGE_INTERVAL
        seen: dict[str, list[float]] = {"ATTITUDE": [], "BATTERY_STATUS": []}
        for name in seen:
            client.add_message_listener(name, lambda _, kind, __: seen[kind].append(time.monotonic()))
        factory = client.message_factory  # MAV_DATA_STREAM_EXTRA1 = 10; BATTERY_STATUS = message 147
        client.send_mavlink(factory.request_data_stream_encode(0, 0, 10, 20, 1))
        client.send_mavlink(factory.command_long_encode(0, 0, 511, 0, 147, 100_000, 0, 0, 0, 0, 0))
        time.sleep(0.5)  # the requests take effect
        for stamps in seen.values():
            stamps.clear()
        time.sleep(2.0)
        assert 16.0 < rate_hz(seen["ATTITUDE"]) < 24.0, rate_hz(seen["ATTITUDE"])
        assert 8.0 < rate_hz(seen["BATTERY_STATUS"]) < 12.0, rate_hz(seen["BATTERY_STATUS"])

        client.mode = dronekit.VehicleMode("HOLD")
        until(lambda: client.mode.name == "HOLD" and vehicle.mode == 4, 5.0, "mode HOLD")
        client.armed = True
        until(lambda: client.armed and vehicle.armed, 5.0, "armed")
        # dronekit addresses overrides to system 0 (broadcast), as ArduPilot accepts them
        outputs: list = []
        client.add_message_listener("SERVO_OUTPUT_RAW", lambda _, __, m: outputs.append((m.servo1_raw, m.servo3_raw)))
        client.channels.overrides = {"1": 1300, "3": 1600}
        until(lambda: vehicle.outputs[[0, 2]].tolist() == [1300, 1600], 3.0, "overridden outputs on the vehicle")
        until(lambda: (1300, 1600) in outputs, 3.0, "overridden outputs in SERVO_OUTPUT_RAW")
        client.channels.overrides = {}
        client.armed = False
        until(lambda: not client.armed and not vehicle.armed, 5.0, "disarmed")
    finally:
        client.close()
    assert vehicle.counts["rc_channels_override_wrong_target"] == 0
