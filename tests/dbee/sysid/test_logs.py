"""dbee.sysid.logs and dbee.sysid.dataflash: the real ArduPilot log, damaged copies of it, the writer's round
trip (against pymavlink's DFReader too), a pymavlink-written .tlog, and the bench CSV. CPU only, no Warp."""

from __future__ import annotations

import math
import re
import struct

import numpy as np
import pytest
from pymavlink import DFReader
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from dbee.calibration import DATA_ENV, GRAM_FORCE, data_dir, read_bench_csv
from dbee.sysid.dataflash import DataFlashError, DataFlashWriter, parse_dataflash, write_flight
from dbee.sysid.logs import LogError, align, read_bench_csv_table, read_dataflash, read_log, read_tlog

COMPARED = ("ATT", "IMU", "RCOU", "BAT")
REAL_COUNTS = {"ATT": 24, "IMU": 45, "IMU2": 45, "RCOU": 23, "RCIN": 23, "BAT": 8, "GPS": 5, "BARO": 8, "FMT": 132}


@pytest.fixture(scope="module")
def real_bin():
    """The real ArduPilot DataFlash log of the shared data folder; skips when absent."""
    path = data_dir() / "logs" / "arduplane_pixracer.BIN"
    if not path.is_file():
        pytest.skip(f"measured data not found at {path}; set {DATA_ENV}")
    return path


def dfreader_messages(path, types=COMPARED) -> dict[str, list]:
    reader = DFReader.DFReader_binary(str(path))
    found: dict[str, list] = {t: [] for t in types}
    while (message := reader.recv_match(type=list(types))) is not None:
        found[message.get_type()].append(message)
    return found


def record_offsets(data: bytes, name: str) -> np.ndarray:
    return parse_dataflash(data).messages[name].offsets


# --- the real log -------------------------------------------------------------------------------------------


def test_real_bin_counts_and_truncated_tail(real_bin):
    log = read_dataflash(real_bin)
    assert {name: len(log[name]) for name in REAL_COUNTS} == REAL_COUNTS
    # The file was cut at 64 KiB inside an AHR2 record: reported, not guessed at.
    assert log.skipped == ["truncated final record AHR2 at byte 65512 (24 of 45 bytes)"]
    assert "AHR2" in log and len(log["AHR2"]) == 23


def test_parser_matches_dfreader_on_real_file(real_bin):
    raw = parse_dataflash(real_bin.read_bytes()).messages
    reader = DFReader.DFReader_binary(str(real_bin))
    theirs = {reader.formats[t].name: c for t, c in enumerate(reader.counts) if c}
    theirs["AHR2"] -= 1  # DFReader's index counts the cut-off final record too
    assert {name: len(m) for name, m in raw.items()} == theirs
    reference = dfreader_messages(real_bin)
    for name in COMPARED:
        ours, theirs = raw[name], reference[name]
        assert len(ours) == len(theirs), name
        for column in ours.format.columns:
            expected = np.array([getattr(m, column) for m in theirs], dtype=np.float64)
            np.testing.assert_array_equal(ours.values[column].astype(np.float64), expected, err_msg=f"{name}.{column}")


def real_logs() -> list:
    """Every real DataFlash log of the shared data folder (a skip where there is none)."""
    folder = data_dir() / "logs"
    found = sorted(p for p in folder.glob("*") if p.suffix.lower() == ".bin") if folder.is_dir() else []
    return found or [pytest.param(None, marks=pytest.mark.skip(reason=f"no .bin log in {folder}; set {DATA_ENV}"))]


