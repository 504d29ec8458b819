"""What vehicle a flight log comes from, read from the log's own records, and whether dbee can replay it.

ArduPilot writes every parameter at the start of a DataFlash log (PARM: Name, Value) and its firmware string
as the first MSG ("ArduCopter V4.6.0 (...)"); a telemetry log holds PARAM_VALUE when the ground station fetched
the parameters, STATUSTEXT and the HEARTBEAT's MAV_TYPE. What decides whether a log can be replayed is the
output wiring: dbee replays a bicopter with wheels whose six commands leave on RC passthrough outputs
(SERVOn_FUNCTION = 50 + RC channel, docs/deploy.md), and :func:`dbee.sysid.flight.read_flight` turns RCOU
C1..C6 into those commands. A log whose SERVOn_FUNCTION says otherwise is another vehicle (a quad's motors
3-4 would feed the wheel channels, its tilt servos none); a log without parameters (dbee's own simulated
logs) is taken as wired as docs/deploy.md says, and ``skipped`` says so.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from dbee.deploy.ardupilot import RCIN_FUNCTION_BASE
from dbee.deploy.channels import PassthroughMap
from dbee.sysid.logs import LogSeries

# ArduPilot's SRV_Channel::Aux_servo_function_t, the values a vehicle's outputs commonly carry.
SERVO_FUNCTIONS = {
    0: "disabled", 1: "RC passthrough", 2: "flap", 3: "flap auto", 4: "aileron", 6: "mount pan", 7: "mount tilt",
    16: "spoiler left", 17: "spoiler right", 19: "elevator", 21: "rudder", 24: "flaperon left",
    25: "flaperon right", 26: "ground steering", 27: "parachute", 28: "gripper", 29: "landing gear",
    41: "tilt motors front", 45: "tilt motors rear", 70: "throttle", 73: "throttle left", 74: "throttle right",
    75: "tilt motor front left", 76: "tilt motor front right", 77: "elevon left", 78: "elevon right",
    79: "v-tail left", 80: "v-tail right",
    **{33 + k: f"motor {k + 1}" for k in range(8)}, **{82 + k: f"motor {k + 9}" for k in range(4)},
    **{160 + k: f"motor {k + 13}" for k in range(20)},
    **{RCIN_FUNCTION_BASE + k: f"RCIN{k}" for k in range(1, 17)},
}  # fmt: skip
# Outputs that drive a propeller: Motor1..32, and a plane's throttles.
MOTOR_FUNCTIONS = frozenset([*range(33, 41), *range(82, 86), *range(160, 180), 70, 73, 74])
# Copter FRAME_CLASS / FRAME_TYPE (AP_Motors), Rover FRAME_CLASS (AP_MotorsUGV), with each class's motor count.
COPTER_CLASSES = {
    1: ("quad", 4), 2: ("hexa", 6), 3: ("octa", 8), 4: ("octaquad", 8), 5: ("Y6", 6), 6: ("heli", 1),
    7: ("tri", 3), 8: ("single copter", 1), 9: ("coax copter", 2), 10: ("bicopter", 2), 11: ("dual heli", 2),
    12: ("dodecahexa", 12), 13: ("heliquad", 4), 14: ("deca", 10),
}  # fmt: skip
COPTER_TYPES = {0: "+", 1: "X", 2: "V", 3: "H", 4: "V-tail", 5: "A-tail", 10: "Y6B", 11: "Y6F", 12: "BetaFlight X",
                13: "DJI X", 14: "clockwise X", 15: "I", 18: "BetaFlight X reversed", 19: "Y4"}  # fmt: skip
ROVER_CLASSES = {0: "undefined", 1: "rover", 2: "boat", 3: "balance bot"}
# MAVLink MAV_TYPE of a telemetry log's HEARTBEAT, for a log without a firmware string.
MAV_TYPES = {1: "fixed wing", 2: "quadrotor", 4: "helicopter", 10: "ground rover", 11: "surface boat",
             12: "submarine", 13: "hexarotor", 14: "octorotor", 15: "tricopter", 19: "VTOL",
             20: "VTOL quadrotor"}  # fmt: skip
DBEE = "dbee replays a bicopter with wheels: its six commands on RC passthrough outputs"
STILL_USABLE = (
    "its messages still read into SI tables (dbee.sysid.logs.read_log and align), but no replay or identification "
    "can run on it"
)
_FIRMWARE = re.compile(r"^(Ardu\w+|APM:\w+|APMrover2|Rover|Blimp|AntennaTracker)\b.*V?\d", re.IGNORECASE)


@dataclass(frozen=True)
class LogVehicle:
    """The vehicle a log describes: ``firmware`` ("" when the log names none), the output functions
    (SERVOn_FUNCTION by output n) and every logged parameter."""

    firmware: str = ""
    mav_type: int | None = None
    parameters: dict[str, float] = field(default_factory=dict)

    @property
    def functions(self) -> dict[int, int]:
        """Output n -> its SERVOn_FUNCTION, for the outputs the log gives."""
        out = {}
        for name, value in self.parameters.items():
            match = re.fullmatch(r"SERVO(\d+)_FUNCTION", name)
            if match:
                out[int(match[1])] = int(value)
        return dict(sorted(out.items()))

    @property
    def motors(self) -> int | None:
        """Propeller outputs (Motor1..32, throttles) among the output functions; None without parameters."""
        functions = self.functions
        return sum(f in MOTOR_FUNCTIONS for f in functions.values()) if functions else None

    def frame(self) -> str:
        """The frame as the log's FRAME_CLASS / FRAME_TYPE (or Q_ENABLE on a plane) names it; "" if unknown."""
        p, firmware = self.parameters, self.firmware.lower()
        if "plane" in firmware or (self.mav_type == 1 and "FRAME_CLASS" not in p):
            if p.get("Q_ENABLE", 0.0) >= 1.0:
                name, _ = COPTER_CLASSES.get(int(p.get("Q_FRAME_CLASS", 1)), ("multicopter", None))
                return f"quadplane ({name} {COPTER_TYPES.get(int(p.get('Q_FRAME_TYPE', 1)), '')})".replace(" )", ")")
            return "fixed wing"
        if "FRAME_CLASS" not in p:
            return MAV_TYPES.get(self.mav_type, "") if self.mav_type is not None else ""
        if "rover" in firmware or self.mav_type in (10, 11):
            return ROVER_CLASSES.get(int(p["FRAME_CLASS"]), f"FRAME_CLASS {int(p['FRAME_CLASS'])}")
        name, _ = COPTER_CLASSES.get(int(p["FRAME_CLASS"]), (f"FRAME_CLASS {int(p['FRAME_CLASS'])}", None))
        kind = COPTER_TYPES.get(int(p["FRAME_TYPE"])) if "FRAME_TYPE" in p and name not in ("heli", "tri") else None
        return f"{name} {kind}" if kind else name

    def describe(self) -> str:
        """One line: firmware, frame, motor count and the functions of the outputs in use."""
        parts = [self.firmware or (f"MAV_TYPE {self.mav_type}" if self.mav_type is not None else "unnamed firmware")]
        frame = self.frame()
        motors = self.motors
        if frame or motors is not None:
            count = "" if motors is None else f"{motors} motor" + ("" if motors == 1 else "s")
            parts.append(", ".join(x for x in (frame, count) if x))
        used = {n: f for n, f in self.functions.items() if f != 0}
        if used:
            names = (f"{n}: {SERVO_FUNCTIONS.get(f, f'function {f}')}" for n, f in used.items())
            parts.append("outputs " + ", ".join(names))
        return "; ".join(parts)

    def replay_problem(self, channels: PassthroughMap | None = None) -> str | None:
        """Why dbee cannot replay this log (None: it can, or the log does not say how it is wired)."""
        channels = channels if channels is not None else PassthroughMap()
        functions = self.functions
        if not functions:
            return None
        # read_flight takes command k from RCOU C(k+1); docs/deploy.md wires output n to RC channel n.
        expected = {k + 1: RCIN_FUNCTION_BASE + rc for k, rc in enumerate(channels.rc_channels)}
        wrong = {n: functions.get(n, 0) for n, f in expected.items() if functions.get(n, 0) != f}
        if not wrong:
            return None
        outputs, values = list(expected), list(expected.values())
        if outputs == list(range(outputs[0], outputs[0] + 6)) and values == list(range(values[0], values[0] + 6)):
            want = f"SERVO{outputs[0]}..{outputs[-1]}_FUNCTION = {values[0]}..{values[-1]}"
        else:
            want = ", ".join(f"SERVO{n}_FUNCTION = {f}" for n, f in expected.items())
        return f"the log is {self.describe()}; {DBEE} ({want}, docs/deploy.md); {STILL_USABLE}"


