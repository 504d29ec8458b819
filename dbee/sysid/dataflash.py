"""ArduPilot DataFlash (.bin) logs: a resynchronising record parser and a writer.

A DataFlash log is a stream of records ``0xA3 0x95 <type> <body>``. FMT records (type 128, 89 bytes)
give every other type its name, length, format characters and column names; FMTU, UNIT and MULT records
(where the log has them) give each column a unit and a multiplier. There is no checksum, so the parser
accepts a record only when the next header confirms its length (or the data ends there, or only bytes
without any header follow); anything else is skipped byte by byte up to the next header, and every skip is
reported. So a corrupt region also costs the record just before it, whose end cannot be told from the
damage. A flipped byte inside a record body cannot be detected; the format has no means to.

Values come back as the log stores them after the format character's own scaling, with ArduPilot's
arithmetic (and pymavlink DFReader's): 'c'/'C'/'e'/'E' hold centi-units (int / 100), 'L' holds 1e-7
degrees (int / 1e7); 'f' stays float32 and 'd' float64, so round trips are bit-identical. 'M' (flight mode)
is read as uint8, as ArduPilot declares it (DFReader reads int8; modes are < 128).

Why this parser and not pymavlink's DFReader (which tests/dbee/sysid/test_logs.py checks it against, record for
record, on every real log of the data folder): measured on the shipped 64 KiB ArduPlane log (2-core CPU,
2026-12), it reads every record in 9 ms where DFReader takes 59 ms (numpy decodes each message's records at
once); and it never decodes a record whose length the next header does not confirm: with one ATT record's type
byte flipped to IMU's, DFReader returns an IMU record made of the ATT's bytes and the next record's, which it
then loses, while this parser drops the ATT record and says so in ``skipped`` (DFReader prints to stdout).
"""

from __future__ import annotations

import os
import struct
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dbee.atomic import default_file_mode

HEADER = b"\xa3\x95"
FMT_TYPE = 128
FMT_LENGTH = 89
_FMT_BODY = struct.Struct("<BB4s16s64s")

# Format character -> (numpy dtype, divisor of the stored integer or None). Sizes as pymavlink's DFReader.
FORMAT_CHARS: dict[str, tuple[str | tuple, float | None]] = {
    "b": ("i1", None), "B": ("u1", None), "M": ("u1", None), "h": ("<i2", None), "H": ("<u2", None),
    "i": ("<i4", None), "I": ("<u4", None), "q": ("<i8", None), "Q": ("<u8", None),
    "g": ("<f2", None), "f": ("<f4", None), "d": ("<f8", None),
    "c": ("<i2", 100.0), "C": ("<u2", 100.0), "e": ("<i4", 100.0), "E": ("<u4", 100.0), "L": ("<i4", 1.0 / 1.0e-7),
    "n": ("S4", None), "N": ("S16", None), "Z": ("S64", None), "a": (("<i2", (32,)), None),
}  # fmt: skip
STRING_CHARS = "nNZ"
INTEGER_CHARS = "bBMhHiIqQ"


class DataFlashError(ValueError):
    """A DataFlash log cannot be parsed or a record cannot be written as asked."""


@dataclass(frozen=True)
class MessageFormat:
    """One FMT definition, with the units (FMTU/UNIT) and multipliers (FMTU/MULT) the log gives it."""

    type_id: int
    name: str
    length: int  # [bytes] whole record, the 3 header bytes included
    format: str
    columns: tuple[str, ...]
    units: tuple[str, ...] | None = None  # labels as the log's UNIT records spell them
    multipliers: tuple[float | None, ...] | None = None  # None where the format char scales or no MULT applies
    instance_column: str | None = None

    @property
    def dtype(self) -> np.dtype:
        """Packed little-endian record body, one field per column."""
        return np.dtype([(col, FORMAT_CHARS[ch][0]) for col, ch in zip(self.columns, self.format, strict=True)])

    @property
    def layout(self) -> tuple[int, str, tuple[str, ...]]:
        """What two FMT records of one type must agree on."""
        return self.length, self.format, self.columns


def body_length(format_chars: str) -> int:
    """Body size [bytes] of a record with these format characters; raises on an unknown character."""
    unknown = sorted(set(format_chars) - set(FORMAT_CHARS))
    if unknown:
        raise DataFlashError(f"unknown DataFlash format character(s) {unknown}; known: {''.join(FORMAT_CHARS)}")
    return int(np.dtype([(f"f{i}", FORMAT_CHARS[ch][0]) for i, ch in enumerate(format_chars)]).itemsize)