@pytest.mark.parametrize("path", real_logs(), ids=lambda p: getattr(p, "name", "none"))
def test_every_real_log_matches_dfreader_record_for_record(path):
    """Every message and column of every real log as pymavlink's DFReader reads it: our instances (IMU[0],
    IMU[1]) joined in file order are DFReader's one IMU; its index also counts a cut-off final record, which
    we report as truncated instead."""
    log = parse_dataflash(path.read_bytes())
    ours: dict[str, list] = {}
    for raw in log.messages.values():
        ours.setdefault(raw.format.name, []).append(raw)
    reader = DFReader.DFReader_binary(str(path))
    theirs: dict[str, list] = {}
    while (message := reader.recv_msg()) is not None:
        theirs.setdefault(message.get_type(), []).append(message)
    tails = {re.match(r"truncated final record (\w+) ", s)[1] for s in log.skipped if s.startswith("truncated final")}
    assert set(ours) == set(theirs) and not [s for s in log.skipped if not s.startswith("truncated final")]
    for name, parts in ours.items():
        offsets = np.concatenate([p.offsets for p in parts])
        order = np.argsort(offsets, kind="stable")
        assert len(offsets) == len(theirs[name]), name
        counted = reader.counts[reader.name_to_id[name]]
        assert counted - len(offsets) == (1 if name in tails else 0), name
        for column, char in zip(parts[0].format.columns, parts[0].format.format, strict=True):
            values = np.concatenate([p.values[column] for p in parts])[order]
            expected = [getattr(m, column) for m in theirs[name]]
            if char in "nNZ":
                assert list(values) == expected, f"{name}.{column}"
            elif char == "a":
                assert [list(v) for v in values] == [list(v) for v in expected], f"{name}.{column}"
            else:
                np.testing.assert_array_equal(values.astype(np.float64), np.asarray(expected, np.float64),
                                              err_msg=f"{name}.{column}")  # fmt: skip


def test_a_corrupt_type_byte_costs_one_record_where_dfreader_decodes_a_false_one(real_bin, tmp_path):
    """Why the project keeps its own parser (measured 2026-12, 2-core CPU, the shipped 64 KiB log: 9 ms against
    DFReader's 59 ms for every record): a record whose length the next header does not confirm is dropped and
    reported. One flipped type byte turns an ATT record into an IMU (a longer record) here: DFReader decodes
    that IMU from the ATT's bytes and the next record's, and loses the next record; we lose the ATT only."""
    data = bytearray(real_bin.read_bytes())
    clean = parse_dataflash(bytes(data))
    start = int(clean.messages["ATT"].offsets[10])
    data[start + 2] = clean.formats["IMU"].type_id
    damaged = tmp_path / "flipped.bin"
    damaged.write_bytes(bytes(data))
    ours = parse_dataflash(bytes(data))
    assert len(ours.messages["IMU"]) == len(clean.messages["IMU"]) == 45
    assert len(ours.messages["ATT"]) == 23 and ours.skipped[0].startswith(f"bytes {start}..")
    theirs = dfreader_messages(damaged, ("IMU",))["IMU"]
    assert len(theirs) == 46  # one IMU that the autopilot never logged


def test_real_bin_units_are_si(real_bin):
    log = read_dataflash(real_bin)
    att, bat, imu, rcou = log["ATT"], log["BAT"], log["IMU"], log["RCOU"]
    raw = parse_dataflash(real_bin.read_bytes(), ["ATT"]).messages["ATT"].values
    np.testing.assert_allclose(att.fields["Roll"], np.radians(raw["Roll"]), rtol=1e-15)
    for angle in ("Roll", "Pitch", "Yaw"):
        assert att.units[angle] == "rad" and att.logged_units[angle].startswith("deg")
    assert np.all(np.abs(att.fields["Roll"]) <= math.pi) and np.all(np.abs(att.fields["Pitch"]) <= math.pi / 2)
    assert np.all((att.fields["Yaw"] >= 0.0) & (att.fields["Yaw"] < 2.0 * math.pi))  # heading, 0..360 deg
    assert bat.units["Volt"] == "V" and np.all((bat.fields["Volt"] > 3.0) & (bat.fields["Volt"] < 26.0))
    assert bat.units["Curr"] == "A" and bat.units["CurrTot"] == "C"  # mAh logged, coulomb out
    assert imu.units["GyrX"] == "rad/s" and imu.units["AccZ"] == "m/s^2"
    accel = np.linalg.norm([imu.fields[f"Acc{a}"] for a in "XYZ"], axis=0)
    assert np.all(np.abs(accel - 9.81) < 3.0)  # a plane on the ground or in gentle flight
    assert rcou.units["C1"] == "us" and np.all((rcou.fields["C1"] >= 800) & (rcou.fields["C1"] <= 2200))
    assert "C1" in rcou.hold and "Roll" not in att.hold
    assert np.all(np.diff(att.time) > 0) and 80.0 < att.time[0] < 90.0  # TimeUS since boot, in s


