"""Flight and bench logs for system identification: readers and one time-aligned table.

Readers return a :class:`LogSeries`: per message, the samples on the log's own clock with every numeric
field in SI units (angles in rad, rates in rad/s, accelerations in m/s^2, charge in C, energy in J).
Exceptions, stated per column: pulse widths (PWM, RC) stay in µs ("us"), temperatures in degC, percentages
in "%", and a unit dbee does not know is kept as logged (its label says so; "?" where the log gives none).

Clocks (``LogSeries.clock``):
- DataFlash (.bin): ``TimeUS`` / 1e6, seconds since the autopilot booted (``TimeMS`` / 1e3 on old logs).
- MAVLink telemetry (.tlog): ``clock="receive"`` (default) is the 8-byte timestamp the ground station wrote
  before each message, seconds since the Unix epoch: every message has it and all share it, link latency
  included. ``clock="boot"`` uses the message's own ``time_boot_ms`` / ``time_usec`` (autopilot clock, no
  latency) and drops messages without one (SYS_STATUS, BATTERY_STATUS, ...), reported in ``skipped``.
- Bench CSV: the stand's ``Time (s)``, seconds since the sweep started.

Bad input never crashes a reader: what is valid is read and ``skipped`` says what was not and why;
:class:`LogError` is raised only when nothing is readable. Timestamps that go backwards are never sorted
into place: the longest in-order run of a message is kept and the rest reported.
"""

from __future__ import annotations

import bisect
import csv
import math
import struct
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbee.calibration import _COLUMNS as BENCH_CSV_COLUMNS  # the stand's headers, owned by calibration
from dbee.calibration import CalibrationError, read_bench_csv
from dbee.sysid.dataflash import INTEGER_CHARS, STRING_CHARS, SkipLog, parse_dataflash

GAP_FACTOR = 3.0
"""Default gap threshold of :func:`align`: a column is NaN between two samples further apart than
GAP_FACTOR times its median sample interval."""

_DEG = math.pi / 180.0
# Unit label (DataFlash UNIT or MAVLink dialect spelling) -> (SI label, factor to SI).
SI_UNITS: dict[str, tuple[str, float]] = {
    "": ("", 1.0), "-": ("", 1.0), "instance": ("", 1.0), "?": ("?", 1.0), "UNKNOWN": ("?", 1.0),
    "s": ("s", 1.0), "ds": ("s", 0.1), "cs": ("s", 0.01), "ms": ("s", 1e-3), "us": ("s", 1e-6), "ns": ("s", 1e-9),
    "m": ("m", 1.0), "dam": ("m", 10.0), "dm": ("m", 0.1), "cm": ("m", 0.01), "mm": ("m", 1e-3),
    "m/s": ("m/s", 1.0), "dm/s": ("m/s", 0.1), "cm/s": ("m/s", 0.01), "mm/s": ("m/s", 1e-3),
    "m/s/s": ("m/s^2", 1.0), "m/s^2": ("m/s^2", 1.0), "mG": ("m/s^2", 9.80665e-3),
    "rad": ("rad", 1.0), "deg": ("rad", _DEG), "cdeg": ("rad", 0.01 * _DEG), "degheading": ("rad", _DEG),
    "deglatitude": ("rad", _DEG), "deglongitude": ("rad", _DEG), "degE7": ("rad", 1e-7 * _DEG),
    "degE5": ("rad", 1e-5 * _DEG), "rad/s": ("rad/s", 1.0), "mrad/s": ("rad/s", 1e-3), "deg/s": ("rad/s", _DEG),
    "ddeg/s": ("rad/s", 0.1 * _DEG), "rpm": ("rad/s", 2.0 * math.pi / 60.0), "rad/s/s": ("rad/s^2", 1.0),
    "rad/s^2": ("rad/s^2", 1.0), "deg/s/s": ("rad/s^2", _DEG), "Hz": ("Hz", 1.0),
    "V": ("V", 1.0), "cV": ("V", 0.01), "mV": ("V", 1e-3), "A": ("A", 1.0), "cA": ("A", 0.01), "mA": ("A", 1e-3),
    "C": ("C", 1.0), "A.s": ("C", 1.0), "Ah": ("C", 3600.0), "mAh": ("C", 3.6),
    "W": ("W", 1.0), "Watt": ("W", 1.0), "J": ("J", 1.0), "W.s": ("J", 1.0), "W.h": ("J", 3600.0), "Wh": ("J", 3600.0),
    "hJ": ("J", 100.0), "Pa": ("Pa", 1.0), "hPa": ("Pa", 100.0), "kPa": ("Pa", 1e3), "mbar": ("Pa", 100.0),
    "degC": ("degC", 1.0), "cdegC": ("degC", 0.01), "T": ("T", 1.0), "gauss": ("T", 1e-4), "Gauss": ("T", 1e-4),
    "mgauss": ("T", 1e-7), "mGauss": ("T", 1e-7), "N": ("N", 1.0), "N.m": ("N.m", 1.0), "kg": ("kg", 1.0),
    "g": ("kg", 1e-3), "Ohm": ("Ohm", 1.0), "%": ("%", 1.0), "d%": ("%", 0.1), "c%": ("%", 0.01),
}  # fmt: skip