def _cstring(raw: bytes) -> str:
    raw = raw.split(b"\0", 1)[0]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


@dataclass(frozen=True)
class RawMessages:
    """All records of one message (one instance, for instanced messages), column -> array of shape (n,)."""

    format: MessageFormat
    values: dict[str, np.ndarray]
    offsets: np.ndarray  # [bytes] where each record starts in the file

    def __len__(self) -> int:
        return len(self.offsets)


@dataclass(frozen=True)
class DataFlashLog:
    """What :func:`parse_dataflash` found: formats by name, decoded records, and what it skipped and why."""

    formats: dict[str, MessageFormat]
    messages: dict[str, RawMessages]  # "IMU", or "IMU[0]" where FMTU marks an instance column
    skipped: list[str]
    record_count: int  # every accepted record, FMT and metadata included


class SkipLog:
    """Coalesces consecutive unusable bytes into one reported region, appended to ``reasons`` in byte order."""

    def __init__(self, reasons: list[str], unit: str = "header") -> None:
        self.reasons = reasons
        self._unit = unit
        self._start: int | None = None
        self._why = ""
        self._truncated: str | None = None

    def bad(self, start: int, why: str, truncated: str | None = None) -> None:
        """Bytes from ``start`` are unusable; ``truncated`` is the report if they turn out to be the tail."""
        if self._start is None:
            self._start, self._why, self._truncated = start, why, truncated

    def good(self, position: int, at_end: bool = False) -> None:
        """A valid record starts at ``position`` (or the data ends there, ``at_end``)."""
        if self._start is None:
            return
        if at_end and self._truncated:
            self.reasons.append(self._truncated)
        else:
            resync = "" if at_end else f"; resynchronised at the next {self._unit}"
            size = position - self._start
            self.reasons.append(f"bytes {self._start}..{position - 1} ({size} bytes): skipped ({self._why}){resync}")
        self._start = None


def _parse_fmt(body: bytes, offset: int) -> MessageFormat | str:
    type_id, length, name, fmt, columns = _FMT_BODY.unpack(body)
    name_s, fmt_s, columns_s = _cstring(name), _cstring(fmt), _cstring(columns)
    what = f"byte {offset}: FMT for type {type_id} ({name_s!r})"
    try:
        size = body_length(fmt_s)
    except DataFlashError as exc:
        return f"{what}: {exc}; its records cannot be read"
    column_names = tuple(columns_s.split(",")) if columns_s else ()
    if size + 3 != length:
        return f"{what}: bad FMT length {length} (format {fmt_s!r} needs {size + 3}); its records cannot be read"
    if len(column_names) != len(fmt_s) or len(set(column_names)) != len(column_names):
        return f"{what}: {len(column_names)} column names for {len(fmt_s)} format chars; its records cannot be read"
    return MessageFormat(type_id, name_s, length, fmt_s, column_names)