def test_align_real_log_common_clock_and_sources(real_bin):
    log = read_log(real_bin)
    table = align(log, ["ATT.Roll", "IMU.AccZ", "BAT.Volt", "RCOU.C3"], rate_hz=50.0)
    assert np.all(np.diff(table.time) > 0)
    np.testing.assert_allclose(np.diff(table.time), 0.02, atol=1e-9)
    assert table.time[0] == min(log[m].time[0] for m in ("ATT", "IMU", "BAT", "RCOU"))
    assert {n: (c.source, c.unit) for n, c in table.meta.items()} == {
        "ATT.Roll": ("ATT.Roll", "rad"),
        "IMU.AccZ": ("IMU.AccZ", "m/s^2"),
        "BAT.Volt": ("BAT.Volt", "V"),
        "RCOU.C3": ("RCOU.C3", "us"),
    }
    volt, bat = table["BAT.Volt"], log["BAT"]
    outside = (table.time < bat.time[0]) | (table.time > bat.time[-1])
    assert outside.any() and np.all(np.isnan(volt[outside])) and np.all(np.isfinite(volt[~outside]))
    on_att = align(log, {"roll": "ATT.Roll"}, reference="ATT")
    np.testing.assert_array_equal(on_att.time, log["ATT"].time)
    np.testing.assert_array_equal(on_att["roll"], log["ATT"].fields["Roll"])  # exact at the samples


# --- damaged copies ------------------------------------------------------------------------------------------


GARBAGE = bytes(range(1, 0xA0))[:37]  # holds no 0xA3 0x95 header


def test_garbage_between_records_is_skipped_and_reported(real_bin):
    data = real_bin.read_bytes()
    clean = parse_dataflash(data)
    cut = int(clean.messages["ATT"].offsets[10])
    previous = max((int(o), name) for name, raw in clean.messages.items() for o in raw.offsets if o < cut)
    damaged = parse_dataflash(data[:cut] + GARBAGE + data[cut:])
    # No checksum: the record before the garbage is unconfirmed (its end might be the damage) and is dropped too.
    assert {n: len(r) for n, r in damaged.messages.items()} == {
        n: len(r) - (n == previous[1]) for n, r in clean.messages.items()
    }
    for name in COMPARED:
        np.testing.assert_array_equal(damaged.messages[name].values["TimeUS"], clean.messages[name].values["TimeUS"])
    assert damaged.skipped[0] == (
        f"bytes {previous[0]}..{cut + 36} ({cut + 37 - previous[0]} bytes): skipped ({previous[1]} record at byte "
        f"{previous[0]} not followed by a header, so its end may be corrupt); resynchronised at the next header"
    )


def test_garbage_inside_a_record_drops_only_that_record(real_bin, tmp_path):
    data = real_bin.read_bytes()
    start = int(record_offsets(data, "ATT")[10])
    damaged = tmp_path / "inside.bin"
    damaged.write_bytes(data[: start + 9] + GARBAGE + data[start + 9 :])
    log, clean = read_dataflash(damaged), read_dataflash(real_bin)
    assert len(log["ATT"]) == len(clean["ATT"]) - 1
    np.testing.assert_array_equal(log["ATT"].fields["Roll"], np.delete(clean["ATT"].fields["Roll"], 10))
    for name in ("IMU", "RCOU", "BAT"):
        np.testing.assert_array_equal(log[name].fields["TimeUS"], clean[name].fields["TimeUS"])
    assert any(f"ATT record at byte {start} not followed by a header" in s for s in log.skipped)


def test_overwritten_header_loses_that_record_and_the_unconfirmed_one_before(real_bin):
    data = bytearray(real_bin.read_bytes())
    clean = parse_dataflash(bytes(data))
    start = int(clean.messages["BAT"].offsets[3])
    previous = max(int(o) for raw in clean.messages.values() for o in raw.offsets if o < start)
    data[start] = 0x00
    damaged = parse_dataflash(bytes(data))
    assert len(damaged.messages["BAT"]) == REAL_COUNTS["BAT"] - 1
    # Without a checksum, a record counts only if the next header confirms its length: the one before is dropped too.
    assert damaged.record_count == clean.record_count - 2
    assert (
        damaged.skipped[0].startswith(f"bytes {previous}..{start + 32} ")
        and "not followed by a header" in damaged.skipped[0]
    )


