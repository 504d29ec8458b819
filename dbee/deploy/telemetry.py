"""The runtime's view of the autopilot: the newest valid sample of each telemetry message, with the
malformed, duplicated, out-of-order and foreign ones counted and dropped, never raised.

What the observation reads (SPEC §4, "state from motion capture and wheel encoders"):

* ``ATTITUDE``: attitude (ZYX Euler, FRD in NED) and body rates (the EKF's bias-corrected gyro);
* ``LOCAL_POSITION_NED`` (or ``ODOMETRY``, whichever is newer): the motion-capture-fed EKF's position and
  velocity of the base origin (VISO_POS_* puts the reported point there);
* ``WHEEL_DISTANCE``: the two encoders' distances [m]; speed = difference of consecutive samples over their
  autopilot time stamps, divided by the wheel radius. This is the mean speed over the sample interval,
  where the simulator's observation holds the instantaneous joint rate: the one place deployment and
  training differ by construction (at 50 Hz, a 10 ms lag).

Ordering uses the autopilot's own time stamps (``time_boot_ms`` / ``time_usec``) per message type: an
equal stamp is a duplicate, an older one is out of order; both are dropped. Packets byte-identical to the
previous one from the same sender are duplicates too (HEARTBEAT and other stamp-less messages). Ages are
measured on the runtime's clock from reception.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from dbee.deploy import frames
from dbee.deploy.observer import RobotState

REQUIRED = ("ATTITUDE", "POSITION", "WHEEL_DISTANCE")  # POSITION: LOCAL_POSITION_NED or ODOMETRY
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
REBOOT_JUMP_US = 10_000_000  # [µs] a time stamp this far behind the last one is an autopilot reboot, not reordering


@dataclass
class Sample:
    msg: object  # the pymavlink message
    received_us: int  # [µs] runtime clock at reception
    stamp_us: int | None  # [µs] autopilot time stamp, None for stamp-less messages


def stamp_us(msg) -> int | None:
    """The message's autopilot time stamp [µs], None when it carries none."""
    if hasattr(msg, "time_usec"):
        return int(msg.time_usec)
    if hasattr(msg, "time_boot_ms"):
        return int(msg.time_boot_ms) * 1000
    return None


def _finite(*values) -> bool:
    return all(math.isfinite(float(v)) for v in values)


