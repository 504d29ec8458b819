"""Per-cycle records of the runtime: one CSV row and DEBUG_FLOAT_ARRAY packets in the .tlog per cycle.

The .tlog holds every MAVLink packet the runtime sent and received; each cycle adds (written to the log
only, never sent) DEBUG_FLOAT_ARRAY ``name="dbee_obs"`` with the observation (58 floats fit the scan6x6
layout exactly; the paper23 layout pads with NaN) and ``name="dbee_cyc"`` with the cycle record:
``[cycle, t_s, period_ms, latency_ms, telemetry_age_ms, failsafe_code, armed, sent, action(6),
command(6), rc_pwm(6)]``. The CSV carries the same fields by name, plus the failsafe reason as text.

The records come from their own MAVLink source, system 255 component MAV_COMP_ID_LOG (155), with their own
sequence number counting up: a tool that checks the log's packet sequence per source (pymavlink's mavloss,
MAVExplorer) sees the runtime's sent packets (255/191) and these as two gapless streams.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbee.deploy.ardupilot import GCS_SYSID
from dbee.deploy.channels import COMMAND_NAMES
from dbee.deploy.link import TlogWriter, mavlink
from dbee.observation import ObservationLayout

FAILSAFE_CODES = {"": 0, "no_telemetry": 1, "stale_telemetry": 2, "link_lost": 3, "non_finite_action": 4,
                  "action_out_of_range": 5, "observation_error": 6, "policy_error": 7, "disarmed": 8}  # fmt: skip
OBS_ARRAY_ID, CYCLE_ARRAY_ID = 1, 2
DEBUG_ARRAY_SIZE = 58


@dataclass
class CycleRecord:
    cycle: int
    t_us: int  # [µs] cycle start on the runtime clock
    period_us: int  # [µs] since the previous cycle's start
    latency_us: int  # [µs] wall time from cycle start to command sent (the runtime's own work)
    telemetry_age_us: int  # [µs] the oldest required input (-1: never received)
    failsafe: str  # "" when the controller's command went out
    armed: bool
    sent: bool
    observation: np.ndarray  # (layout.size,) NaN where it could not be built
    action: np.ndarray  # (6,) the controller's raw output (NaN when not run)
    command: np.ndarray  # (6,) simulator command the RC values encode
    pwm: np.ndarray  # (6,) RC values [µs]


def _term_columns(layout: ObservationLayout) -> list[str]:
    cols = []
    for term in layout.terms:
        cols += [f"obs_{term.name}_{i}" for i in range(term.size)] if term.size > 1 else [f"obs_{term.name}"]
    return cols


class CycleLog:
    """CSV (``<path>.part`` until :meth:`close`) and optional tlog records of every cycle."""

    def __init__(self, csv_path: str | Path, layout: ObservationLayout, tlog: TlogWriter | None = None):
        self.path = Path(csv_path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._part = self.path.with_name(self.path.name + ".part")
        self._file = self._part.open("w", newline="")
        self._csv = csv.writer(self._file)
        self.layout = layout
        self.tlog = tlog
        self._csv.writerow(
            ["cycle", "t_s", "period_ms", "latency_ms", "telemetry_age_ms", "failsafe", "armed", "sent"]
            + _term_columns(layout)
            + [f"action_{i}" for i in range(6)]
            + [f"command_{n}" for n in COMMAND_NAMES]
            + [f"pwm_{n}" for n in COMMAND_NAMES]
        )
        # not the runtime link's 255/191: sharing its source, records with their own numbers read as lost packets
        self._mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=mavlink.MAV_COMP_ID_LOG)

    def write(self, r: CycleRecord) -> None:
        self._csv.writerow(
            [r.cycle, f"{r.t_us * 1e-6:.6f}", f"{r.period_us * 1e-3:.3f}", f"{r.latency_us * 1e-3:.3f}",
             f"{r.telemetry_age_us * 1e-3:.3f}", r.failsafe, int(r.armed), int(r.sent)]
            + [f"{v:.7g}" for v in r.observation]
            + [f"{v:.7g}" for v in r.action]
            + [f"{v:.7g}" for v in r.command]
            + [int(v) for v in r.pwm]
        )  # fmt: skip
        if self.tlog is not None:
            stamp = int(r.t_us)
            obs = np.full(DEBUG_ARRAY_SIZE, np.nan, np.float32)
            obs[: min(len(r.observation), DEBUG_ARRAY_SIZE)] = r.observation[:DEBUG_ARRAY_SIZE]
            cyc = np.full(DEBUG_ARRAY_SIZE, np.nan, np.float32)
            head = [r.cycle, r.t_us * 1e-6, r.period_us * 1e-3, r.latency_us * 1e-3, r.telemetry_age_us * 1e-3,
                    FAILSAFE_CODES.get(r.failsafe, -1), float(r.armed), float(r.sent)]  # fmt: skip
            values = np.concatenate([head, r.action, r.command, r.pwm]).astype(np.float32)
            cyc[: len(values)] = values
            for name, array_id, data in (("dbee_obs", OBS_ARRAY_ID, obs), ("dbee_cyc", CYCLE_ARRAY_ID, cyc)):
                msg = mavlink.MAVLink_debug_float_array_message(stamp, name.encode(), array_id, data.tolist())
                self.tlog.write(msg.pack(self._mav))
                self._mav.seq = (self._mav.seq + 1) % 256  # pack() stamps the sequence; only send() advances it

    def close(self) -> Path:
        if self._file is not None:
            self._file.close()
            self._file = None
            os.replace(self._part, self.path)
        return self.path


def jitter_stats(periods_us: np.ndarray, latencies_us: np.ndarray, period_us: int) -> dict:
    """Loop timing in ms: |period - nominal| p50/p99/max, period mean, latency p50/p99/max, overruns
    (cycles whose period exceeded 1.5 nominal periods)."""
    periods = np.asarray(periods_us, dtype=np.float64) * 1e-3
    latencies = np.asarray(latencies_us, dtype=np.float64) * 1e-3
    if len(periods) == 0:
        return {"cycles": int(len(latencies))}
    error = np.abs(periods - period_us * 1e-3)
    return {
        "cycles": int(len(latencies)),
        "period_ms_mean": float(periods.mean()),
        "jitter_ms_p50": float(np.percentile(error, 50)),
        "jitter_ms_p99": float(np.percentile(error, 99)),
        "jitter_ms_max": float(error.max()),
        "latency_ms_p50": float(np.percentile(latencies, 50)),
        "latency_ms_p99": float(np.percentile(latencies, 99)),
        "latency_ms_max": float(latencies.max()),
        "overruns": int((periods > 1.5 * period_us * 1e-3).sum()),
    }
