"""Runtime failsafes in lock-step against the simulated vehicle on a test stand, over UDP loopback:
nothing spins before arming; a telemetry cut, a NaN or out-of-range action, a lost link each put the
outputs to neutral in the cycle that detects it; a dry run sends nothing; garbage, duplicated and
reordered packets on the wire are counted and ignored."""

from __future__ import annotations

import numpy as np
import pytest

from dbee.deploy.contract import PolicyContract
from dbee.deploy.hil import TrialConfig, build_pair, lockstep
from dbee.deploy.runtime import RuntimeConfig
from dbee.deploy.vehicle_backend import StaticBackend

NEUTRAL = [1000, 1000, 1500, 1500, 1500, 1500]
ACTION = np.array([0.02, 0.03, 0.2, -0.1, 0.5, 0.4], np.float32)  # -> [1500, 1400, 1510, 1515, 1600, 1450] µs


class Scripted:
    """A controller returning ``ACTION``, or what ``override(cycle)`` says for a given call."""

    name = "scripted"

    def __init__(self, layout, override=None):
        self.layout, self.override, self.calls = layout, override or {}, 0

    def __call__(self, observation):
        assert np.isfinite(observation).all() and observation.shape == (self.layout.size,)
        out = self.override.get(self.calls, ACTION)
        self.calls += 1
        return np.asarray(out, np.float32)

    def reset(self):
        pass


@pytest.fixture(scope="module")
def contract():
    return PolicyContract.for_asset()


def _pair(contract, tmp_path, override=None, **runtime):
    cfg = TrialConfig(runtime=RuntimeConfig(**{"arm": True, **runtime}))
    controller = Scripted(contract.layout, override)
    vehicle, rt, clock = build_pair(controller, contract, cfg, tmp_path, backend=StaticBackend())
    records = []
    original = rt.cycle

    def cycle():
        records.append(original())
        return records[-1]

    rt.cycle = cycle
    return vehicle, rt, clock, controller, records


def _first_active(records):
    return next(i for i, r in enumerate(records) if r.failsafe == "")


def test_nothing_spins_before_arming_then_commands_flow(contract, tmp_path):
    vehicle, rt, clock, _, records = _pair(contract, tmp_path, arm=False)
    outputs = []
    lockstep(vehicle, rt, clock, 40, on_step=lambda k: outputs.append(vehicle.outputs[:6].tolist()))
    assert {r.failsafe for r in records[3:]} == {"disarmed"}  # telemetry flows, observation builds, no arming
    assert all(o in (NEUTRAL, [0] * 6) for o in outputs)
    rt.send_arm(True)
    lockstep(vehicle, rt, clock, 60)  # the armed flag arrives with the next 1 Hz heartbeat
    start = _first_active(records)
    assert records[start].armed and records[-1].pwm.tolist() == [1500, 1400, 1510, 1515, 1600, 1450]
    assert vehicle.outputs[:6].tolist() == records[-1].pwm.tolist()
    assert np.allclose(vehicle.command(), contract.mapping.command(ACTION), atol=0.6)  # round trip within 1 µs
    summary = rt.close()
    assert summary.failsafe == "" and summary.counts.get("malformed", 0) == 0
    assert (tmp_path / "runtime.csv").is_file() and (tmp_path / "runtime.tlog").stat().st_size > 0


def test_telemetry_cut_goes_neutral_within_one_period_after_the_deadline(contract, tmp_path):
    vehicle, rt, clock, _, records = _pair(contract, tmp_path)
    lockstep(vehicle, rt, clock, 70)
    assert records[-1].failsafe == "" and records[-1].pwm.tolist() != NEUTRAL
    last_telemetry_us = clock.now_us() - rt.period_us  # the vehicle published at the last period's start
    vehicle.publishing = False  # the link from the vehicle is cut: nothing at all arrives from now on
    before = len(records)
    lockstep(vehicle, rt, clock, 10)
    cut = records[before:]
    first = next(r for r in cut if r.failsafe)
    assert first.failsafe == "stale_telemetry"
    late = first.t_us - last_telemetry_us
    assert 100_000 < late <= 100_000 + rt.period_us, f"neutral {late / 1e3:.1f} ms after the last telemetry"
    assert all(r.failsafe == "" for r in cut if r.t_us - last_telemetry_us <= 100_000)
    assert first.pwm.tolist() == NEUTRAL and all(r.pwm.tolist() == NEUTRAL for r in cut[cut.index(first) :])
    assert vehicle.outputs[:6].tolist() == NEUTRAL  # the neutral override reached the outputs
    vehicle.publishing = True  # telemetry returns; the failsafe is latched
    lockstep(vehicle, rt, clock, 10)
    assert records[-1].failsafe == "stale_telemetry" and records[-1].pwm.tolist() == NEUTRAL
    assert rt.close().failsafe == "stale_telemetry"


