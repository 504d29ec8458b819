"""What the runtime needs ArduPilot to be configured with, and the MAVLink semantics both ends share.

:func:`required_parameters` is the one list of autopilot parameters (name, value, why) that
``docs/deploy.md``, ``policy.json`` and the simulated vehicle all use, so the simulated vehicle runs the
configuration the documentation asks for. Parameter names are ArduPilot 4.5's; 4.7 renames
SYSID_MYGCS to MAV_GCS_SYSID. Items marked "bench-verify" are ArduPilot behaviour this project could
only read about, not run: check them with the propellers off before the first powered test.
"""

from __future__ import annotations

from dataclasses import dataclass

from dbee.deploy.channels import COMMAND_NAMES, PassthroughMap

# RC_CHANNELS_OVERRIDE field semantics (MAVLink common.xml, ArduPilot GCS_Common.cpp):
# channels 1-8: UINT16_MAX = ignore the field (keep the previous override, do not refresh its timeout),
#               0 = release the channel back to the RC receiver;
# channels 9-18: 0 or UINT16_MAX = ignore, UINT16_MAX - 1 = release.
UINT16_MAX = 65535
RELEASE_LOW = 0
RELEASE_HIGH = UINT16_MAX - 1

RCIN_FUNCTION_BASE = 50  # SERVOn_FUNCTION = 50 + k passes RC channel k through (51 = RCIN1 ... 66 = RCIN16)
GCS_SYSID = 255  # ArduPilot's default SYSID_MYGCS: RC overrides from any other system id are dropped
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
RC_OVERRIDE_TIME = 0.2  # [s] 10 missed 50 Hz cycles: the autopilot's own deadline if the companion dies


def override_field(channel: int, value: int | None) -> int:
    """The RC_CHANNELS_OVERRIDE field for 1-based ``channel``: ``value`` [µs], or None to leave it alone."""
    if value is None:
        return UINT16_MAX if channel <= 8 else 0
    return int(value)


def release_field(channel: int) -> int:
    """The field value that hands ``channel`` back to the RC receiver."""
    return RELEASE_LOW if channel <= 8 else RELEASE_HIGH


def parse_override_field(channel: int, raw: int) -> str | int:
    """``"ignore"``, ``"release"`` or the value [µs] of one received RC_CHANNELS_OVERRIDE field."""
    if channel <= 8:
        if raw == UINT16_MAX:
            return "ignore"
        return "release" if raw == RELEASE_LOW else int(raw)
    if raw in (0, UINT16_MAX):
        return "ignore"
    return "release" if raw == RELEASE_HIGH else int(raw)


@dataclass(frozen=True)
class Parameter:
    name: str
    value: float | int | str
    why: str