def to_si(label: str, *, pulse_width: bool = False) -> tuple[str, float]:
    """SI label and factor for a logged unit label; a pulse width in "us" stays µs; unknown labels stay as logged."""
    if pulse_width and label == "us":
        return "us", 1.0
    return SI_UNITS.get(label, (label, 1.0))


_IMU = {
    **{f"Gyr{a}": "rad/s" for a in "XYZ"}, **{f"Acc{a}": "m/s/s" for a in "XYZ"}, "Temp": "degC", "T": "degC",
    "GHz": "Hz", "AHz": "Hz", "I": "", "EG": "", "EA": "", "ErrG": "", "ErrA": "", "GH": "", "AH": "",
    "GyHlt": "", "AcHlt": "",
}  # fmt: skip
_PWM = {f"C{i}": "us" for i in range(1, 15)}
# Units of DataFlash fields as logged (after the format char's scaling), for logs without FMTU/UNIT/MULT.
DATAFLASH_UNITS: dict[str, dict[str, str]] = {
    "ATT": {"DesRoll": "deg", "Roll": "deg", "DesPitch": "deg", "Pitch": "deg", "DesYaw": "degheading",
            "Yaw": "degheading", "ErrRP": "", "ErrYaw": "", "AEKF": ""},
    "IMU": _IMU,
    "RCOU": _PWM,
    "RCIN": _PWM,
    "BAT": {"Volt": "V", "VoltR": "V", "Curr": "A", "CurrTot": "mAh", "EnrgTot": "W.h", "Temp": "degC",
            "Res": "Ohm", "Inst": "", "I": "", "RemPct": "%"},
    "BARO": {"Alt": "m", "Press": "Pa", "Temp": "degC", "CRt": "m/s", "SMS": "ms", "Offset": "m",
             "GndTemp": "degC", "Health": "", "I": ""},
    "GPS": {"Status": "", "GMS": "ms", "GWk": "", "NSats": "", "HDop": "", "Lat": "deg", "Lng": "deg", "Alt": "m",
            "Spd": "m/s", "GCrs": "degheading", "VZ": "m/s", "Yaw": "degheading", "U": "", "I": ""},
}  # fmt: skip
# MAVLink "unknown" sentinels: a field equal to one is not a measurement.
_MAVLINK_UNKNOWN = {
    ("SYS_STATUS", "voltage_battery"): 65535, ("SYS_STATUS", "current_battery"): -1,
    ("SYS_STATUS", "battery_remaining"): -1, ("BATTERY_STATUS", "voltages"): 65535,
    ("BATTERY_STATUS", "voltages_ext"): 0, ("BATTERY_STATUS", "current_battery"): -1,
    ("BATTERY_STATUS", "current_consumed"): -1, ("BATTERY_STATUS", "energy_consumed"): -1,
    ("BATTERY_STATUS", "temperature"): 32767, ("BATTERY_STATUS", "battery_remaining"): -1,
}  # fmt: skip


class LogError(ValueError):
    """A log cannot be read at all, or a request names something the log does not have."""


@dataclass(frozen=True)
class Column:
    """Where one table column came from and what its numbers mean."""

    name: str
    unit: str  # SI label ("rad", "m/s^2"); "us" pulse width; "?" unknown; else as logged
    source: str  # message and field, e.g. "ATT.Roll", "ATTITUDE.roll", "csv column 'Thrust (gf)'"
    logged_unit: str = ""  # as the log stated it, before conversion
    hold: bool = False  # zero-order hold (discrete values) instead of linear interpolation
    max_gap: float = math.inf  # [s] NaN between samples further apart than this