@pytest.mark.parametrize(
    ("bad", "reason"),
    [(np.full(6, np.nan), "non_finite_action"), (np.array([0, 0, 0, 0, 20.0, 0]), "action_out_of_range")],
)
def test_bad_action_goes_neutral_in_the_same_cycle(contract, tmp_path, bad, reason):
    vehicle, rt, clock, controller, records = _pair(contract, tmp_path)
    lockstep(vehicle, rt, clock, 70)
    controller.override = {controller.calls: bad}
    before = len(records)
    lockstep(vehicle, rt, clock, 5)
    assert records[before - 1].failsafe == "" and records[before].failsafe == reason
    assert records[before].pwm.tolist() == NEUTRAL and vehicle.outputs[:6].tolist() == NEUTRAL
    assert all(r.failsafe == reason for r in records[before:])  # latched, though the controller recovered
    assert rt.close().failsafe == reason


def test_lost_link_heartbeat(contract, tmp_path):
    vehicle, rt, clock, _, records = _pair(contract, tmp_path)
    lockstep(vehicle, rt, clock, 70)
    vehicle.heartbeats = False  # telemetry keeps flowing, the autopilot's heartbeat stops
    lockstep(vehicle, rt, clock, 160)
    lost = next(r for r in records if r.failsafe == "link_lost")
    assert lost.pwm.tolist() == NEUTRAL
    assert rt.close().failsafe == "link_lost"


def test_dry_run_sends_nothing(contract, tmp_path):
    vehicle, rt, clock, _, records = _pair(contract, tmp_path, dry_run=True)
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "WHEEL_DISTANCE"):
        vehicle.set_rate(name, 50.0)  # nobody asks for streams in a dry run: the autopilot's SRn rates apply
    lockstep(vehicle, rt, clock, 30)
    assert rt.link.sent == 0 and rt.link.suppressed > 0
    assert not [k for k in vehicle.counts if k.startswith("rx_")]
    assert records[-1].failsafe == "disarmed" and np.isfinite(records[-1].observation).all()
    rt.close()


def test_malformed_duplicated_reordered_packets_are_counted_never_fatal(contract, tmp_path):
    vehicle, rt, clock, _, records = _pair(contract, tmp_path)
    rng = np.random.default_rng(0)
    stale = vehicle.encode("ATTITUDE")  # time_boot_ms 0: older than anything after it

    def inject(k):
        if k < 5:
            return
        good = vehicle.encode("ATTITUDE").pack(vehicle.link.mav)
        vehicle.inject(good)
        vehicle.inject(good)  # a duplicate
        vehicle.inject(stale.pack(vehicle.link.mav))  # out of order
        bad = bytearray(vehicle.encode("LOCAL_POSITION_NED").pack(vehicle.link.mav))
        bad[-2] ^= 0x55  # CRC error
        vehicle.inject(bytes(bad))
        if k % 25 == 0:
            vehicle.inject(bytes(rng.integers(0, 256, 60, dtype=np.uint8)))  # line noise

    lockstep(vehicle, rt, clock, 150, on_step=inject)
    counts = rt.store.counts
    assert counts["malformed"] > 100 and counts["duplicate"] > 100 and counts["out_of_order"] > 100
    assert records[-1].failsafe == "" and rt.summary.failsafe == ""
    assert rt.close().active_cycles > 50