def test_truncated_file_reads_every_whole_record(real_bin, tmp_path):
    data = real_bin.read_bytes()
    offsets = record_offsets(data, "IMU")
    cut = int(offsets[20]) + 17
    damaged = tmp_path / "truncated.bin"
    damaged.write_bytes(data[:cut])
    log = read_dataflash(damaged)
    assert len(log["IMU"]) == 20
    assert log.skipped == [f"truncated final record IMU at byte {offsets[20]} (17 of 53 bytes)"]
    clean = parse_dataflash(data).messages
    for name, raw in parse_dataflash(data[:cut]).messages.items():
        expected = int(np.sum(clean[name].offsets + clean[name].format.length <= cut))
        assert len(raw) == expected, name


@pytest.mark.parametrize(
    "content, suffix",
    [(b"", ".bin"), (b"this is not a log\n" * 50, ".bin"), (b"", ".tlog"), (bytes(range(256)) * 8, ".tlog")],
)
def test_empty_or_foreign_file_raises_naming_it(tmp_path, content, suffix):
    path = tmp_path / f"flight{suffix}"
    path.write_bytes(content)
    with pytest.raises(LogError, match=re.escape(str(path))):
        read_log(path)


def test_unsupported_extension_names_the_fix(tmp_path):
    path = tmp_path / "flight.ulg"
    path.write_bytes(b"\x00")
    with pytest.raises(LogError, match=r"flight\.ulg.*\.bin.*\.tlog.*\.csv"):
        read_log(path)
    with pytest.raises(LogError, match="cannot read"):
        read_log(tmp_path / "missing.bin")


# --- the writer ---------------------------------------------------------------------------------------------


def test_writer_round_trip_bit_identical_with_dfreader(tmp_path):
    rng = np.random.default_rng(7)
    n = 50
    values = {
        "TimeUS": np.arange(n, dtype=np.uint64) * 2500 + 10**6,
        "F": rng.normal(size=n).astype(np.float32),
        "D": rng.normal(size=n),
        "Cd": np.round(rng.uniform(-300, 300, n), 2),
        "Lat": np.round(rng.uniform(-90, 90, n), 7),
        "E": np.round(rng.uniform(0, 1e6, n), 2),
        "Pwm": rng.integers(1000, 2001, n),
        "Cnt": rng.integers(-(2**31), 2**31, n),
        "Md": rng.integers(0, 100, n),
        "Nm": [f"m{i}" for i in range(n)],
    }
    path = tmp_path / "round.bin"
    with DataFlashWriter(path) as writer:
        writer.define(
            "TEST",
            "QfdcLEHiMN",
            list(values),
            ["s", "rad", "m", "deg", "deg", "m", "us", "", "", ""],
            [1e-6] + [None] * 9,
        )
        writer.write_many("TEST", values)
        writer.define("MORE", "QbhIqgnZaCe", "TimeUS,B,H,U,Q,G,N4,Z,A,Cu,Ei")
        more = (7, -128, -32768, 2**32 - 1, -(2**62), 0.5, "ab", "text", list(range(-16, 16)), 655.35, -2147483.48)
        writer.write("MORE", more)
        writer.define("ONE", "Qf", "TimeUS,X")
        writer.write("ONE", (5, 0.25))
        writer.write("ONE", TimeUS=6, X=-0.5)
    assert not list(tmp_path.glob("*.tmp"))
    ours = parse_dataflash(path.read_bytes())
    assert ours.skipped == []
    theirs = dfreader_messages(path, ("TEST", "ONE"))
    assert len(theirs["TEST"]) == n and [m.X for m in theirs["ONE"]] == [0.25, -0.5]
    for column, expected in values.items():
        got = ours.messages["TEST"].values[column]
        if column == "F":
            assert got.dtype == np.float32 and np.array_equal(got.view(np.uint32), expected.view(np.uint32))
        else:
            np.testing.assert_array_equal(got, expected, err_msg=column)
        np.testing.assert_array_equal([getattr(m, column) for m in theirs["TEST"]], got, err_msg=column)
    (theirs_more,) = dfreader_messages(path, ("MORE",))["MORE"]
    ours_more = ours.messages["MORE"]
    for column, expected in zip(ours_more.format.columns, more, strict=True):
        got = ours_more.values[column][0]
        assert np.array_equal(got, expected) and np.array_equal(got, getattr(theirs_more, column)), column
    assert ours.formats["TEST"].units == ("s", "rad", "m", "deg", "deg", "m", "us", "", "", "")
    reader = DFReader.DFReader_binary(str(path))
    assert reader.formats[reader.name_to_id["TEST"]].units[1:3] == ["rad", "m"]