@dataclass(frozen=True)
class MessageSeries:
    """All samples of one message: ``time`` [s] and each field [SI], arrays of shape (sample_count,)."""

    name: str
    time: np.ndarray
    fields: dict[str, np.ndarray]
    units: dict[str, str]
    logged_units: dict[str, str]
    sources: dict[str, str]
    hold: frozenset[str] = frozenset()

    def __len__(self) -> int:
        return len(self.time)

    def column(self, field_name: str, name: str | None = None, max_gap: float = math.inf) -> Column:
        """The :class:`Column` description of ``field_name`` (named ``name``, default "MSG.Field")."""
        return Column(
            name or f"{self.name}.{field_name}",
            self.units[field_name],
            self.sources[field_name],
            self.logged_units[field_name],
            field_name in self.hold,
            max_gap,
        )


@dataclass(frozen=True, eq=False)
class LogSeries(Mapping[str, MessageSeries]):
    """A read log: message name -> :class:`MessageSeries`, with what was skipped and the clock used."""

    messages: dict[str, MessageSeries]
    skipped: list[str]
    source_path: Path | None
    clock: str

    def __getitem__(self, name: str) -> MessageSeries:
        if name not in self.messages:
            raise KeyError(f"{self.source_path}: no message {name!r}; has {sorted(self.messages)[:40]}")
        return self.messages[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.messages)

    def __len__(self) -> int:
        return len(self.messages)


@dataclass(frozen=True)
class LogTable:
    """Columns resampled onto one clock: ``time`` [s] shape (sample_count,), each column the same shape.

    ``time`` is on the log's own clock (see the module docstring) and starts where the log's samples do;
    ``meta[name]`` says each column's unit and source; NaN means "not measured there", never filled in.
    """

    time: np.ndarray
    columns: dict[str, np.ndarray]
    meta: dict[str, Column]
    skipped: list[str] = field(default_factory=list)
    source_path: Path | None = None
    clock: str = ""

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.time)


def _in_order(name: str, time: np.ndarray, skipped: list[str]) -> np.ndarray | None:
    """Indices of the longest non-decreasing run of ``time`` (None if already in order)."""
    if len(time) < 2 or np.all(np.diff(time) >= 0):
        return None
    tails: list[float] = []
    tail_index: list[int] = []
    previous = np.full(len(time), -1)
    for i, t in enumerate(time.tolist()):
        k = bisect.bisect_right(tails, t)
        if k == len(tails):
            tails.append(t)
            tail_index.append(i)
        else:
            tails[k], tail_index[k] = t, i
        previous[i] = tail_index[k - 1] if k else -1
    keep, i = [], tail_index[-1]
    while i >= 0:
        keep.append(i)
        i = previous[i]
    skipped.append(
        f"message {name}: {len(time) - len(keep)} sample(s) dropped, timestamps going backwards "
        f"(kept the longest in-order run of {len(keep)})"
    )
    return np.asarray(keep[::-1])


def _series(name, time, fields, units, logged, sources, hold, skipped) -> MessageSeries:
    keep = _in_order(name, time, skipped) if np.all(np.isfinite(time)) else None
    if keep is not None:
        time, fields = time[keep], {k: v[keep] for k, v in fields.items()}
    return MessageSeries(name, time, fields, units, logged, sources, frozenset(hold))


