"""The 50 Hz MAVLink runtime: telemetry -> observation -> controller -> RC passthrough commands.

Each cycle, on a monotonic schedule (:meth:`Runtime.run`) or driven step by step (lock-step, the HIL
driver): drain the link; check the failsafes; build the observation from the newest telemetry with the
task's kernels; run the controller; map its action to the six commands and their RC values; send one
RC_CHANNELS_OVERRIDE; log the cycle. HEARTBEAT goes out at 1 Hz.

Failsafes, each of which sends the neutral values in the same cycle that detects it (propellers
1000 µs, wheels at zero speed, tilts at 0 rad: :meth:`PassthroughMap.neutral_pwm`):

* ``no_telemetry`` / ``stale_telemetry``: a required input (ATTITUDE, LOCAL_POSITION_NED or ODOMETRY,
  WHEEL_DISTANCE) never arrived or is older than ``telemetry_timeout_s`` (100 ms). A cycle runs every
  20 ms, so neutral goes out at most one control period after the deadline;
* ``link_lost``: no autopilot HEARTBEAT for ``link_timeout_s``, or a socket/serial error;
* ``non_finite_action`` / ``action_out_of_range``: the controller returned NaN/inf, or a value beyond
  +-``action_limit`` (training clips to [-1, 1], so values up to the limit are clipped like the task
  does; far beyond it the network is not behaving like the trained one);
* ``observation_error`` / ``policy_error``: the observation could not be built or the controller raised.

Failsafes latch by default (the operator restarts the runtime). Nothing but neutral goes out until the
autopilot reports armed: ArduPilot does not gate RC passthrough by arming, so the runtime does.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbee.deploy.ardupilot import COMPANION_COMPID, GCS_SYSID, override_field, release_field
from dbee.deploy.contract import PolicyContract
from dbee.deploy.cyclelog import CycleLog, CycleRecord, jitter_stats
from dbee.deploy.link import Link, TlogWriter, mavlink
from dbee.deploy.observer import ObservationBuilder
from dbee.deploy.policy import Controller
from dbee.deploy.telemetry import TelemetryStore
from dbee.terrain import Terrain

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
# [Hz] requested with SET_MESSAGE_INTERVAL: the observation's inputs at the control rate (two samples per
# 100 ms deadline and then some), BATTERY_STATUS at 50 Hz for the energy integral of the metrics.
STREAMS_HZ = (("ATTITUDE", 50.0), ("LOCAL_POSITION_NED", 50.0), ("WHEEL_DISTANCE", 50.0), ("SYSTEM_TIME", 50.0),
              ("SCALED_IMU", 50.0), ("SERVO_OUTPUT_RAW", 50.0), ("BATTERY_STATUS", 50.0),
              ("SYS_STATUS", 10.0))  # fmt: skip


@dataclass(frozen=True)
class RuntimeConfig:
    """Settings of one deployment run; times in seconds, positions in metres (terrain-map frame)."""

    connect: str = "udpin:127.0.0.1:14550"
    dry_run: bool = False  # send nothing at all (no heartbeat, no stream requests, no commands)
    arm: bool = False  # send the arm command once telemetry flows (else the operator arms)
    disarm_at_end: bool = True  # disarm when the run ends, if this runtime armed
    goal: tuple[float, float] = (2.0, 0.0)  # [m] the goal command's target (gap8: 1 m past the step)
    map_origin_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m] terrain-map origin in the EKF's NED frame
    telemetry_timeout_s: float = 0.1  # [s] issue #6's deadline: five control periods, two 50 Hz samples lost
    link_timeout_s: float = 2.5  # [s] 2.5 missed 1 Hz autopilot heartbeats
    # [-] |action| beyond this is a failsafe; up to it, clipped to [-1, 1] as in training. A trained Gaussian-mean
    # policy saturates well past 1 (the H100-trained hybrid policy reached 4.7 in simulation); past 8 it is not sane.
    action_limit: float = 8.0
    latch_failsafe: bool = True
    heartbeat_period_s: float = 1.0
    streams_hz: tuple[tuple[str, float], ...] = STREAMS_HZ
    source_system: int = GCS_SYSID
    source_component: int = COMPANION_COMPID
    log_dir: Path | None = None  # runtime.tlog and runtime.csv go here; None: no files
    lockstep_sync_s: float = 0.05  # [s wall] lock-step: wait this long for the vehicle's SYSTEM_TIME of a cycle

    def __post_init__(self) -> None:
        for name in ("telemetry_timeout_s", "link_timeout_s", "action_limit", "heartbeat_period_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"RuntimeConfig.{name} = {getattr(self, name)}: must be positive")
        if self.heartbeat_period_s > 1.0:
            raise ValueError("RuntimeConfig.heartbeat_period_s: MAVLink needs a heartbeat at >= 1 Hz")


@dataclass
class RunSummary:
    cycles: int = 0
    active_cycles: int = 0
    failsafe: str = ""
    failsafe_cycle: int | None = None
    failsafe_t_s: float | None = None
    counts: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)


class Runtime:
    """One controller on one autopilot link. ``clock``: :class:`~dbee.deploy.link.MonotonicClock` or, in
    lock-step, the :class:`~dbee.deploy.link.ManualClock` the simulated vehicle shares."""

    def __init__(self, cfg: RuntimeConfig, controller: Controller, contract: PolicyContract, terrain: Terrain,
                 clock, lockstep: bool = False):  # fmt: skip
        if controller.layout != contract.layout:
            raise ValueError(
                f"controller layout {controller.layout.variant} != contract layout {contract.layout.variant}"
            )
        self.cfg, self.controller, self.contract, self.clock = cfg, controller, contract, clock
        self.lockstep = lockstep
        self.period_us = contract.control_period_us
        log_dir = Path(cfg.log_dir) if cfg.log_dir is not None else None
        self.tlog = TlogWriter(log_dir / "runtime.tlog", clock) if log_dir is not None else None
        self.log = CycleLog(log_dir / "runtime.csv", contract.layout, self.tlog) if log_dir is not None else None
        self.link = Link(cfg.connect, clock, cfg.source_system, cfg.source_component, self.tlog, cfg.dry_run)
        self.store = TelemetryStore(contract.geometry.wheel_radius, cfg.map_origin_ned)
        self.builder = ObservationBuilder(contract.layout, terrain, np.asarray(cfg.goal), contract.geometry,
                                          contract.sensing)  # fmt: skip
        self._warm_up()
        self.neutral = contract.channels.neutral_pwm()
        self.previous_action = np.zeros(6, np.float32)
        self.restart = True
        self.latched = ""
        self.was_active = False
        self.armed_by_us = False
        self.acks: dict[int, int] = {}
        self.summary = RunSummary()
        self._last_start_us: int | None = None
        self._last_heartbeat_us: int | None = None
        self._periods: list[int] = []
        self._latencies: list[int] = []
        self.last: CycleRecord | None = None
        self._streams_requested = False
        self._arm_sent = False
        self._arm_refusal_shown = False

    def _warm_up(self) -> None:
        """Compile the observation kernels and load the network now, not in the first live cycle."""
        from dbee.deploy.observer import RobotState

        at_rest = RobotState(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), np.zeros(2))
        observation = self.builder.build(at_rest, np.zeros(6), restart=True)
        self.controller(observation)
        self.controller.reset()

    # ------------------------------------------------------------------------------------------------
    # link

    def poll(self) -> None:
        """Ingest every waiting message (lock-step: first wait for the vehicle's SYSTEM_TIME of this cycle)."""
        if self.lockstep:
            self._sync()
        for t, msg in self.link.receive():
            accepted = self.store.ingest(msg, t)
            if accepted and msg.get_type() == "COMMAND_ACK":
                self.acks[int(msg.command)] = int(msg.result)

    def _sync(self) -> None:
        now = self.clock.now_us()
        deadline = time.monotonic() + self.cfg.lockstep_sync_s
        while time.monotonic() < deadline:
            sample = self.store.latest.get("SYSTEM_TIME")
            if sample is not None and sample.stamp_us is not None and sample.received_us >= now:
                return
            if self.link.wait(max(deadline - time.monotonic(), 0.0)):
                for t, msg in self.link.receive():
                    self.store.ingest(msg, t)
                    if msg.get_type() == "COMMAND_ACK":
                        self.acks[int(getattr(msg, "command", -1))] = int(getattr(msg, "result", -1))

    def _command_long(self, command: int, *params: float) -> bool:
        p = list(params) + [0.0] * (7 - len(params))
        msg = self.link.mav.command_long_encode(self.store.target_system or 1, self.store.target_component or 1,
                                                command, 0, *p)  # fmt: skip
        return self.link.send(msg)

    def request_streams(self) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for every telemetry message the runtime reads or logs."""
        for name, rate in self.cfg.streams_hz:
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            self._command_long(MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / rate)

    def send_arm(self, arm: bool = True) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM; the result arrives as COMMAND_ACK (:attr:`acks`)."""
        self.acks.pop(MAV_CMD_COMPONENT_ARM_DISARM, None)
        if self._command_long(MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0) and arm:
            self.armed_by_us = True

    def _heartbeat(self, now_us: int) -> None:
        if self._last_heartbeat_us is None or now_us - self._last_heartbeat_us >= self.cfg.heartbeat_period_s * 1e6:
            msg = self.link.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, mavlink.MAV_STATE_ACTIVE)  # fmt: skip
            self.link.send(msg)
            self._last_heartbeat_us = now_us

    def _send_pwm(self, pwm: np.ndarray) -> bool:
        fields = [override_field(ch, None) for ch in range(1, 19)]
        for value, ch in zip(pwm, self.contract.channels.rc_channels, strict=True):
            fields[ch - 1] = override_field(ch, int(value))
        msg = self.link.mav.rc_channels_override_encode(self.store.target_system or 1,
                                                        self.store.target_component or 1, *fields)  # fmt: skip
        return self.link.send(msg)

    def release(self) -> None:
        """Hand the command channels back to the RC receiver (used after a neutral cycle at the end)."""
        fields = [override_field(ch, None) for ch in range(1, 19)]
        for ch in self.contract.channels.rc_channels:
            fields[ch - 1] = release_field(ch)
        target = (self.store.target_system or 1, self.store.target_component or 1)
        self.link.send(self.link.mav.rc_channels_override_encode(*target, *fields))

    # ------------------------------------------------------------------------------------------------
    # the cycle

    def _failsafe(self, now_us: int) -> str:
        if self.latched:
            return self.latched
        if self.link.error is not None:
            return "link_lost"
        hb = self.store.heartbeat_us
        if hb is None or now_us - hb > self.cfg.link_timeout_s * 1e6:
            return "link_lost" if hb is not None else "no_telemetry"
        ages = self.store.ages_us(now_us)
        if any(a is None for a in ages.values()):
            return "no_telemetry"
        if max(ages.values()) > self.cfg.telemetry_timeout_s * 1e6:
            return "stale_telemetry"
        return ""

    def cycle(self) -> CycleRecord:
        """One control cycle at the clock's current time; returns (and logs) its record."""
        start = self.clock.now_us()
        wall_start = time.perf_counter_ns()
        self.poll()
        now = self.clock.now_us()
        reason = self._failsafe(now)
        size = self.contract.layout.size
        observation = np.full(size, np.nan, np.float32)
        action = np.full(6, np.nan, np.float32)
        armed = self.store.armed
        if not reason:
            if armed and not self.was_active:
                self.restart = True  # arming starts an episode: fresh contact history and controller state
                self.controller.reset()
            try:
                state = self.store.robot_state()
                observation = self.builder.build(state, self.previous_action, restart=self.restart)
                self.contract.layout.check(observation)
            except Exception:  # noqa: BLE001 - whatever breaks the observation must end in neutral commands
                reason = "observation_error"
        if not reason:
            self.restart = False
            try:
                action = np.asarray(self.controller(observation), dtype=np.float32).reshape(6)
            except Exception:  # noqa: BLE001 - any controller failure must end in neutral commands, not a crash
                reason = "policy_error"
        if not reason:
            if not np.isfinite(action).all():
                reason = "non_finite_action"
            elif np.abs(action).max() > self.cfg.action_limit:
                reason = "action_out_of_range"
        if reason and reason not in ("no_telemetry",) and self.cfg.latch_failsafe and not self.latched:
            self.latched = reason
        active = not reason and armed
        if active:
            applied = np.clip(action, -1.0, 1.0)
            command = self.contract.mapping.command(applied)
            pwm = self.contract.channels.to_pwm(command)
        else:
            applied = np.zeros(6, np.float32)  # the zero action is exactly the neutral command
            command = np.zeros(6)
            pwm = self.neutral.copy()
        if reason and self.summary.failsafe == "" and reason != "no_telemetry":
            self.summary.failsafe, self.summary.failsafe_cycle = reason, self.summary.cycles
            self.summary.failsafe_t_s = now * 1e-6
        if reason and not self.cfg.latch_failsafe:
            self.restart = True
        self.was_active = active
        self.previous_action = applied.astype(np.float32)
        self._heartbeat(now)
        sent = self._send_pwm(pwm)
        latency = (time.perf_counter_ns() - wall_start) // 1000  # wall time: the work, whatever the clock
        period = 0 if self._last_start_us is None else start - self._last_start_us
        if self._last_start_us is not None:
            self._periods.append(period)
        self._latencies.append(latency)
        self._last_start_us = start
        ages = [a for a in self.store.ages_us(now).values() if a is not None]
        record = CycleRecord(
            cycle=self.summary.cycles, t_us=start, period_us=period, latency_us=latency,
            telemetry_age_us=max(ages) if len(ages) == 3 else -1, failsafe=reason or ("" if armed else "disarmed"),
            armed=armed, sent=sent, observation=observation, action=action, command=command, pwm=pwm,
        )  # fmt: skip
        if self.log is not None:
            self.log.write(record)
        if not self.cfg.dry_run and self.store.target_system is not None and not self._streams_requested:
            self.request_streams()  # once the autopilot is known: SET_MESSAGE_INTERVAL goes to its system id
            self._streams_requested = True
        if self.cfg.arm and not self._arm_sent and not self.cfg.dry_run and record.failsafe == "disarmed":
            self.send_arm(True)  # telemetry flows and the observation builds: safe to arm
            self._arm_sent = True
        self.summary.cycles += 1
        self.summary.active_cycles += int(active)
        self.last = record
        return record

    # ------------------------------------------------------------------------------------------------
    # real-time loop

    def wait_for_autopilot(
        self, timeout_s: float = 30.0, progress: bool = True, stop: Callable[[], bool] | None = None
    ) -> bool:
        """Poll until the autopilot's HEARTBEAT arrives (real time; lock-step drivers poll themselves).
        ``stop()`` true (a SIGTERM, see ``link.sigterm_as_interrupt``) raises KeyboardInterrupt, as Ctrl-C does."""
        deadline = time.monotonic() + timeout_s
        next_note = time.monotonic()
        while self.store.target_system is None and time.monotonic() < deadline:
            if stop is not None and stop():
                raise KeyboardInterrupt("stop requested")
            if not self.cfg.dry_run:
                self._heartbeat(self.clock.now_us())  # some links (udpout) only learn us from a first packet
            self.link.wait(0.1)
            self.poll()
            if progress and time.monotonic() >= next_note:
                print(f"waiting for the autopilot's heartbeat on {self.cfg.connect} ...", flush=True)
                next_note += 5.0
        return self.store.target_system is not None

    def run(
        self, duration_s: float = math.inf, progress: bool = True, stop: Callable[[], bool] | None = None
    ) -> RunSummary:
        """Cycle on the monotonic schedule t0 + k period until ``duration_s`` [s] (clock time), Ctrl-C or
        ``stop()`` true (polled every cycle: a SIGTERM whose KeyboardInterrupt was lost in a finaliser).

        A cycle that overruns skips the slots it missed instead of bunching up behind them.
        """
        next_us = self.clock.now_us()
        end_us = next_us + duration_s * 1e6 if math.isfinite(duration_s) else math.inf
        next_note = next_us
        summary = None
        try:
            while self.clock.now_us() < end_us:
                if stop is not None and stop():
                    raise KeyboardInterrupt("stop requested")
                self.clock.sleep_until_us(next_us)
                record = self.cycle()
                next_us += self.period_us
                now = self.clock.now_us()
                if now > next_us:
                    next_us += ((now - next_us) // self.period_us + 1) * self.period_us
                refused = self.acks.get(MAV_CMD_COMPONENT_ARM_DISARM, 0)
                if refused and not self._arm_refusal_shown:
                    print(
                        f"the autopilot refused to arm (MAV_RESULT {refused}); check its pre-arm messages", flush=True
                    )
                    self._arm_refusal_shown = True
                if progress and now >= next_note:
                    print(f"t {now * 1e-6:7.1f} s | cycle {record.cycle:6d} | armed {int(record.armed)} | "
                          f"{record.failsafe or 'active':>18} | age {record.telemetry_age_us * 1e-3:6.1f} ms | "
                          f"pwm {record.pwm.tolist()}", flush=True)  # fmt: skip
                    next_note += 5e6 * self.clock.scale
        except KeyboardInterrupt:
            print("interrupted: sending neutral commands", flush=True)
        finally:
            summary = self.close()  # on any exit, an unexpected error included: neutral goes out first
        return summary

    def close(self) -> RunSummary:
        """Neutral commands, disarm (if this runtime armed), release the channels; close the logs."""
        if not self.cfg.dry_run and self.link.error is None:
            self._send_pwm(self.neutral)
            if self.cfg.disarm_at_end and self.armed_by_us:
                self.send_arm(False)
            self.release()
        s = self.summary
        s.counts = dict(self.store.counts)
        s.counts["sent"] = self.link.sent
        s.counts["suppressed_dry_run"] = self.link.suppressed
        s.timing = jitter_stats(np.array(self._periods), np.array(self._latencies), self.period_us)
        if self.log is not None:
            s.files["csv"] = str(self.log.close())
        if self.tlog is not None:
            s.files["tlog"] = str(self.tlog.close())
        self.link.close()
        return s