def parse_dataflash(data: bytes, messages: Sequence[str] | None = None) -> DataFlashLog:
    """Parse DataFlash bytes; decode only ``messages`` (names) if given. Never raises on bad data."""
    view = memoryview(data)
    size = len(data)
    last_header = data.rfind(HEADER)
    problems: list[str] = []
    skips = SkipLog(problems)
    by_type: dict[int, MessageFormat] = {
        FMT_TYPE: MessageFormat(FMT_TYPE, "FMT", FMT_LENGTH, "BBnNZ", ("Type", "Length", "Name", "Format", "Columns"))
    }
    offsets: dict[int, list[int]] = {}
    position = 0
    while position < size:
        if data[position : position + 2] != HEADER:
            skips.bad(position, "no record header")
            found = data.find(HEADER, position + 1)
            position = size if found < 0 else found
            continue
        if position + 3 > size:
            skips.bad(position, "header at the end", f"truncated final record at byte {position} (2 of 3+ bytes)")
            break
        fmt = by_type.get(data[position + 2])
        if fmt is None:
            skips.bad(position, f"message type {data[position + 2]} has no FMT")
            position += 1
            continue
        end = position + fmt.length
        if end > size:
            tail = f"truncated final record {fmt.name} at byte {position} ({size - position} of {fmt.length} bytes)"
            skips.bad(position, f"{fmt.name} record longer than the rest of the file", tail)
            position += 1
            continue
        if end < size and data[end : end + 2] != HEADER and end <= last_header:
            skips.bad(
                position, f"{fmt.name} record at byte {position} not followed by a header, so its end may be corrupt"
            )
            position += 1
            continue
        skips.good(position)
        if fmt.type_id == FMT_TYPE:
            parsed = _parse_fmt(bytes(view[position + 3 : end]), position)
            if isinstance(parsed, str):
                problems.append(parsed)
            elif parsed.type_id in by_type and by_type[parsed.type_id].layout != parsed.layout:
                old = by_type[parsed.type_id]
                problems.append(
                    f"byte {position}: FMT redefines type {parsed.type_id} ({old.name} -> {parsed.name}) with a "
                    f"different layout; kept the first definition"
                )
            elif parsed.type_id not in by_type:
                by_type[parsed.type_id] = parsed
        offsets.setdefault(fmt.type_id, []).append(position)
        position = end
    skips.good(size, at_end=True)

    formats = {fmt.name: fmt for fmt in by_type.values()}
    bodies = {tid: _decode(view, by_type[tid], offs) for tid, offs in offsets.items()}
    try:
        formats = _attach_units(formats, bodies, problems)
    except (TypeError, ValueError, IndexError) as exc:
        problems.append(f"FMTU/UNIT/MULT records unreadable ({exc}); units come from dbee's table instead")
    wanted = set(messages) if messages is not None else None
    decoded: dict[str, RawMessages] = {}
    for tid, (values, offs) in bodies.items():
        fmt = formats[by_type[tid].name]
        if wanted is not None and fmt.name not in wanted and tid != FMT_TYPE:
            continue
        decoded.update(_split_instances(fmt, values, offs))
    record_count = sum(len(o) for o in offsets.values())
    return DataFlashLog(formats, decoded, problems, record_count)