def test_writer_refuses_what_it_cannot_store_exactly(tmp_path):
    path = tmp_path / "refused.bin"
    with DataFlashWriter(path) as writer:
        writer.define("ATT", "Qc", "TimeUS,Roll")
        with pytest.raises(DataFlashError, match=r"ATT\.Roll.*not exactly storable.*'f' or 'd'"):
            writer.write("ATT", (1, 12.345))
        with pytest.raises(DataFlashError, match=r"ATT\.TimeUS.*outside"):
            writer.write("ATT", (-1, 1.0))
        with pytest.raises(DataFlashError, match="not defined"):
            writer.write("XYZ", (1,))
        with pytest.raises(DataFlashError, match="1-4 printable"):
            writer.define("TOOLONG", "Q", "TimeUS")
        with pytest.raises(DataFlashError, match="unknown DataFlash format"):
            writer.define("BAD", "Qx", "TimeUS,X")
    with pytest.raises(RuntimeError), DataFlashWriter(tmp_path / "aborted.bin") as writer:
        writer.define("ONE", "Qf", "TimeUS,X")
        raise RuntimeError("simulation crashed")
    assert not (tmp_path / "aborted.bin").exists() and not list(tmp_path.glob("*.tmp"))


def test_units_and_instances_from_the_logs_own_fmtu(tmp_path):
    path = tmp_path / "units.bin"
    with DataFlashWriter(path) as writer:
        writer.define(
            "IMU",
            "QBhcf",
            "TimeUS,I,Spd,Ang,Cur",
            ["s", "instance", "m/s", "deg", "mA"],
            [1e-6, None, 0.01, 0.01, None],
        )
        writer.write_many(
            "IMU", {"TimeUS": [10, 10, 20, 20], "I": [0, 1, 0, 1], "Spd": [100, 200, 300, 400], "Ang": [90.0] * 4,
                    "Cur": [1500.0] * 4},
        )  # fmt: skip
    log = read_dataflash(path)
    assert sorted(log) == ["FMT", "FMTU", "IMU[0]", "IMU[1]", "MULT", "UNIT"]
    imu = log["IMU[1]"]
    np.testing.assert_array_equal(imu.time, [10e-6, 20e-6])
    np.testing.assert_allclose(imu.fields["Spd"], [2.0, 4.0])  # centi-m/s by MULT, applied
    assert imu.logged_units["Spd"] == "0.01 m/s" and imu.units["Spd"] == "m/s"
    np.testing.assert_allclose(imu.fields["Ang"], math.pi / 2)  # 'c' scales itself; MULT is not applied twice
    assert imu.units["Cur"] == "A" and imu.fields["Cur"][0] == pytest.approx(1.5)
    assert imu.sources["Spd"] == "IMU[1].Spd" and "I" in imu.hold
    with pytest.raises(LogError, match="none of the messages"):
        read_dataflash(path, ["ATT"])


def flight(tmp_path):
    """A simulated 3 s flight: attitude from 1 to 2 s, battery 0..3 s with a dropout at 1.2..2.0 s."""
    time = np.arange(0, 301) * 0.01
    roll = np.where((time >= 1.0) & (time <= 2.0), np.sin(time), np.nan)
    volt = np.where((time > 1.2) & (time < 2.0), np.nan, 12.6 - 0.1 * time)
    pwm = np.floor(1500 + 400 * np.sin(3 * time))
    columns = {"ATT.Roll": roll, "BAT.Volt": volt, "DBEE.WhlL": 5 * time, "DBEE.Pwm": pwm}
    units = {"ATT.Roll": "rad", "BAT.Volt": "V", "DBEE.WhlL": "rad/s", "DBEE.Pwm": "us"}
    path = tmp_path / "flight.bin"
    write_flight(path, columns, time=time, units=units)
    return path, time, columns


def test_write_flight_round_trip(tmp_path):
    path, time, columns = flight(tmp_path)
    log = read_dataflash(path)
    att = log["ATT"]
    assert log.skipped == [] and att.units["Roll"] == "rad" and log["DBEE"].units["WhlL"] == "rad/s"
    measured = np.isfinite(columns["ATT.Roll"])
    np.testing.assert_array_equal(att.fields["Roll"], columns["ATT.Roll"][measured].astype(np.float32))
    np.testing.assert_array_equal(att.fields["TimeUS"], np.round(time[measured] * 1e6) / 1e6)
    assert len(log["BAT"]) == np.isfinite(columns["BAT.Volt"]).sum()  # NaN rows are not written
    reader = DFReader.DFReader_binary(str(path))
    assert [m.Roll for m in iter(lambda: reader.recv_match(type="ATT"), None)] == att.fields["Roll"].tolist()