def log_vehicle(log: LogSeries) -> LogVehicle:
    """The :class:`LogVehicle` of a read DataFlash (PARM, MSG) or telemetry (PARAM_VALUE, STATUSTEXT,
    HEARTBEAT) log; the last value of a parameter logged twice counts, as it is the one the vehicle ran with."""
    parameters: dict[str, float] = {}
    texts: list[str] = []
    mav_type = None
    for name, series in log.messages.items():
        base = name.partition("[")[0]
        if base == "PARM" and {"Name", "Value"} <= set(series.fields):
            pairs = zip(series.fields["Name"], series.fields["Value"], strict=True)
        elif base == "PARAM_VALUE" and {"param_id", "param_value"} <= set(series.fields):
            pairs = zip(series.fields["param_id"], series.fields["param_value"], strict=True)
        else:
            pairs = ()
        for key, value in pairs:
            parameters[str(key)] = float(value)
        if base == "MSG" and "Message" in series.fields:
            texts += [str(t) for t in series.fields["Message"]]
        if base == "STATUSTEXT" and "text" in series.fields:
            texts += [str(t) for t in series.fields["text"]]
        if base == "HEARTBEAT" and "type" in series.fields and mav_type is None:
            # the vehicle's own heartbeat, not a ground station's (MAV_TYPE_GCS 6) or a companion's (18)
            types = [int(t) for t in series.fields["type"] if int(t) not in (6, 18)]
            mav_type = types[0] if types else None
    firmware = next((t.strip() for t in texts if _FIRMWARE.match(t.strip())), "")
    return LogVehicle(firmware, mav_type, parameters)
