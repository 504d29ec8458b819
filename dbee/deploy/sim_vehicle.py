"""The simulated vehicle: a backend (Newton physics, or a test stand) behind a MAVLink endpoint that
behaves like ArduPilot for everything the runtime uses.

* HEARTBEAT at 1 Hz (armed flag in ``base_mode``, the Rover mode in ``custom_mode``), SYSTEM_TIME with every
  publish (the lock-step marker);
* messages addressed as ArduPilot's router takes them (MAVLink_routing.cpp): target system 0 (broadcast) or
  this one, target component 0 or this one; anything addressed elsewhere is dropped (counted);
* COMMAND_LONG and COMMAND_INT with COMMAND_ACK: MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_SET_MESSAGE_INTERVAL,
  MAV_CMD_GET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE, MAV_CMD_DO_SET_MODE (and the SET_MODE message: a
  Rover mode number, FAILED for one Rover does not have), MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES; anything else
  is acknowledged UNSUPPORTED;
* REQUEST_DATA_STREAM: the rate of each stream group ArduPilot Rover sends (:data:`DATA_STREAMS`), as MAVProxy's
  ``--streamrate`` and dronekit's ``connect(rate=...)`` ask for it;
* the parameter protocol: PARAM_REQUEST_LIST (every parameter as PARAM_VALUE with its index and the count),
  PARAM_REQUEST_READ (by name, or by index when ``param_index`` >= 0), PARAM_SET (answered with the value
  set, rounded for an integer parameter; unknown names and non-finite values are ignored, as ArduPilot does);
  the parameters are docs/deploy.md's (:func:`default_parameters`) and they act: SYSID_MYGCS, RC_OVERRIDE_TIME,
  SERVOn_FUNCTION, SERVO_RC_FS_MSK and SERVOn_TRIM set over MAVLink change what the vehicle does;
* RC_CHANNELS_OVERRIDE as ArduPilot handles it: accepted only from SYSID_MYGCS; per-channel ignore
  (UINT16_MAX, and 0 on channels 9-18) and release (0 on 1-8, UINT16_MAX-1 on 9-18) values; each override
  expires RC_OVERRIDE_TIME after its last refresh (-1: never, 0: overrides off);
* outputs: SERVOn_FUNCTION = RCINk copies RC channel k; while no RC input is valid (every override expired,
  no receiver) the outputs in SERVO_RC_FS_MSK go to SERVOn_TRIM and the others hold their last value; a
  passthrough channel with no input sends no pulse (0 µs). As in ArduPilot, passthrough is not gated by
  arming: the runtime gates;
* telemetry at the rates set by MAV_CMD_SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM (at most one message per
  50 Hz step): ATTITUDE, LOCAL_POSITION_NED, SCALED_IMU, WHEEL_DISTANCE, SERVO_OUTPUT_RAW, BATTERY_STATUS and
  SYS_STATUS from the power model through :class:`~dbee.deploy.vehicle_backend.Battery` (the robot's pack:
  cells from its rotors' reference voltage), GPS_RAW_INT with no fix
  (the robot flies on motion capture; ArduPilot sends it so without a GPS, and dronekit waits for it); its own
  .tlog of every packet.

Timing: the vehicle runs on the clock it is given. Lock-step (tests, HIL demo): a shared
:class:`~dbee.deploy.link.ManualClock` and the driver in :mod:`dbee.deploy.hil`; real-time or
time-scaled: :meth:`SimVehicle.serve` on a :class:`~dbee.deploy.link.MonotonicClock`.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbee.deploy import frames
from dbee.deploy.ardupilot import RCIN_FUNCTION_BASE, parameter_values, parse_override_field
from dbee.deploy.channels import NO_PULSE, PassthroughMap
from dbee.deploy.link import Link, TlogWriter, mavlink, mavutil
from dbee.deploy.vehicle_backend import Battery, VehicleState

MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED, MAV_RESULT_FAILED = 0, 2, 3, 4
STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED", "SCALED_IMU", "WHEEL_DISTANCE", "SERVO_OUTPUT_RAW",
           "BATTERY_STATUS", "SYS_STATUS", "GPS_RAW_INT", "SYSTEM_TIME")  # fmt: skip
# [Hz] before any SET_MESSAGE_INTERVAL: ArduPilot's SRn_* defaults are a few Hz; SYSTEM_TIME every step
# (the lock-step marker; ArduPilot sends it too).
DEFAULT_RATES_HZ = {"ATTITUDE": 4.0, "LOCAL_POSITION_NED": 4.0, "SCALED_IMU": 4.0, "WHEEL_DISTANCE": 4.0,
                    "SERVO_OUTPUT_RAW": 2.0, "BATTERY_STATUS": 1.0, "SYS_STATUS": 1.0, "GPS_RAW_INT": 1.0,
                    "SYSTEM_TIME": 50.0}  # fmt: skip
# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM_*) with the messages of this vehicle that ArduPilot Rover sends in
# each (GCS_MAVLink_Rover.cpp STREAM_*_msgs; SCALED_IMU stands in for RAW_SENSORS' RAW_IMU). SYSTEM_TIME
# (EXTRA3 there) goes out every step here regardless: the lock-step marker.
DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("SCALED_IMU",),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW",),
    mavlink.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED",),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "WHEEL_DISTANCE"),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS",),
}
# Rover's modes by number (pymavlink's table, as ground stations name them), less INITIALISING: no GCS sets it.
ROVER_MODES = {k: v for k, v in mavutil.mode_mapping_bynumber(mavlink.MAV_TYPE_GROUND_ROVER).items() if k != 16}
# ArduPilot's float parameters among docs/deploy.md's; the others are integers (rounded when set).
FLOAT_PARAMETERS = frozenset({"RC_OVERRIDE_TIME", "WENC_RADIUS", "WENC2_RADIUS", "WENC_POS_Y", "WENC2_POS_Y"})
# AUTOPILOT_VERSION: Rover 4.6.0 official (major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL)
FLIGHT_SW_VERSION = (4 << 24) | (6 << 16) | (0 << 8) | 255
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)  # fmt: skip


def centiamps(current_a: float) -> int:
    """``current_a`` [A] as BATTERY_STATUS / SYS_STATUS current_battery (int16, cA) carries it: clamped to
    ±INT16_MAX (±327.67 A), as ArduPilot's GCS_MAVLINK::send_battery_status does (``constrain_float(current * 100,
    -INT16_MAX, INT16_MAX)``); -1 is the field's "not measured" and INT16_MIN is never sent. Unclamped, a current
    beyond 327.67 A made pymavlink's struct.pack raise (the paper's robot's kilowatts on the old 3S default pack,
    whose voltage collapses to V0 / 2 beyond 1.5 kW)."""
    return int(np.clip(round(current_a * 100.0), -32767, 32767))


def pack_voltage_cells(voltage: float) -> list[int]:
    """BATTERY_STATUS voltages [mV] of a monitor that measures the pack, not its cells, as ArduPilot sends them:
    the pack voltage in the first field, the part above 65.534 V (UINT16_MAX - 1) carried into the next fields,
    unused fields UINT16_MAX. Readers sum the fields that are not UINT16_MAX (a 6S pack fits the first)."""
    cells, rest = [], voltage * 1000.0
    for _ in range(10):
        cells.append(65535 if rest < 0.001 else int(min(round(rest), 65534)))
        rest -= 65534.0
    return cells


def default_parameters(channels: PassthroughMap | None = None) -> dict[str, float]:
    """The autopilot parameters docs/deploy.md asks for (numeric ones), as the vehicle's configuration, and the
    vehicle's own system id (SYSID_THISMAV, 1)."""
    return {"SYSID_THISMAV": 1.0, **parameter_values(channels)}