def _decode(view: memoryview, fmt: MessageFormat, offsets: list[int]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    body = b"".join(view[o + 3 : o + fmt.length] for o in offsets)
    records = np.frombuffer(body, dtype=fmt.dtype, count=len(offsets))
    values: dict[str, np.ndarray] = {}
    for column, char in zip(fmt.columns, fmt.format, strict=True):
        field = records[column]
        divisor = FORMAT_CHARS[char][1]
        if char in STRING_CHARS:
            values[column] = np.array([_cstring(bytes(v)) for v in field], dtype=object)
        elif divisor is not None:
            values[column] = field.astype(np.float64) / divisor
        else:
            values[column] = field.copy()
    return values, np.asarray(offsets, dtype=np.int64)


def _attach_units(
    formats: dict[str, MessageFormat], bodies: dict[int, tuple[dict[str, np.ndarray], np.ndarray]], problems: list[str]
) -> dict[str, MessageFormat]:
    """Give each format the units and multipliers of its FMTU record, resolved through UNIT and MULT."""

    def table(name: str) -> dict[str, np.ndarray]:
        fmt = formats.get(name)
        return bodies[fmt.type_id][0] if fmt is not None and fmt.type_id in bodies else {}

    unit_rows, mult_rows, fmtu_rows = table("UNIT"), table("MULT"), table("FMTU")
    units = {
        chr(int(i) & 0xFF): label for i, label in zip(unit_rows.get("Id", ()), unit_rows.get("Label", ()), strict=False)
    }
    # MULT stores float32 values cast to double; 7 significant digits recover the intended constant.
    mults = {
        chr(int(i) & 0xFF): float(f"{m:.7g}")
        for i, m in zip(mult_rows.get("Id", ()), mult_rows.get("Mult", ()), strict=False)
    }
    if not fmtu_rows:
        return formats
    by_type = {fmt.type_id: fmt for fmt in formats.values()}
    result = dict(formats)
    for type_id, unit_ids, mult_ids in zip(
        fmtu_rows.get("FmtType", ()), fmtu_rows.get("UnitIds", ()), fmtu_rows.get("MultIds", ()), strict=False
    ):
        fmt = by_type.get(int(type_id))
        if fmt is None:
            continue
        missing = sorted({u for u in unit_ids if u not in units and u not in "#-"})
        if missing:
            problems.append(f"FMTU for {fmt.name}: unit id(s) {missing} have no UNIT record; those units are unknown")
        labels = tuple(units.get(u, "" if u in "#-" else "?") for u in unit_ids.ljust(len(fmt.columns), "?"))
        factors = []
        for char, m in zip(fmt.format, mult_ids.ljust(len(fmt.columns), "-"), strict=False):
            value = mults.get(m)
            # A scaling format char already is the multiplier (ArduPilot logs both); 0 means "none".
            factors.append(None if FORMAT_CHARS[char][1] is not None or not value else value)
        instance = fmt.columns[unit_ids.index("#")] if "#" in unit_ids[: len(fmt.columns)] else None
        result[fmt.name] = replace(
            fmt, units=labels[: len(fmt.columns)], multipliers=tuple(factors), instance_column=instance
        )
    return result


def _split_instances(fmt: MessageFormat, values: dict[str, np.ndarray], offsets: np.ndarray) -> dict[str, RawMessages]:
    if fmt.instance_column is None:
        return {fmt.name: RawMessages(fmt, values, offsets)}
    instance = values[fmt.instance_column]
    out = {}
    for key in dict.fromkeys(instance.tolist()):
        mask = instance == key
        out[f"{fmt.name}[{key}]"] = RawMessages(fmt, {c: v[mask] for c, v in values.items()}, offsets[mask])
    return out


def read_dataflash_records(path: str | Path, messages: Sequence[str] | None = None) -> DataFlashLog:
    """Parse the DataFlash file at ``path`` (see :func:`parse_dataflash`)."""
    return parse_dataflash(Path(path).read_bytes(), messages)


# ArduPilot's UNIT and MULT identifiers (AP_Logger LogStructure.h); other labels get a free identifier.
_STANDARD_UNITS = {
    "": "-", "UNKNOWN": "?", "instance": "#", "s": "s", "m": "m", "m/s": "n", "m/s/s": "o", "rad": "r",
    "rad/s": "E", "rad/s/s": "L", "deg": "d", "deg/s": "k", "degheading": "h", "V": "v", "A": "A", "Ah": "a",
    "A.s": "i", "W": "W", "W.s": "J", "W.h": "X", "us": "Y", "Hz": "z", "degC": "O", "Pa": "P", "Ohm": "w",
    "%": "%", "rpm": "q",
}  # fmt: skip
_STANDARD_MULTS = {
    1e2: "2", 1.0: "1", 1e-1: "A", 1e-2: "B", 1e-3: "C", 1e-4: "D", 1e-5: "E", 1e-6: "F", 1e-7: "G", 1e-9: "I",
    3.6: "!", 3600.0: "/",
}  # fmt: skip
_FREE_IDS = "".join(chr(c) for c in range(33, 127) if chr(c) not in ",#-?")
_META_FORMATS = (
    ("UNIT", "QbZ", ("TimeUS", "Id", "Label")),
    ("MULT", "Qbd", ("TimeUS", "Id", "Mult")),
    ("FMTU", "QBNN", ("TimeUS", "FmtType", "UnitIds", "MultIds")),
)


class DataFlashWriter:
    """Write a DataFlash log that this module's parser and pymavlink's DFReader read back bit-identically.

    Use as a context manager; the file appears at ``path`` only when the block ends without an exception
    (written to a temporary file beside it, then ``os.replace``). Values are given in the units the format
    character implies ('c' in centi-units as a float, e.g. 12.34 for 1234); a value a scaled char cannot
    store exactly is refused, not rounded.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        handle, temp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        os.fchmod(handle, default_file_mode())  # mkstemp's 0600, not the 0644 of every other output
        self._file = os.fdopen(handle, "wb")
        self._temp = Path(temp)
        self._formats: dict[str, MessageFormat] = {}
        self._unit_ids: dict[str, str] = {}
        self._mult_ids: dict[float, str] = {}
        # Type 0 stays unused: DFReader reads an FMTU's TimeUS (0 here) as the type it describes.
        self._free_types = [*range(129, 256), *range(1, 128)]
        self._emit_format(
            MessageFormat(FMT_TYPE, "FMT", FMT_LENGTH, "BBnNZ", ("Type", "Length", "Name", "Format", "Columns"))
        )
        for name, chars, columns in _META_FORMATS:
            self._define(name, chars, columns)

    def __enter__(self) -> DataFlashWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._file.close()
            self._temp.unlink(missing_ok=True)

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self._file.closed:
            return
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self._temp, self.path)

    def define(
        self,
        name: str,
        format_chars: str,
        columns: Sequence[str] | str,
        units: Sequence[str] | None = None,
        multipliers: Sequence[float | None] | None = None,
    ) -> MessageFormat:
        """Declare message ``name`` (<= 4 chars): one format char per column; optional unit labels per column
        (e.g. "s", "rad", "rad/s", "instance" marks the instance column) and multipliers (stored value times
        multiplier = value in the unit). Emits FMT, and FMTU with any UNIT/MULT records it needs."""
        if name in self._formats:
            raise DataFlashError(f"message {name!r} is already defined; each message is defined once")
        fmt = self._define(name, format_chars, columns)
        if units is None and multipliers is None:
            return fmt
        units = list(units) if units is not None else ["UNKNOWN"] * len(fmt.columns)
        multipliers = list(multipliers) if multipliers is not None else [None] * len(fmt.columns)
        if len(units) != len(fmt.columns) or len(multipliers) != len(fmt.columns):
            raise DataFlashError(f"{name}: give one unit and one multiplier per column ({len(fmt.columns)} columns)")
        if any(u == "instance" and c not in "bBhHiIqQ" for u, c in zip(units, fmt.format, strict=True)):
            raise DataFlashError(f"{name}: an 'instance' column must be an integer (bBhHiIqQ), as DFReader requires")
        unit_ids = "".join(self._unit_id(u) for u in units)
        mult_ids = "".join(self._mult_id(m) for m in multipliers)
        self.write("FMTU", (0, fmt.type_id, unit_ids, mult_ids))
        return fmt

    def write(self, name: str, values: Sequence | None = None, /, **fields) -> None:
        """Write one record: ``values`` in column order, or the columns as keywords."""
        fmt = self._format(name)
        if values is not None:
            if fields or len(values) != len(fmt.columns):
                raise DataFlashError(f"{name}: give {len(fmt.columns)} values {fmt.columns} or keywords, not both")
            fields = dict(zip(fmt.columns, values, strict=True))
        self.write_many(name, {column: [value] for column, value in fields.items()})

    def write_many(self, name: str, columns: Mapping[str, Sequence | np.ndarray]) -> None:
        """Write n records at once from column arrays of shape (n,) (or (n, 32) for 'a')."""
        self._file.write(self.encode(name, columns).tobytes())

    def write_bytes(self, records: bytes) -> None:
        """Append records already encoded by :meth:`encode` (e.g. several messages interleaved by time)."""
        self._format("FMT")
        self._file.write(records)

    def encode(self, name: str, columns: Mapping[str, Sequence | np.ndarray]) -> np.ndarray:
        """Records as a structured array (3 header bytes + body each), validated as :meth:`write_many` does."""
        fmt = self._format(name)
        missing = [c for c in fmt.columns if c not in columns]
        extra = [c for c in columns if c not in fmt.columns]
        if missing or extra:
            raise DataFlashError(f"{name}: missing column(s) {missing}, unknown column(s) {extra}; has {fmt.columns}")
        counts = {len(columns[c]) for c in fmt.columns}
        if len(counts) > 1:
            raise DataFlashError(f"{name}: columns have different lengths {sorted(counts)}")
        count = counts.pop() if counts else 0
        # "," cannot be in a DataFlash column name, so the header field cannot clash with one.
        records = np.zeros(count, dtype=[(",header", "S3")] + fmt.dtype.descr)
        records[",header"] = HEADER + bytes([fmt.type_id])
        for column, char in zip(fmt.columns, fmt.format, strict=True):
            records[column] = _encode_column(f"{name}.{column}", char, columns[column])
        return records

    def _format(self, name: str) -> MessageFormat:
        if self._file.closed:
            raise DataFlashError(f"{self.path}: writer is closed")
        if name not in self._formats:
            raise DataFlashError(f"message {name!r} is not defined; call define({name!r}, ...) first")
        return self._formats[name]

    def _define(self, name: str, format_chars: str, columns: Sequence[str] | str) -> MessageFormat:
        columns = tuple(columns.split(",")) if isinstance(columns, str) else tuple(columns)
        joined = ",".join(columns)
        problem = None
        if not (0 < len(name) <= 4 and name.isascii() and name.isprintable()):
            problem = "name must be 1-4 printable ASCII characters"
        elif not 0 < len(format_chars) <= 16:
            problem = "1-16 format characters allowed"
        elif len(columns) != len(format_chars) or len(set(columns)) != len(columns) or not all(columns):
            problem = f"need {len(format_chars)} distinct non-empty column names, got {columns}"
        elif len(joined) > 64 or not joined.isascii() or any("," in c for c in columns):
            problem = "column names joined by ',' must be ASCII and at most 64 characters"
        elif not self._free_types:
            problem = "no free message type left (255 used)"
        if problem:
            raise DataFlashError(f"message {name!r}: {problem}")
        length = body_length(format_chars) + 3
        if length > 255:
            raise DataFlashError(f"message {name!r}: record of {length} bytes exceeds DataFlash's 255")
        fmt = MessageFormat(self._free_types.pop(0), name, length, format_chars, columns)
        self._emit_format(fmt)
        return fmt

    def _emit_format(self, fmt: MessageFormat) -> None:
        body = _FMT_BODY.pack(
            fmt.type_id, fmt.length, fmt.name.encode(), fmt.format.encode(), ",".join(fmt.columns).encode()
        )
        self._file.write(HEADER + bytes([FMT_TYPE]) + body)
        self._formats[fmt.name] = fmt

    def _unit_id(self, label: str | None) -> str:
        label = "" if label is None else label
        if label not in self._unit_ids:
            used = set(self._unit_ids.values())
            ident = _STANDARD_UNITS.get(label) or next(
                (c for c in _FREE_IDS if c not in used and c not in _STANDARD_UNITS.values()), None
            )
            if ident is None or len(label) > 64:
                raise DataFlashError(f"unit {label!r}: too long or no unit identifier left")
            self.write("UNIT", (0, ord(ident), label))
            self._unit_ids[label] = ident
        return self._unit_ids[label]

    def _mult_id(self, multiplier: float | None) -> str:
        if multiplier is None:
            return "-"
        multiplier = float(multiplier)
        if multiplier not in self._mult_ids:
            used = set(self._mult_ids.values())
            ident = _STANDARD_MULTS.get(multiplier) or next(
                (c for c in _FREE_IDS if c not in used and c not in _STANDARD_MULTS.values()), None
            )
            if not (np.isfinite(multiplier) and multiplier > 0) or ident is None:
                raise DataFlashError(f"multiplier {multiplier!r}: must be finite and > 0 (and at most 90 distinct)")
            self.write("MULT", (0, ord(ident), multiplier))
            self._mult_ids[multiplier] = ident
        return self._mult_ids[multiplier]


def _encode_column(where: str, char: str, values: Sequence | np.ndarray) -> np.ndarray:
    dtype, divisor = FORMAT_CHARS[char]
    if char in STRING_CHARS:
        width = np.dtype(dtype).itemsize
        encoded = [v if isinstance(v, bytes) else str(v).encode("ascii", "strict") for v in values]
        too_long = [v for v in encoded if len(v) > width]
        if too_long:
            raise DataFlashError(f"{where}: string(s) longer than {width} bytes: {too_long[:3]}")
        return np.array(encoded, dtype=dtype)
    array = np.asarray(values)
    if char == "a":
        if array.ndim != 2 or array.shape[1] != 32:
            raise DataFlashError(f"{where}: format 'a' stores 32 int16 per record; got shape {array.shape}")
        limits = np.iinfo(np.int16)
    elif char in "fdg":
        out = array.astype(dtype)
        if np.any(np.isfinite(array.astype(np.float64)) & ~np.isfinite(out)):
            raise DataFlashError(f"{where}: value outside the range of format '{char}' ({dtype})")
        return out
    else:
        limits = np.iinfo(np.dtype(dtype))
    if divisor is not None:
        stored = np.round(np.asarray(array, dtype=np.float64) * divisor)
        exact = stored / divisor == np.asarray(array, dtype=np.float64)
        if not np.all(exact):
            bad = np.asarray(array, dtype=np.float64)[~exact][:3]
            raise DataFlashError(
                f"{where}: {bad} not exactly storable by format '{char}' (integer / {divisor:g}); "
                f"round to that step first, or define the column as 'f' or 'd'"
            )
        array = stored
    elif array.dtype.kind == "f":
        if not np.all(np.isfinite(array) & (array == np.round(array))):
            raise DataFlashError(f"{where}: format '{char}' stores integers; got non-integral values")
    if array.size and (np.min(array) < limits.min or np.max(array) > limits.max):
        raise DataFlashError(f"{where}: values outside [{limits.min}, {limits.max}] of format '{char}'")
    return array.astype(np.int64 if array.dtype.kind == "f" else array.dtype).astype("<i2" if char == "a" else dtype)


def write_flight(
    path: str | Path,
    data: Mapping[str, Sequence | np.ndarray] | object,
    time: Sequence[float] | np.ndarray | None = None,
    units: Mapping[str, str] | None = None,
    format_char: str = "f",
) -> None:
    """Store a (simulated) flight as a DataFlash log, one message per column prefix.

    ``data`` maps "MSG.Field" names (e.g. "ATT.Roll", "DBEE.WhlL") to arrays of shape (n,) sampled at
    ``time`` [s] (shape (n,), >= 0; stored as TimeUS, so quantised to 1 µs); or it is a
    :class:`dbee.sysid.logs.LogTable` (its ``time``, ``columns`` and column units are used). Each message gets
    ``TimeUS`` plus its fields as ``format_char`` ('f' float32 or 'd' float64) with the unit labels of
    ``units`` (SI labels such as "rad", "rad/s", "V", "A", "us"; "UNKNOWN" where none is given), so readers
    need no unit table. A row whose fields of one message are all NaN is not written: nothing is invented.
    """
    if hasattr(data, "columns") and hasattr(data, "meta") and hasattr(data, "time"):
        units = {**{name: col.unit for name, col in data.meta.items()}, **(units or {})}
        time, data = data.time, data.columns
    if time is None:
        raise DataFlashError("write_flight: give time [s] for the columns (or pass a LogTable)")
    if format_char not in ("f", "d"):
        raise DataFlashError(f"write_flight: format_char must be 'f' or 'd', got {format_char!r}")
    time = np.asarray(time, dtype=np.float64)
    if time.ndim != 1 or not np.all(np.isfinite(time)) or np.any(time < 0.0) or np.any(np.diff(time) < 0.0):
        raise DataFlashError("write_flight: time must be finite, >= 0 and non-decreasing, shape (n,) [s]")
    time_us = np.round(time * 1e6).astype(np.uint64)
    groups: dict[str, list[str]] = {}
    for name in data:
        message, _, field = name.partition(".")
        if not field:
            raise DataFlashError(f"write_flight: column {name!r} needs a message prefix, e.g. 'DBEE.{name}'")
        groups.setdefault(message, []).append(field)
    units = units or {}
    chunks, keys = [], []
    with DataFlashWriter(path) as writer:
        for index, (message, fields) in enumerate(groups.items()):
            if len(fields) > 15:
                raise DataFlashError(f"write_flight: message {message!r} has {len(fields)} fields; split it (max 15)")
            writer.define(
                message,
                "Q" + format_char * len(fields),
                ("TimeUS", *fields),
                ("s", *(units.get(f"{message}.{f}", "UNKNOWN") for f in fields)),
                (1e-6, *([None] * len(fields))),
            )
            values = {f: np.asarray(data[f"{message}.{f}"], dtype=np.float64) for f in fields}
            wrong = [f for f, v in values.items() if v.shape != time.shape]
            if wrong:
                raise DataFlashError(f"write_flight: {message}.{wrong[0]} has shape != time's {time.shape}")
            keep = ~np.all(np.isnan(np.stack(list(values.values()))), axis=0)
            records = writer.encode(message, {"TimeUS": time_us[keep], **{f: v[keep] for f, v in values.items()}})
            chunks.append(records)
            keys.append(np.stack([time_us[keep], np.full(int(keep.sum()), index, np.uint64)]))
        # Interleave by time as a flight controller would, message order breaking ties.
        order_keys = np.concatenate(keys, axis=1) if keys else np.zeros((2, 0), np.uint64)
        rows = [bytes(r) for chunk in chunks for r in chunk.view(f"V{chunk.dtype.itemsize}")]
        writer.write_bytes(b"".join(rows[i] for i in np.lexsort((order_keys[1], order_keys[0]))))