def required_parameters(channels: PassthroughMap | None = None, wheel_radius: float = 0.03,
                        wheel_offset: float = 0.085) -> list[Parameter]:  # fmt: skip
    """The autopilot configuration the runtime relies on, one :class:`Parameter` per setting; ``channels``
    default :class:`PassthroughMap`; ``wheel_radius`` [m] and ``wheel_offset`` [m] (half-track) are the
    asset's (encoders report radius x angle)."""
    channels = channels if channels is not None else PassthroughMap()
    out: list[Parameter] = []
    neutral = channels.neutral_pwm()
    limits = {"rotor": channels.pwm_limits, "wheel": channels._wheel_limits(), "tilt": channels.servo_limits}
    mask = 0
    for k, (name, rc) in enumerate(zip(COMMAND_NAMES, channels.rc_channels, strict=True)):
        kind = name.split("_")[0]
        meaning = {"rotor": "propeller idle", "wheel": "zero speed", "tilt": "tilt 0 rad"}[kind]
        low, high = (int(round(v)) for v in limits[kind])
        n = rc  # output n carries RC channel n: keeps the wiring table readable
        mask |= 1 << (n - 1)
        out += [
            Parameter(f"SERVO{n}_FUNCTION", RCIN_FUNCTION_BASE + rc,
                      f"RCIN{rc} passthrough: output {n} copies RC channel {rc}, which RC_CHANNELS_OVERRIDE writes "
                      f"with {name} (SET_ACTUATOR_CONTROL_TARGET is ignored by ArduPilot)"),
            Parameter(f"SERVO{n}_MIN", low, f"{name}: lowest value the map produces [us]"),
            Parameter(f"SERVO{n}_MAX", high, f"{name}: highest value the map produces [us]"),
            Parameter(f"SERVO{n}_TRIM", int(neutral[k]),
                      f"{name} neutral [us] ({meaning}): the value SERVO_RC_FS_MSK applies when RC input is lost"),
            Parameter(f"SERVO{n}_REVERSED", 0, "the maps carry the signs; a reversed output would flip them"),
            Parameter(f"RC{rc}_MIN", 1000, "RC input range: passthrough copies the raw value, keep the defaults"),
            Parameter(f"RC{rc}_MAX", 2000, f"as RC{rc}_MIN"),
            Parameter(f"RC{rc}_TRIM", 1500, f"as RC{rc}_MIN"),
            Parameter(f"RC{rc}_OPTION", 0, "no auxiliary switch function may sit on a command channel"),
        ]  # fmt: skip
    out += [
        Parameter("RC_OVERRIDE_TIME", RC_OVERRIDE_TIME,
                  "[s] overrides expire this long after the last refresh (ArduPilot default 3 s): the autopilot's own "
                  "deadline if the companion computer or its link dies; the runtime refreshes every 20 ms"),
        Parameter("SERVO_RC_FS_MSK", mask,
                  "bitmask of the six outputs: when RC input is lost (overrides expired, no receiver) they go to "
                  "SERVOn_TRIM instead of holding their last value, i.e. propellers idle, wheels stop, tilts "
                  "neutral (bench-verify)"),
        Parameter("RC_OPTIONS", 0,
                  "bit 1 (ignore MAVLink overrides) must stay clear; with no RC receiver fitted also consider bit 0"),
        Parameter("SYSID_MYGCS", GCS_SYSID,
                  "ArduPilot accepts RC_CHANNELS_OVERRIDE only from this system id; the runtime sends as 255 "
                  "(MAV_GCS_SYSID on 4.7)"),
        Parameter("FS_GCS_ENABLE", 1,
                  "GCS failsafe on losing the runtime's HEARTBEAT (sent at 1 Hz, the 5 s FS_GCS_TIMEOUT covers "
                  "it); it changes the flight mode only, the output protection is RC_OVERRIDE_TIME + SERVO_RC_FS_MSK"),
        Parameter("BRD_SAFETYENABLE", 1,
                  "passthrough outputs are not gated by arming in ArduPilot: keep the hardware safety switch as the "
                  "last interlock; the runtime sends non-idle commands only while the HEARTBEAT reports armed"),
        Parameter("SERIAL2_PROTOCOL", 2, "MAVLink2 on the companion's serial port (TELEM2); WHEEL_DISTANCE needs v2"),
        Parameter("SERIAL2_BAUD", 921, "921600 baud: 50 Hz overrides plus ~300 Hz of telemetry fit with margin"),
        Parameter("SR2_*", "0", "stream rates are requested per message with MAV_CMD_SET_MESSAGE_INTERVAL by the "
                  "runtime; set SRn_* only for a --dry-run, which sends nothing"),
        Parameter("VISO_TYPE", 1, "motion capture pose into the EKF (VISION_POSITION_ESTIMATE / ODOMETRY)"),
        Parameter("VISO_POS_X/Y/Z", "measure", "[m, FRD] the tracked point's offset from the body origin, which "
                  "must be the asset's base origin (the wheel-axle centre): LOCAL_POSITION_NED is then the "
                  "simulator's base position"),
        Parameter("INS_POS1_X/Y/Z", "measure", "[m, FRD] the IMU's offset from that same origin"),
        Parameter("EK3_SRC1_POSXY", 6, "ExternalNav (motion capture) position"),
        Parameter("EK3_SRC1_VELXY", 6, "ExternalNav velocity"),
        Parameter("EK3_SRC1_POSZ", 6, "ExternalNav height"),
        Parameter("EK3_SRC1_YAW", 6, "ExternalNav yaw: the terrain map is given in the motion-capture frame"),
        Parameter("WENC_TYPE", 1, "first wheel encoder (quadrature) -> WHEEL_DISTANCE[0], left wheel"),
        Parameter("WENC2_TYPE", 1, "second wheel encoder -> WHEEL_DISTANCE[1], right wheel"),
        Parameter("WENC_RADIUS", wheel_radius, "[m] wheel radius (asset): distances are radius x angle"),
        Parameter("WENC2_RADIUS", wheel_radius, "[m] as WENC_RADIUS"),
        Parameter("WENC_CPR", "measure", "encoder counts per wheel revolution (and WENC2_CPR)"),
        Parameter("WENC_POS_Y", -wheel_offset, "[m, FRD] left wheel (y right is positive in FRD)"),
        Parameter("WENC2_POS_Y", wheel_offset, "[m, FRD] right wheel"),
        Parameter("AHRS_ORIENTATION", 0, "board axes = body FRD, so ATTITUDE is the base attitude"),
    ]  # fmt: skip
    return out


def parameter_values(channels: PassthroughMap | None = None) -> dict[str, float]:
    """The numeric settings of :func:`required_parameters` by name: the configuration a simulated vehicle runs
    and a simulated log records (the settings to measure, e.g. VISO_POS_X, have no value and are left out)."""
    return {p.name: float(p.value) for p in required_parameters(channels) if isinstance(p.value, (int, float))}