@dataclass
class VehicleConfig:
    connect: str = "udpout:127.0.0.1:14550"
    system_id: int = 1
    component_id: int = 1
    parameters: dict[str, float] = field(default_factory=default_parameters)
    rates_hz: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    battery: Battery | None = None  # None: the backend robot's pack (Battery.for_robot: cells from its V_ref)
    tlog: Path | None = None


class SimVehicle:
    """MAVLink front end over ``backend`` (see the module docstring); ``channels`` decodes the outputs."""

    def __init__(self, cfg: VehicleConfig, backend, clock, channels: PassthroughMap | None = None):
        channels = channels if channels is not None else PassthroughMap()
        self.cfg, self.backend, self.clock, self.channels = cfg, backend, clock, channels
        self.params = dict(cfg.parameters)
        robot = getattr(backend, "robot", None)
        if cfg.battery is not None:
            self.battery = cfg.battery
        else:
            self.battery = Battery.for_robot(robot) if robot is not None else Battery()
        self.tlog = TlogWriter(cfg.tlog, clock) if cfg.tlog is not None else None
        self.link = Link(cfg.connect, clock, cfg.system_id, cfg.component_id, self.tlog)
        self.boot_us = clock.now_us()
        self.armed = False
        self.mode = 0  # Rover custom mode (ROVER_MODES): MANUAL at boot
        self.override: dict[int, tuple[int, int]] = {}  # RC channel -> (value [µs], last refresh [µs])
        self.outputs = np.zeros(16, np.int64)  # [µs] SERVO1..16, 0 = no pulse
        self.rates = {name: float(cfg.rates_hz.get(name, 0.0)) for name in STREAMS}
        self._next_due = {name: 0 for name in STREAMS}
        self._next_heartbeat = 0
        self.counts: Counter = Counter()
        self.publishing = True  # False: a cut link, nothing at all goes out
        self.heartbeats = True
        self.consumed_mah = 0.0
        self.crashed = ""
        self.state: VehicleState = backend.state()
        self._last_publish_us: int | None = None

    # ------------------------------------------------------------------------------------------------
    # incoming

    def service(self) -> None:
        """Handle every message waiting on the link."""
        handlers = {"RC_CHANNELS_OVERRIDE": self._override, "COMMAND_LONG": self._command,
                    "COMMAND_INT": self._command, "PARAM_REQUEST_LIST": self._param_list,
                    "PARAM_REQUEST_READ": self._param_read, "PARAM_SET": self._param_set,
                    "REQUEST_DATA_STREAM": self._data_stream, "SET_MODE": self._set_mode_message}  # fmt: skip
        for t, msg in self.link.receive():
            kind = msg.get_type()
            self.counts[f"rx_{kind}"] += 1
            handler = handlers.get(kind)
            if handler is None:
                continue
            if not self._addressed(msg):
                self.counts[f"{kind.lower()}_wrong_target"] += 1
                continue
            handler(msg, t)

    def _addressed(self, msg) -> bool:
        """ArduPilot's routing rule: processed here if addressed to system 0 (broadcast) or this one, and to
        component 0 or this one (MAVLink_routing::check_and_forward). SET_MODE has no target component."""
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, self.cfg.system_id) and component in (0, self.cfg.component_id)

    def _override(self, msg, t_us: int) -> None:
        if msg.get_srcSystem() != int(self.params.get("SYSID_MYGCS", 255)):
            self.counts["override_wrong_sysid"] += 1  # ArduPilot: "only accept control from our gcs"
            return
        for ch in range(1, 19):
            parsed = parse_override_field(ch, getattr(msg, f"chan{ch}_raw"))
            if parsed == "ignore":
                continue
            if parsed == "release":
                self.override.pop(ch, None)
            else:
                self.override[ch] = (int(parsed), t_us)

    def _ack(self, msg, result: int, command: int | None = None) -> None:
        command = msg.command if command is None else command
        self._send(self.link.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                                    msg.get_srcComponent()))  # fmt: skip

    def _command(self, msg, t_us: int = 0) -> None:
        """COMMAND_LONG or COMMAND_INT (the commands served read param1 and param2, which both have)."""
        if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = bool(round(msg.param1))
            self.counts["armed" if self.armed else "disarmed"] += 1
            self._ack(msg, MAV_RESULT_ACCEPTED)
        elif msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = mavlink.mavlink_map.get(int(msg.param1))
            name = name.msgname if name is not None else None
            if name not in STREAMS:
                self._ack(msg, MAV_RESULT_DENIED)
                return
            interval = msg.param2
            self.set_rate(name, DEFAULT_RATES_HZ[name] if interval == 0 else 0.0 if interval < 0 else 1e6 / interval)
            self._ack(msg, MAV_RESULT_ACCEPTED)
        elif msg.command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            name = getattr(mavlink.mavlink_map.get(int(msg.param1)), "msgname", None)
            if name not in STREAMS:
                self._ack(msg, MAV_RESULT_DENIED)
                return
            self._ack(msg, MAV_RESULT_ACCEPTED)
            interval = int(round(1e6 / self.rates[name])) if self.rates[name] > 0 else -1
            self._send(self.link.mav.message_interval_encode(int(msg.param1), interval))
        elif msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            name = getattr(mavlink.mavlink_map.get(int(msg.param1)), "msgname", None)
            if name not in STREAMS:
                self._ack(msg, MAV_RESULT_DENIED)
                return
            self._ack(msg, MAV_RESULT_ACCEPTED)
            self._publish_one(name)
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            self._ack(msg, self._set_mode(int(msg.param1), int(msg.param2)))
        elif msg.command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(msg, MAV_RESULT_ACCEPTED)
            self._send(self.link.mav.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8,
                                                              [0] * 8, [0] * 8, 0, 0, 0))  # fmt: skip
        else:
            self._ack(msg, MAV_RESULT_UNSUPPORTED)

    def _set_mode(self, base_mode: int, custom_mode: int) -> int:
        """ArduPilot's GCS_MAVLINK::_set_mode_common: a custom (Rover) mode number, or FAILED."""
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED
        if custom_mode not in ROVER_MODES:
            return MAV_RESULT_FAILED
        self.mode = custom_mode
        self.counts[f"mode_{ROVER_MODES[custom_mode]}"] += 1
        return MAV_RESULT_ACCEPTED

    def _set_mode_message(self, msg, t_us: int = 0) -> None:
        # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id (11)
        self._ack(msg, self._set_mode(int(msg.base_mode), int(msg.custom_mode)), mavlink.MAVLINK_MSG_ID_SET_MODE)

    def _data_stream(self, msg, t_us: int = 0) -> None:
        """REQUEST_DATA_STREAM: ``req_message_rate`` [Hz] for the group (every group for MAV_DATA_STREAM_ALL);
        ``start_stop`` 0 stops it. ArduPilot sends no acknowledgement."""
        if msg.start_stop not in (0, 1):
            return
        rate = float(msg.req_message_rate) if msg.start_stop == 1 else 0.0
        if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
            names = [n for group in DATA_STREAMS.values() for n in group]
        else:
            names = list(DATA_STREAMS.get(msg.req_stream_id, ()))
        for name in names:
            self.set_rate(name, rate)

    # ------------------------------------------------------------------------------------------------
    # parameters

    def _param_type(self, name: str) -> int:
        value = self.params[name]
        floating = name in FLOAT_PARAMETERS or not float(value).is_integer()
        return mavlink.MAV_PARAM_TYPE_REAL32 if floating else mavlink.MAV_PARAM_TYPE_INT32

    def _param_value(self, name: str) -> None:
        names = list(self.params)
        self._send(self.link.mav.param_value_encode(name.encode(), float(self.params[name]), self._param_type(name),
                                                    len(names), names.index(name)))  # fmt: skip

    def _param_list(self, msg, t_us: int = 0) -> None:
        for name in self.params:
            self._param_value(name)

    def _param_read(self, msg, t_us: int = 0) -> None:
        names = list(self.params)
        if msg.param_index >= 0:
            name = names[msg.param_index] if msg.param_index < len(names) else None
        else:
            name = msg.param_id if msg.param_id in self.params else None
        if name is None:
            self.counts["param_unknown"] += 1  # ArduPilot answers nothing
            return
        self._param_value(name)

    def _param_set(self, msg, t_us: int = 0) -> None:
        name, value = msg.param_id, float(msg.param_value)
        if name not in self.params or not math.isfinite(value):
            self.counts["param_set_refused"] += 1  # unknown, or NaN/inf: ArduPilot ignores it
            return
        if self._param_type(name) != mavlink.MAV_PARAM_TYPE_REAL32:
            value = float(round(value))  # an integer parameter stores, and reports, the rounded value
        self.params[name] = value
        self._param_value(name)

    def set_rate(self, name: str, rate_hz: float) -> None:
        """Stream ``name`` at ``rate_hz`` [Hz] (0: off) from the next publish on."""
        if name not in STREAMS:
            raise ValueError(f"SimVehicle.set_rate: no stream {name!r}; streams are {STREAMS}")
        self.rates[name] = float(rate_hz)
        self._next_due[name] = self.clock.now_us()

    # ------------------------------------------------------------------------------------------------
    # outputs and physics

    def rc_input(self, now_us: int) -> dict[int, int]:
        """The RC channels with a live override at ``now_us`` [µs]: channel -> value [µs]."""
        timeout = self.params.get("RC_OVERRIDE_TIME", 3.0)
        if timeout == 0.0:
            return {}
        live = {}
        for ch, (value, t) in self.override.items():
            if timeout < 0.0 or now_us - t <= timeout * 1e6:
                live[ch] = value
        return live

    def update_outputs(self, now_us: int) -> np.ndarray:
        """SERVO1..16 [µs] from the RC input (passthrough) and the RC failsafe mask."""
        live = self.rc_input(now_us)
        mask = int(self.params.get("SERVO_RC_FS_MSK", 0))
        for n in range(1, 17):
            function = int(self.params.get(f"SERVO{n}_FUNCTION", 0))
            k = function - RCIN_FUNCTION_BASE
            if not 1 <= k <= 16:
                self.outputs[n - 1] = NO_PULSE
            elif not live:  # no valid RC input at all: RC failsafe
                if mask & (1 << (n - 1)):
                    self.outputs[n - 1] = int(self.params.get(f"SERVO{n}_TRIM", 1500))
            else:
                self.outputs[n - 1] = live.get(k, NO_PULSE)
        return self.outputs

    def command(self) -> np.ndarray:
        """The simulator command the outputs drive: output n carries RC channel n (docs/deploy.md)."""
        pwm = np.array([self._output_for(ch) for ch in self.channels.rc_channels])
        return self.channels.to_command(pwm)

    def _output_for(self, rc: int) -> int:
        for n in range(1, 17):
            if int(self.params.get(f"SERVO{n}_FUNCTION", 0)) == RCIN_FUNCTION_BASE + rc:
                return int(self.outputs[n - 1])
        return NO_PULSE

    def advance(self) -> None:
        """Apply the outputs and run one control period of the backend."""
        self.update_outputs(self.clock.now_us())
        if self.crashed:
            return
        self.backend.apply(self.command())
        try:
            self.backend.step()
        except Exception as error:  # noqa: BLE001 - a diverged simulation stops the vehicle, not the test run
            self.crashed = str(error)
        self.state = self.backend.state()

    # ------------------------------------------------------------------------------------------------
    # outgoing

    def _send(self, msg) -> None:
        if self.publishing:
            self.link.send(msg)

    def boot_ms(self) -> int:
        return (self.clock.now_us() - self.boot_us) // 1000

    def publish(self) -> None:
        """Everything due at the clock's time: heartbeat, streams, then SYSTEM_TIME (the step's last packet)."""
        now = self.clock.now_us()
        if self.heartbeats and now >= self._next_heartbeat:
            base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            kind = (mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
            self._send(self.link.mav.heartbeat_encode(*kind, base_mode, self.mode, status))
            self._next_heartbeat = now + 1_000_000
        dt = 0 if self._last_publish_us is None else now - self._last_publish_us
        self._battery(dt)
        self._last_publish_us = now
        for name in STREAMS:
            if name == "SYSTEM_TIME" or self.rates[name] <= 0.0 or now < self._next_due[name]:
                continue
            self._publish_one(name)
            interval = int(1e6 / self.rates[name])
            self._next_due[name] = max(self._next_due[name] + interval, now - interval // 2)
        self._publish_one("SYSTEM_TIME")

    def _battery(self, dt_us: int) -> None:
        voltage, current = self.battery.operating_point(self.state.power_w)
        self.voltage, self.current = voltage, current
        self.consumed_mah += current * dt_us * 1e-6 / 3.6

    def encode(self, name: str, state: VehicleState | None = None):
        """The MAVLink message ``name`` for ``state`` (default: the current one), ArduPilot units and frames."""
        s = self.state if state is None else state
        mav, t_ms, t_us = self.link.mav, self.boot_ms(), self.clock.now_us() - self.boot_us
        if name == "ATTITUDE":
            roll, pitch, yaw = frames.ned_euler_from_sim_quat(s.quaternion)
            p, q, r = frames.flip(s.angular_velocity)
            return mav.attitude_encode(t_ms, roll, pitch, yaw, p, q, r)
        if name == "LOCAL_POSITION_NED":
            x, y, z = frames.flip(s.position)
            vx, vy, vz = frames.flip(s.velocity)
            return mav.local_position_ned_encode(t_ms, x, y, z, vx, vy, vz)
        if name == "SCALED_IMU":
            acc = np.rint(frames.flip(s.specific_force) / 9.80665 * 1000.0).astype(int)  # [mG]
            gyro = np.rint(frames.flip(s.angular_velocity) * 1000.0).astype(int)  # [mrad/s]
            acc, gyro = np.clip(acc, -32767, 32767), np.clip(gyro, -32767, 32767)
            return mav.scaled_imu_encode(t_ms, *map(int, acc), *map(int, gyro), 0, 0, 0, 0)
        if name == "WHEEL_DISTANCE":
            radius = getattr(self.backend, "geometry", None)
            r = np.asarray(radius.wheel_radius) if radius is not None else np.array([0.03, 0.03])
            distance = [float(v) for v in s.wheel_angle * r] + [0.0] * 14
            return mav.wheel_distance_encode(t_us, 2, distance)
        if name == "SERVO_OUTPUT_RAW":
            return mav.servo_output_raw_encode(t_us & 0xFFFFFFFF, 0, *map(int, self.outputs))
        voltage, current = getattr(self, "voltage", 0.0), getattr(self, "current", 0.0)
        remaining = int(max(0.0, 100.0 * (1.0 - self.consumed_mah / self.battery.capacity_mah)))
        if name == "BATTERY_STATUS":
            cells = pack_voltage_cells(voltage)
            energy_hj = int(s.energy_j / 100.0)
            return mav.battery_status_encode(0, 0, 0, 32767, cells, centiamps(current), int(self.consumed_mah),
                                             energy_hj, remaining)  # fmt: skip
        if name == "SYS_STATUS":
            millivolts = int(min(round(voltage * 1000), 65534))  # uint16 [mV]; UINT16_MAX means "unknown"
            return mav.sys_status_encode(0, 0, 0, 0, millivolts, centiamps(current), remaining, 0, 0, 0, 0, 0, 0)
        if name == "SYSTEM_TIME":
            return mav.system_time_encode(self.clock.epoch_us(), t_ms)
        if name == "GPS_RAW_INT":  # no GPS: fix type NO_GPS, unknown accuracies (UINT16_MAX), satellites 255
            return mav.gps_raw_int_encode(t_us, mavlink.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, 65535, 65535, 65535, 65535, 255)
        raise ValueError(f"SimVehicle.encode: no stream {name!r}; streams are {STREAMS}")

    def _publish_one(self, name: str) -> None:
        self._send(self.encode(name))

    def inject(self, data: bytes) -> None:
        """Send raw bytes to the runtime (malformed, duplicated or reordered packets in tests)."""
        self.link.conn.write(data)

    # ------------------------------------------------------------------------------------------------
    # free-running

    def serve(self, duration_s: float = math.inf, stop=None) -> None:
        """Real-time or time-scaled loop on a MonotonicClock: every control period, handle input, step the
        backend, sleep to the period's end and publish. ``stop()``: an optional callable that ends it."""
        period = int(round(self.backend.control_dt * 1e6))
        next_us = self.clock.now_us()
        end = next_us + duration_s * 1e6
        self.publish()
        while self.clock.now_us() < end and not (stop is not None and stop()):
            self.service()
            self.advance()
            next_us += period
            self.clock.sleep_until_us(next_us)
            if self.clock.now_us() > next_us + period:
                next_us = self.clock.now_us()  # behind real time: publish now rather than bunch up
            self.publish()

    def close(self) -> None:
        if self.tlog is not None:
            self.tlog.close()
        self.link.close()