class TelemetryStore:
    """Ingests MAVLink messages from one autopilot (``target_system``, learnt from its first heartbeat when None)."""

    def __init__(self, wheel_radius: tuple[float, float] = (0.03, 0.03), map_origin_ned=(0.0, 0.0, 0.0),
                 target_system: int | None = None, target_component: int | None = None):  # fmt: skip
        self.wheel_radius = np.asarray(wheel_radius, dtype=np.float64)
        self.map_origin_ned = np.asarray(map_origin_ned, dtype=np.float64)
        self.target_system = target_system
        self.target_component = target_component
        self.latest: dict[str, Sample] = {}
        self.counts: Counter = Counter()
        self._last_packet: dict[tuple[int, int], bytes] = {}
        self._wheel: tuple[int, np.ndarray] | None = None  # (stamp [µs], distances [m]) of the previous sample
        self.wheel_speed: np.ndarray | None = None  # [rad/s] (2,)
        self.wheel_speed_us: int | None = None  # [µs] reception time of the sample that set it
        self.heartbeat_us: int | None = None
        self.armed = False

    # ------------------------------------------------------------------------------------------------
    def ingest(self, msg, received_us: int) -> bool:
        """Take one received message; returns whether it was accepted. Never raises on bad input."""
        self.counts["received"] += 1
        try:
            return self._ingest(msg, received_us)
        except Exception:  # noqa: BLE001 - a message pymavlink parsed but we cannot read is malformed, not fatal
            self.counts["malformed"] += 1
            return False

    def _ingest(self, msg, received_us: int) -> bool:
        kind = msg.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
            self.counts["malformed"] += 1
            return False
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT" and self.target_system is None and msg.autopilot != MAV_AUTOPILOT_INVALID:
            self.target_system, self.target_component = sender
        if self.target_system is None:
            self.counts["before_heartbeat"] += 1  # the autopilot is identified by its heartbeat
            return False
        if sender[0] != self.target_system:
            self.counts["foreign"] += 1
            return False
        packet = bytes(msg.get_msgbuf())
        if self._last_packet.get(sender) == packet:
            self.counts["duplicate"] += 1
            return False
        self._last_packet[sender] = packet
        stamp = stamp_us(msg)
        slot = "POSITION" if kind in ("LOCAL_POSITION_NED", "ODOMETRY") else kind
        last = self.latest.get(kind)
        if stamp is not None and last is not None and last.stamp_us is not None:
            if stamp == last.stamp_us:
                self.counts["duplicate"] += 1
                return False
            if stamp < last.stamp_us:
                if last.stamp_us - stamp < REBOOT_JUMP_US:
                    self.counts["out_of_order"] += 1
                    return False
                self.counts["time_reset"] += 1  # the autopilot rebooted: start over
                self._wheel = None
        if not self._valid(kind, msg):
            self.counts["invalid"] += 1
            return False
        sample = Sample(msg, received_us, stamp)
        self.latest[kind] = sample
        if slot == "POSITION":
            other = self.latest.get("ODOMETRY" if kind == "LOCAL_POSITION_NED" else "LOCAL_POSITION_NED")
            if other is None or other.received_us <= received_us:
                self.latest["POSITION"] = sample
        if kind == "HEARTBEAT" and sender == (self.target_system, self.target_component):
            self.heartbeat_us = received_us
            self.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        if kind == "WHEEL_DISTANCE":
            self._wheel_sample(msg, stamp, received_us)
        self.counts["accepted"] += 1
        return True

    @staticmethod
    def _valid(kind: str, msg) -> bool:
        if kind == "ATTITUDE":
            return _finite(msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        if kind == "LOCAL_POSITION_NED":
            return _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if kind == "ODOMETRY":
            q = np.asarray(msg.q, dtype=np.float64)
            return _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, *q) and abs(np.linalg.norm(q) - 1.0) < 1e-2
        if kind == "WHEEL_DISTANCE":
            return msg.count >= 2 and _finite(msg.distance[0], msg.distance[1])
        return True

    def _wheel_sample(self, msg, stamp: int, received_us: int) -> None:
        distance = np.array(msg.distance[:2], dtype=np.float64)
        if self._wheel is not None and stamp > self._wheel[0]:
            dt = (stamp - self._wheel[0]) * 1e-6
            self.wheel_speed = (distance - self._wheel[1]) / dt / self.wheel_radius
            self.wheel_speed_us = received_us
        self._wheel = (stamp, distance)

    # ------------------------------------------------------------------------------------------------
    def ages_us(self, now_us: int) -> dict[str, int | None]:
        """Age [µs] of each required input at ``now_us`` (None: never received)."""
        out: dict[str, int | None] = {}
        for name in REQUIRED:
            if name == "WHEEL_DISTANCE":
                out[name] = None if self.wheel_speed_us is None else now_us - self.wheel_speed_us
            else:
                sample = self.latest.get(name)
                out[name] = None if sample is None else now_us - sample.received_us
        return out

    def robot_state(self) -> RobotState | None:
        """The measured state in the simulator's frames, None until every required input has arrived."""
        att, pos = self.latest.get("ATTITUDE"), self.latest.get("POSITION")
        if att is None or pos is None or self.wheel_speed is None:
            return None
        a = att.msg
        quaternion = frames.sim_quat_from_ned_euler(a.roll, a.pitch, a.yaw)
        omega = frames.flip([a.rollspeed, a.pitchspeed, a.yawspeed])
        p = pos.msg
        position = frames.flip(np.array([p.x, p.y, p.z]) - self.map_origin_ned)
        velocity = frames.flip([p.vx, p.vy, p.vz])
        if p.get_type() == "ODOMETRY":
            # ODOMETRY's velocity is in its child frame (MAV_FRAME_BODY_FRD for ArduPilot's): rotate to the world.
            # v_sim = S R_ned v_frd = R_sim S v_frd.
            if p.child_frame_id in (8, 12):  # MAV_FRAME_BODY_NED / BODY_FRD
                velocity = frames.quat_to_matrix(quaternion) @ frames.flip([p.vx, p.vy, p.vz])
        return RobotState(position=position, quaternion=quaternion, velocity=velocity, angular_velocity=omega,
                          wheel_speed=self.wheel_speed.copy())  # fmt: skip