def _read_bytes(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LogError(f"{path}: cannot read ({exc.strerror}); check the path") from exc
    if not data:
        raise LogError(f"{path}: empty file, no log records in it")
    return data


def read_dataflash(path: str | Path, messages: Sequence[str] | None = None) -> LogSeries:
    """Read an ArduPilot DataFlash .bin log; ``messages`` limits which are decoded (e.g. ["ATT", "IMU"]).

    Units come from the log's FMTU/UNIT/MULT records where present, else from :data:`DATAFLASH_UNITS`.
    """
    path = Path(path)
    log = parse_dataflash(_read_bytes(path), messages)
    skipped = list(log.skipped)
    if messages is not None and not set(messages) & {raw.format.name for raw in log.messages.values()}:
        raise LogError(f"{path}: none of the messages {list(messages)} has records; it has {sorted(log.formats)}")
    if not any(raw.format.name not in ("FMT", "UNIT", "MULT", "FMTU") for raw in log.messages.values()):
        found = "no data records" if log.record_count else "no DataFlash records"
        raise LogError(f"{path}: {found} ({'; '.join(skipped[:3]) or 'nothing skipped'}); is it an ArduPilot .bin?")
    out = {}
    for name, raw in log.messages.items():
        fmt = raw.format
        fallback = DATAFLASH_UNITS.get(fmt.name) or DATAFLASH_UNITS.get(fmt.name.rstrip("0123456789"), {})
        if "TimeUS" in raw.values:
            time = raw.values["TimeUS"].astype(np.float64) / 1e6
        elif "TimeMS" in raw.values:
            time = raw.values["TimeMS"].astype(np.float64) / 1e3
        else:
            time = np.full(len(raw), np.nan)
        fields, units, logged, sources, hold = {}, {}, {}, {}, set()
        for i, (column, char) in enumerate(zip(fmt.columns, fmt.format, strict=True)):
            sources[column] = f"{name}.{column}"
            if char in STRING_CHARS or char == "a":
                fields[column], units[column], logged[column] = raw.values[column], "", ""
                continue
            if column in ("TimeUS", "TimeMS"):
                fields[column], units[column], logged[column] = time, "s", column[-2:].lower()
                continue
            label = fmt.units[i] if fmt.units else "?"
            label = fallback.get(column, "?") if label in ("?", "UNKNOWN") else label
            multiplier = fmt.multipliers[i] if fmt.multipliers else None
            value = raw.values[column].astype(np.float64)
            logged[column] = label if multiplier in (None, 1.0) else f"{multiplier:g} {label}"
            if multiplier not in (None, 1.0):
                value = value * multiplier
            # ArduPilot's "us" unit (UNIT id 'Y') is a pulse width; its times are 's' with multiplier 1e-6.
            units[column], factor = to_si(label, pulse_width=True)
            fields[column] = value if factor == 1.0 else value * factor
            if units[column] == "us" or (char in INTEGER_CHARS and units[column] == ""):
                hold.add(column)
        out[name] = _series(name, time, fields, units, logged, sources, hold, skipped)
    return LogSeries(out, skipped, path, "DataFlash TimeUS (TimeMS on old logs): s since autopilot boot")


def _tlog_frame(data: bytes, position: int, mav) -> tuple[str, int, object]:
    """What starts at ``position``: ("ok", end, message), ("unknown", end, id), ("truncated", length, None)
    or ("bad", 0, reason). A tlog record is an 8-byte big-endian µs timestamp, then one MAVLink frame."""
    from pymavlink.dialects.v20.ardupilotmega import MAVLink_unknown

    size = len(data)
    if position + 10 > size or data[position + 8] not in (0xFD, 0xFE):
        return ("truncated", 9, None) if position + 9 > size else ("bad", 0, "no MAVLink frame")
    length = data[position + 9]
    if data[position + 8] == 0xFE:
        frame = 8 + length
    elif position + 11 > size:
        return "truncated", 20 + length, None
    else:
        frame = 12 + length + (13 if data[position + 10] & 1 else 0)  # v2, 13-byte signature if signed
    end = position + 8 + frame
    if end > size:
        return "truncated", frame + 8, None
    try:
        message = mav.decode(bytearray(data[position + 8 : end]))
    except Exception as exc:  # pymavlink raises MAVError, struct.error and others on bad frames
        return "bad", 0, f"bad frame: {str(exc)[:60]}"
    if isinstance(message, MAVLink_unknown):
        # No CRC to check without the definition: trust the framing only if a frame follows.
        if end == size or (end + 9 <= size and data[end + 8] in (0xFD, 0xFE)):
            return "unknown", end, message.get_msgId()
        return "bad", 0, "unknown message id, not followed by a frame"
    return "ok", end, message


def _tlog_frames(data: bytes, skipped: list[str]) -> list[tuple[int, object]]:
    """(timestamp [µs], message) for every MAVLink frame whose CRC checks, resynchronising on bad bytes."""
    from pymavlink.dialects.v20 import ardupilotmega

    mav = ardupilotmega.MAVLink(None)
    frames, unknown, position = [], Counter(), 0
    skips = SkipLog(skipped, "frame")
    while position < len(data):
        kind, end, payload = _tlog_frame(data, position, mav)
        if kind in ("bad", "truncated"):
            tail = f"truncated final record at byte {position} ({len(data) - position} of {end} bytes)"
            skips.bad(
                position, payload or "frame longer than the rest of the file", tail if kind == "truncated" else None
            )
            position += 1
            continue
        skips.good(position)
        if kind == "unknown":
            unknown[payload] += 1
        else:
            frames.append((struct.unpack(">Q", data[position : position + 8])[0], payload))
        position = end
    skips.good(len(data), at_end=True)
    for msg_id, count in sorted(unknown.items()):
        skipped.append(f"message id {msg_id}: {count} frame(s) unknown to the ardupilotmega dialect, skipped")
    return frames


_MAVLINK_INTEGERS = ("int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t", "uint64_t")


def read_tlog(path: str | Path, messages: Sequence[str] | None = None, clock: str = "receive") -> LogSeries:
    """Read a MAVLink telemetry log (.tlog); ``messages`` limits which types are kept (e.g. ["ATTITUDE"]).

    Units come from the ardupilotmega dialect's field units (mG -> m/s^2, mrad/s -> rad/s, mV -> V, cA -> A,
    cdegC -> degC, ...); RAW_IMU is read as ArduPilot fills it (mG, mrad/s). Array fields become
    ``name_0``, ``name_1``, ...; "unknown" sentinels (e.g. SYS_STATUS current_battery -1) and WHEEL_DISTANCE
    entries past ``count`` become NaN. Messages from several systems/components are kept apart as
    ``TYPE[system:component]``. ``clock``: "receive" or "boot" (see the module docstring).
    """
    path = Path(path)
    if clock not in ("receive", "boot"):
        raise LogError(f"{path}: clock must be 'receive' or 'boot', got {clock!r}")
    skipped: list[str] = []
    frames = _tlog_frames(_read_bytes(path), skipped)
    if not frames:
        raise LogError(f"{path}: no valid MAVLink frames ({'; '.join(skipped[:3])}); is it a .tlog?")
    grouped: dict[tuple[str, int, int], list[tuple[int, object]]] = {}
    for stamp, message in frames:
        if messages is None or message.get_type() in messages:
            key = (message.get_type(), message.get_srcSystem(), message.get_srcComponent())
            grouped.setdefault(key, []).append((stamp, message))
    sources_per_type = Counter(kind for kind, _, _ in grouped)
    out = {}
    for (kind, system, component), rows in grouped.items():
        name = kind if sources_per_type[kind] == 1 else f"{kind}[{system}:{component}]"
        first = rows[0][1]
        if clock == "receive":
            time = np.array([stamp for stamp, _ in rows], dtype=np.float64) / 1e6
        elif "time_boot_ms" in first.get_fieldnames():
            time = np.array([m.time_boot_ms for _, m in rows], dtype=np.float64) / 1e3
        elif "time_usec" in first.get_fieldnames():
            time = np.array([m.time_usec for _, m in rows], dtype=np.float64) / 1e6
        else:
            skipped.append(f"message {name}: {len(rows)} sample(s) dropped, no time_boot_ms/time_usec for clock='boot'")
            continue
        fields, units, logged, sources, hold = {}, {}, {}, {}, set()
        for field_name, ctype in zip(first.get_fieldnames(), first.fieldtypes, strict=True):
            raw = [getattr(m, field_name) for _, m in rows]
            label = (first.fieldunits_by_name or {}).get(field_name, "")
            si, factor = to_si(label, pulse_width=field_name.endswith("_raw"))
            source = f"{kind}.{field_name}"
            if ctype == "char":
                fields[field_name], units[field_name], logged[field_name] = np.array(raw, dtype=object), "", ""
                sources[field_name] = source
                continue
            try:
                matrix = np.array([list(v) if isinstance(v, (bytes, list)) else [v] for v in raw], dtype=np.float64)
            except (TypeError, ValueError) as exc:
                skipped.append(f"field {source}: not numeric ({exc}); left out")
                continue
            sentinel = _MAVLINK_UNKNOWN.get((kind, field_name))
            if sentinel is not None:
                matrix[matrix == sentinel] = np.nan
            if factor != 1.0:
                matrix = matrix * factor
            is_array = isinstance(raw[0], (bytes, list))
            for i in range(matrix.shape[1]):
                column = f"{field_name}_{i}" if is_array else field_name
                fields[column], units[column], logged[column] = matrix[:, i], si, label
                sources[column] = f"{source}[{i}]" if is_array else source
                if si == "us" or (ctype in _MAVLINK_INTEGERS and si == ""):
                    hold.add(column)
        if kind == "WHEEL_DISTANCE":
            count = fields["count"]
            for i in range(16):
                fields[f"distance_{i}"] = np.where(i < count, fields[f"distance_{i}"], np.nan)
        out[name] = _series(name, time, fields, units, logged, sources, hold, skipped)
    if not out:
        kinds = sorted({m.get_type() for _, m in frames})
        raise LogError(f"{path}: none of the messages {list(messages or [])} has samples; it has {kinds}")
    description = "tlog receive time: s since Unix epoch" if clock == "receive" else "autopilot boot time [s]"
    return LogSeries(out, skipped, path, description)


def read_bench_series(path: str | Path) -> LogSeries:
    """Read an RCbenchmark CSV export (via :func:`dbee.calibration.read_bench_csv`) as one message "BENCH".

    Fields: pwm [µs], thrust [N], voltage [V], current [A], power [W], electrical_speed [rad/s] (the stand's
    electrical RPM), on the stand's ``Time (s)`` clock.
    """
    path = Path(path)
    try:
        run = read_bench_csv(path)
        with path.open(encoding="utf-8-sig", newline="") as handle:
            rows = list(csv.DictReader(handle))
        # read_bench_csv drops the stand's clock and sorts by PWM; the same sort recovers each row's time.
        file_pwm = np.array([float(r[BENCH_CSV_COLUMNS["pwm"]]) for r in rows])
        file_time = np.array([float(r["Time (s)"]) for r in rows])
    except (CalibrationError, KeyError, ValueError, TypeError) as exc:
        raise LogError(f"{path}: not a readable RCbenchmark export ({exc}); expected its 'Time (s)' column") from exc
    order = np.argsort(file_pwm)
    if not np.array_equal(file_pwm[order], run.pwm):
        raise LogError(f"{path}: rows changed while reading; read it again")
    time = file_time[order]
    by_time = np.argsort(time, kind="stable")
    quantities = {
        "pwm": (run.pwm, "us", "µs"), "thrust": (run.thrust, "N", "gf"), "voltage": (run.voltage, "V", "V"),
        "current": (run.current, "A", "A"), "power": (run.power, "W", "W"),
        "electrical_speed": (run.rpm * (2.0 * math.pi / 60.0), "rad/s", "rpm"),
    }  # fmt: skip
    header = {**BENCH_CSV_COLUMNS, "electrical_speed": BENCH_CSV_COLUMNS["rpm"]}
    skipped: list[str] = []
    fields = {k: v[by_time] for k, (v, _, _) in quantities.items()}
    units = {k: unit for k, (_, unit, _) in quantities.items()}
    logged = {k: logged for k, (_, _, logged) in quantities.items()}
    sources = {k: f"csv column {header[k]!r}" for k in quantities}
    series = _series("BENCH", time[by_time], fields, units, logged, sources, ("pwm",), skipped)
    return LogSeries({"BENCH": series}, skipped, path, "bench stand Time (s): s since the sweep started")


def read_bench_csv_table(path: str | Path) -> LogTable:
    """The bench export as a table of its measured rows (no resampling): columns "BENCH.pwm" [µs], ... ."""
    log = read_bench_series(path)
    return align(log, [f"BENCH.{f}" for f in log["BENCH"].fields], reference="BENCH")


def _resample(time: np.ndarray, values: np.ndarray, grid: np.ndarray, hold: bool, max_gap: float) -> np.ndarray:
    """Values at ``grid``: exact at sample times, interpolated (or held) strictly between two samples at most
    ``max_gap`` apart, NaN elsewhere (before the first, after the last, across longer gaps)."""
    out = np.full(grid.shape, np.nan)
    if len(time) == 0:
        return out
    left = np.searchsorted(time, grid, side="right") - 1
    inside = (left >= 0) & (grid <= time[-1])
    left = np.clip(left, 0, len(time) - 1)
    exact = inside & (time[left] == grid)
    right = np.minimum(left + 1, len(time) - 1)
    between = inside & ~exact & (time[right] - time[left] <= max_gap)
    out[exact] = values[left[exact]]
    l, r = left[between], right[between]
    if hold:
        out[between] = values[l]
    else:
        weight = (grid[between] - time[l]) / (time[r] - time[l])
        out[between] = values[l] + weight * (values[r] - values[l])
    return out


def align(
    log: LogSeries,
    columns: Sequence[str] | Mapping[str, str],
    *,
    rate_hz: float | None = None,
    reference: str | None = None,
    max_gap: float | None = None,
) -> LogTable:
    """Resample ``columns`` ("MSG.Field", or {table name: "MSG.Field"}) onto one clock, never extrapolating.

    The clock is ``reference``'s sample times, or a uniform grid at ``rate_hz`` from the earliest first
    sample of the columns to the latest last one. Continuous fields are interpolated linearly; discrete ones
    (integer fields without a unit: modes, flags, counts; and pulse widths in µs, which an autopilot holds
    until its next output) are held from the previous sample. A column is NaN outside its own samples' span
    and between two samples more than ``max_gap`` [s] apart (default GAP_FACTOR times its median interval).
    """
    if (rate_hz is None) == (reference is None):
        raise LogError("align: give exactly one of rate_hz (uniform clock) or reference (a message's clock)")
    wanted = dict(columns) if isinstance(columns, Mapping) else {c: c for c in columns}
    picked = []
    for out_name, spec in wanted.items():
        message, _, field_name = spec.rpartition(".")
        if message not in log.messages:
            raise LogError(f"{log.source_path}: column {spec!r}: no message {message!r}; has {sorted(log)[:40]}")
        series = log.messages[message]
        if field_name not in series.fields:
            raise LogError(f"{log.source_path}: column {spec!r}: {message} has fields {list(series.fields)}")
        if series.fields[field_name].dtype == object or series.fields[field_name].ndim != 1:
            raise LogError(f"{log.source_path}: column {spec!r} is text or an array, not a numeric series")
        if not np.all(np.isfinite(series.time)):
            raise LogError(f"{log.source_path}: column {spec!r}: {message} has no timestamps to align on")
        picked.append((out_name, series, field_name))
    if reference is not None:
        if reference not in log.messages:
            raise LogError(f"{log.source_path}: reference {reference!r} is not a message; has {sorted(log)[:40]}")
        grid = log.messages[reference].time
    else:
        if not rate_hz > 0:
            raise LogError(f"align: rate_hz must be > 0, got {rate_hz}")
        spans = [(s.time[0], s.time[-1]) for _, s, _ in picked if len(s)]
        if not spans:
            raise LogError(f"{log.source_path}: the requested columns have no samples")
        start, stop = min(a for a, _ in spans), max(b for _, b in spans)
        grid = start + np.arange(int(math.floor((stop - start) * rate_hz + 1e-9)) + 1) / rate_hz
    table, meta = {}, {}
    for out_name, series, field_name in picked:
        gap = max_gap
        if gap is None:
            steps = np.diff(series.time)
            steps = steps[steps > 0]  # repeated timestamps are not an interval
            gap = GAP_FACTOR * float(np.median(steps)) if len(steps) else 0.0
        column = series.column(field_name, out_name, gap)
        table[out_name] = _resample(series.time, series.fields[field_name].astype(np.float64), grid, column.hold, gap)
        meta[out_name] = column
    return LogTable(np.array(grid, dtype=np.float64), table, meta, list(log.skipped), log.source_path, log.clock)


def read_log(path: str | Path, messages: Sequence[str] | None = None) -> LogSeries:
    """Read a .bin/.BIN (DataFlash), .tlog (MAVLink telemetry) or .csv (RCbenchmark bench) file by extension."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return read_dataflash(path, messages)
    if suffix == ".tlog":
        return read_tlog(path, messages)
    if suffix == ".csv":
        return read_bench_series(path)
    raise LogError(
        f"{path}: unsupported log type {path.suffix!r}; give a .bin (ArduPilot DataFlash), .tlog (MAVLink "
        f"telemetry) or .csv (RCbenchmark bench export), or call read_dataflash/read_tlog directly"
    )