def test_align_never_extrapolates_or_bridges_gaps(tmp_path):
    path, _, _ = flight(tmp_path)
    log = read_dataflash(path)
    table = align(log, ["ATT.Roll", "BAT.Volt", "DBEE.Pwm", "DBEE.WhlL"], rate_hz=40.0)
    t, roll, volt = table.time, table["ATT.Roll"], table["BAT.Volt"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(3.0)
    inside = (t >= 1.0 - 1e-9) & (t <= 2.0 + 1e-9)
    assert np.all(np.isnan(roll[~inside])) and np.all(np.isfinite(roll[inside]))
    np.testing.assert_allclose(roll[inside], np.sin(t[inside]), atol=2e-5)
    gap = (t > 1.2 + 1e-9) & (t < 2.0 - 1e-9)
    assert np.all(np.isnan(volt[gap])) and np.all(np.isfinite(volt[~gap]))
    assert table.meta["BAT.Volt"].max_gap == pytest.approx(0.03)
    # Pulse widths are held, not interpolated: every value is one the log holds.
    assert table.meta["DBEE.Pwm"].hold and set(table["DBEE.Pwm"]) <= set(log["DBEE"].fields["Pwm"])
    half = align(log, ["DBEE.WhlL"], rate_hz=200.0)
    np.testing.assert_allclose(half["DBEE.WhlL"], 5 * half.time, atol=1e-5)  # linear between samples
    strict = align(log, ["BAT.Volt"], rate_hz=40.0, max_gap=0.0)  # only the sample instants themselves
    assert np.isfinite(strict["BAT.Volt"]).sum() < np.isfinite(volt).sum()
    with pytest.raises(LogError, match="exactly one of"):
        align(log, ["ATT.Roll"])
    with pytest.raises(LogError, match="no message 'XYZ'"):
        align(log, ["XYZ.Roll"], rate_hz=1.0)


# --- MAVLink telemetry --------------------------------------------------------------------------------------


def write_tlog(path, start_us: int = 1_700_000_000_000_000) -> list[bytes]:
    """A .tlog as ground stations write it: 8-byte big-endian µs timestamp, then the packed MAVLink frame."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    records = []
    for k in range(20):
        messages = [
            mavlink.MAVLink_attitude_message(1000 + 20 * k, 0.1 * k, -0.2, 3.0, 0.5, 0.0, -0.5),
            mavlink.MAVLink_scaled_imu_message(1000 + 20 * k, 0, 0, -1000, 1000, -500, 0, 0, 0, 0, 2500),
            mavlink.MAVLink_servo_output_raw_message(1000 + 20 * k, 0, 1100 + k, 1900, *([1500] * 6)),
            mavlink.MAVLink_local_position_ned_message(1000 + 20 * k, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3),
            mavlink.MAVLink_wheel_distance_message(1000 + 20 * k, 2, [0.5 * k, 0.25 * k] + [0.0] * 14),
        ]
        if k % 5 == 0:
            messages.append(mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12345, -1, 80, 0, 0, 0, 0, 0, 0))
            voltages = [4100, 4050, 4000] + [65535] * 7
            messages.append(mavlink.MAVLink_battery_status_message(0, 0, 0, 2500, voltages, 1234, 500, 36, 80))
        for i, message in enumerate(messages):
            records.append(struct.pack(">Q", start_us + 20_000 * k + i) + message.pack(mav))
    path.write_bytes(b"".join(records))
    return records


def test_tlog_units_and_clock(tmp_path):
    path = tmp_path / "flight.tlog"
    write_tlog(path)
    log = read_log(path)
    assert log.skipped == []
    att, imu, servo = log["ATTITUDE"], log["SCALED_IMU"], log["SERVO_OUTPUT_RAW"]
    assert len(att) == 20 and att.units["roll"] == "rad" and att.units["rollspeed"] == "rad/s"
    np.testing.assert_allclose(att.time - att.time[0], 0.02 * np.arange(20), atol=1e-6)
    assert att.time[0] == pytest.approx(1_700_000_000.0)  # receive clock: Unix s
    np.testing.assert_allclose(imu.fields["zacc"], -9.80665)  # mG -> m/s^2
    np.testing.assert_allclose(imu.fields["xgyro"], 1.0)  # mrad/s -> rad/s
    np.testing.assert_allclose(imu.fields["temperature"], 25.0)  # cdegC -> degC
    assert servo.units["servo1_raw"] == "us" and servo.fields["servo1_raw"][3] == 1103 and "servo1_raw" in servo.hold
    assert servo.units["time_usec"] == "s" and log["LOCAL_POSITION_NED"].units["vz"] == "m/s"
    sys_status, battery = log["SYS_STATUS"], log["BATTERY_STATUS"]
    assert (
        sys_status.fields["voltage_battery"][0] == pytest.approx(12.345) and sys_status.units["voltage_battery"] == "V"
    )
    assert np.isnan(sys_status.fields["current_battery"][0])  # -1: not measured
    assert battery.fields["current_battery"][0] == pytest.approx(12.34) and battery.units["current_battery"] == "A"
    assert battery.fields["voltages_0"][0] == pytest.approx(4.1) and np.isnan(battery.fields["voltages_3"][0])
    assert battery.fields["energy_consumed"][0] == pytest.approx(3600.0) and battery.units["energy_consumed"] == "J"
    wheel = log["WHEEL_DISTANCE"]
    assert (
        wheel.units["distance_1"] == "m"
        and wheel.fields["distance_1"][4] == 1.0
        and np.isnan(wheel.fields["distance_2"]).all()
    )
    assert wheel.sources["distance_1"] == "WHEEL_DISTANCE.distance[1]"
    boot = read_tlog(path, ["ATTITUDE", "SYS_STATUS"], clock="boot")
    np.testing.assert_allclose(boot["ATTITUDE"].time, 1.0 + 0.02 * np.arange(20))
    assert "SYS_STATUS" not in boot and any("SYS_STATUS" in s for s in boot.skipped)
    with pytest.raises(LogError, match=r"none of the messages \['GPS_RAW_INT'\].*ATTITUDE"):
        read_tlog(path, ["GPS_RAW_INT"])
    table = align(log, {"roll": "ATTITUDE.roll", "volt": "SYS_STATUS.voltage_battery"}, reference="ATTITUDE")
    assert table.meta["roll"].source == "ATTITUDE.roll" and np.all(np.diff(table.time) > 0)


def test_tlog_corrupt_and_truncated(tmp_path):
    clean = tmp_path / "clean.tlog"
    records = write_tlog(clean)
    data = b"".join(records)
    cut = sum(len(r) for r in records[:30])
    damaged = bytearray(data[:cut] + GARBAGE + data[cut:])
    middle = cut + len(GARBAGE) + sum(len(r) for r in records[30:40]) + 20
    damaged[middle] ^= 0xFF  # a flipped payload byte: its CRC fails
    partial = len(records[-1]) // 2
    path = tmp_path / "damaged.tlog"
    path.write_bytes(bytes(damaged[:-partial]))
    log = read_tlog(path)
    total = sum(len(s) for s in log.values())
    assert total == len(records) - 2  # the flipped frame and the cut-off last one
    assert log.skipped[0].startswith(f"bytes {cut}..{cut + 36} (37 bytes): skipped")
    assert any("bad frame" in s for s in log.skipped)
    assert log.skipped[-1].startswith(f"truncated final record at byte {len(data) + len(GARBAGE) - len(records[-1])}")


# --- bench CSV ----------------------------------------------------------------------------------------------


def test_bench_csv_table_in_si(bench_dir):
    path = bench_dir / "c4_11.csv"
    table = read_bench_csv_table(path)
    run = read_bench_csv(path)
    assert len(table) == len(run.pwm) and np.all(np.diff(table.time) > 0) and table.time[0] == 0.0
    assert table.meta["BENCH.thrust"].unit == "N" and table.meta["BENCH.pwm"].unit == "us"
    assert table.meta["BENCH.thrust"].source == "csv column 'Thrust (gf)'"
    np.testing.assert_array_equal(table["BENCH.pwm"], run.pwm)
    np.testing.assert_allclose(table["BENCH.thrust"], run.thrust)
    assert table["BENCH.thrust"][-2] == pytest.approx(467.1239168210534 * GRAM_FORCE)
    assert table.meta["BENCH.electrical_speed"].unit == "rad/s"
    assert read_log(path)["BENCH"].units["voltage"] == "V"
