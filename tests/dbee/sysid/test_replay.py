"""Replay + identification on simulated flight logs with one undeclared effect each (issue 7 §2, §5).

One truth simulation (3 cases x 4 flights x 1.6 s, CPU-fast physics_dt 5e-3 s for truth and replay alike)
and one replayer are shared at module scope; each case's .tlog is analysed blind.
"""

from __future__ import annotations

import numpy as np
import pytest

from dbee.sysid.replay import ReplayConfig, Replayer, ReplayError, analyse_flight, label_regimes, read_flight
from dbee.sysid.truth import CASES, TruthConfig, make_logs

DT = 5.0e-3  # [s] CPU-fast physics step, the same for the truth and the replay


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    return make_logs(tmp_path_factory.mktemp("truth"), config=TruthConfig(flights=4, duration_s=1.6, physics_dt=DT))


@pytest.fixture(scope="module")
def replayer():
    return Replayer(ReplayConfig(physics_dt=DT, world_count=64, bootstrap=60, segment_s=0.8))


@pytest.fixture(scope="module")
def analyses(logs, replayer):
    return {name: analyse_flight(read_flight(files["tlog"]), replayer) for name, files in logs.items()}


def _effects(analysis):
    return {(e["output"], e["name"]): e for e in analysis.summary()["effects"]}


def test_tlog_and_bin_read_the_same_flight(logs):
    a, b = read_flight(logs["supply_voltage"]["tlog"]), read_flight(logs["supply_voltage"]["bin"])
    assert len(a) == len(b) == 4 * 80
    assert np.array_equal(a.command, b.command)  # integer µs outputs, exact in both formats
    assert np.abs(a.position - b.position).max() < 1e-6
    assert np.nanmax(np.abs(a.power - b.power)) < 0.2  # tlog quantises V to mV and I to 10 mA
    assert np.sum(np.isfinite(a.power)) == np.sum(np.isfinite(b.power)) == 4 * 16  # 10 Hz battery, none invented


def test_null_log_yields_nothing(analyses):
    summary = analyses["null"].summary()
    assert summary["effects"] == []
    assert summary["unexplained"] == []


def test_supply_voltage_named_and_recovered(analyses):
    found = _effects(analyses["supply_voltage"])
    assert set(found) == {("thrust", "supply_voltage"), ("power", "supply_voltage")}
    power = found[("power", "supply_voltage")]
    lo, hi = power["intervals"]["exponent"]
    assert lo <= CASES["supply_voltage"].power_exponent <= hi
    thrust = found[("thrust", "supply_voltage")]
    assert thrust["parameters"]["exponent"] == pytest.approx(CASES["supply_voltage"].thrust_exponent, rel=0.05)
    for e in found.values():
        assert e["error_after"] < 0.5 * e["error_before"]  # held-out one-step error
    multi = analyses["supply_voltage"].multi_step["height_rmse"]
    assert multi["after"] < multi["before"]


def test_command_delay_named_and_recovered(analyses):
    found = _effects(analyses["command_delay"])
    assert list(found) == [("thrust", "command_delay")]
    e = found[("thrust", "command_delay")]
    lo, hi = e["intervals"]["delay"]
    assert lo <= 0.02 <= hi  # truth: outputs one 20 ms control period late
    assert e["error_after"] < 0.8 * e["error_before"]


def test_regimes_are_labelled(analyses, replayer):
    counts = analyses["null"].regime_counts
    assert counts["ground"] > 0 and counts["climbing"] > 0 and counts["airborne"] > 0
    z = np.array([replayer.rest_height, replayer.rest_height + 0.2, replayer.rest_height + 0.2])
    vz = np.array([0.0, 0.5, 0.0])
    fake = type(
        "F", (), {"position": np.c_[np.zeros(3), np.zeros(3), z], "velocity": np.c_[np.zeros(3), np.zeros(3), vz]}
    )
    assert list(label_regimes(fake, replayer.rest_height)) == ["ground", "climbing", "airborne"]


def test_truncated_and_corrupt_logs(logs, tmp_path):
    data = logs["null"]["tlog"].read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 7])  # ends mid-packet
    flight = read_flight(cut)
    assert 0 < len(flight) < 4 * 80
    bad = bytearray(data)
    bad[len(bad) // 3 : len(bad) // 3 + 400] = b"\xff" * 400  # a corrupt stretch
    broken = tmp_path / "broken.tlog"
    broken.write_bytes(bytes(bad))
    flight = read_flight(broken)
    assert 0 < len(flight) < 4 * 80 and flight.skipped  # partial read, the drop reported
    empty = tmp_path / "junk.bin"
    empty.write_bytes(b"not a log" * 10)
    with pytest.raises((ReplayError, ValueError)):
        read_flight(empty)
