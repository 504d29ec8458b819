"""MAVLink transport shared by the runtime and the simulated vehicle: clocks, the .tlog writer and a
pymavlink connection that logs every packet both ways.

Clocks count integer microseconds so that deadlines compare exactly:

* :class:`MonotonicClock` (``scale`` 1: real time; ``scale`` < 1: time-scaled, e.g. 0.1 runs the whole
  system ten times slower than real time, for a simulated vehicle that cannot keep up on a small CPU;
  both ends must run the same scale);
* :class:`ManualClock` (lock-step: time advances only when the test or HIL driver says so, so failsafe
  timing is deterministic however slow the machine).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: WHEEL_DISTANCE (id 9000) needs MAVLink 2

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402, F401 - re-exported for both ends


@contextmanager
def sigterm_as_interrupt() -> Iterator[Callable[[], bool]]:
    """Inside the block SIGTERM (``kill``, systemd, ``docker stop``) is handled as Ctrl-C: KeyboardInterrupt, so
    the vehicle and the runtime close their logs, rename them from ``.part`` and write their summary as on
    SIGINT. Signals after the first are ignored, so that a second one cannot cut that closing short.

    Yields ``stop_requested()``, true once SIGTERM has arrived. Loops must poll it as well: a KeyboardInterrupt
    raised while the interpreter runs a finaliser (a Warp array's ``__del__``, say) is printed as "Exception
    ignored" and lost, and a loop that relied on it alone would run on. Off the main thread (where Python cannot
    install handlers) the block runs as it is and ``stop_requested()`` stays false."""
    received: list[int] = []

    def stop_requested() -> bool:
        return bool(received)

    if threading.current_thread() is not threading.main_thread():
        yield stop_requested
        return

    def interrupt(signum, frame) -> None:
        if not received:
            received.append(signum)
            raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield stop_requested
    finally:
        signal.signal(signal.SIGTERM, previous)


class MonotonicClock:
    """Time since construction [µs] from ``time.monotonic_ns``, times ``scale``."""

    def __init__(self, scale: float = 1.0):
        if not scale > 0.0:
            raise ValueError(f"MonotonicClock.scale = {scale}: must be positive (1 = real time)")
        self.scale = scale
        self._t0 = time.monotonic_ns()
        self._epoch_us = time.time_ns() // 1000

    def now_us(self) -> int:
        return int((time.monotonic_ns() - self._t0) * self.scale) // 1000

    def sleep_until_us(self, t_us: int) -> None:
        remaining = (t_us - self.now_us()) * 1e-6 / self.scale
        if remaining > 0.0:
            time.sleep(remaining)

    def epoch_us(self) -> int:
        """Unix time [µs] for log stamps: the start's wall time plus this clock's (scaled) time."""
        return self._epoch_us + self.now_us()


class ManualClock:
    """Lock-step time [µs]: :meth:`sleep_until_us` jumps to the target instead of waiting."""

    scale = 1.0

    def __init__(self, start_us: int = 0, epoch_us: int | None = None):
        self.t_us = int(start_us)
        self._epoch_us = time.time_ns() // 1000 if epoch_us is None else int(epoch_us)

    def now_us(self) -> int:
        return self.t_us

    def sleep_until_us(self, t_us: int) -> None:
        self.t_us = max(self.t_us, int(t_us))

    def advance_us(self, dt_us: int) -> None:
        self.t_us += int(dt_us)

    def epoch_us(self) -> int:
        return self._epoch_us + self.t_us


class TlogWriter:
    """A telemetry log as MAVProxy and Mission Planner write it: per packet, the big-endian uint64 time
    [µs since the Unix epoch] then the raw MAVLink bytes. Written to ``<path>.part`` and renamed to
    ``path`` by :meth:`close`, so a complete .tlog is never half-written."""

    def __init__(self, path: str | Path, clock):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._part = self.path.with_name(self.path.name + ".part")
        self._file = self._part.open("wb")
        self.clock = clock
        self.count = 0

    def write(self, packet: bytes, epoch_us: int | None = None) -> None:
        if self._file is None:
            return
        stamp = self.clock.epoch_us() if epoch_us is None else epoch_us
        self._file.write(int(stamp).to_bytes(8, "big") + bytes(packet))
        self.count += 1

    def close(self) -> Path:
        if self._file is not None:
            self._file.close()
            self._file = None
            os.replace(self._part, self.path)
        return self.path


def parse_url(url: str) -> tuple[str, int]:
    """pymavlink device string and baud rate of ``url``: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``,
    ``tcp:HOST:PORT``, ``serial:/dev/ttyUSB0:921600`` or a bare device path (115200 baud)."""
    if url.startswith("serial:"):
        rest = url[len("serial:") :]
        device, _, baud = rest.rpartition(":")
        if not device or not baud.isdigit():
            raise ValueError(f"--connect {url!r}: write serial:DEVICE:BAUD, e.g. serial:/dev/ttyACM0:921600")
        return device, int(baud)
    if url.split(":", 1)[0] in ("udpin", "udpout", "udp", "tcp", "tcpin", "udpbcast"):
        return url, 115200
    if url.startswith("/dev/") or url.startswith("COM"):
        return url, 115200
    raise ValueError(f"--connect {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEV:BAUD")


class Link:
    """One MAVLink endpoint; every packet received or sent goes to ``tlog`` with the clock's time.

    ``send`` is refused (returns False, counted) while ``dry_run``: a dry run sends nothing at all.
    Socket and serial errors mark the link as failed (:attr:`error`) instead of raising.
    """

    def __init__(self, url: str, clock, source_system: int, source_component: int, tlog: TlogWriter | None = None,
                 dry_run: bool = False):  # fmt: skip
        device, baud = parse_url(url)
        self.url = url
        self.clock = clock
        self.tlog = tlog
        self.dry_run = dry_run
        self.conn = mavutil.mavlink_connection(
            device, baud=baud, source_system=source_system, source_component=source_component,
            dialect="ardupilotmega", robust_parsing=True, autoreconnect=False,
        )  # fmt: skip
        self.mav = self.conn.mav
        self.error: str | None = None
        self.sent = 0
        self.suppressed = 0

    def send(self, msg) -> bool:
        """Pack and send ``msg`` (a pymavlink message object); False in a dry run or on a link error."""
        if self.dry_run:
            self.suppressed += 1
            return False
        try:
            self.mav.send(msg)
        except OSError as error:
            self.error = f"send failed: {error}"
            return False
        self.sent += 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())
        return True

    def receive(self, limit: int = 10_000) -> list[tuple[int, object]]:
        """Every message waiting now, as (reception time [µs], message); never blocks."""
        out = []
        for _ in range(limit):
            try:
                msg = self.conn.recv_msg()
            except OSError as error:
                self.error = f"receive failed: {error}"
                break
            except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on garbage; count, don't die
                out.append((self.clock.now_us(), _BadData()))
                continue
            if msg is None:
                break
            t = self.clock.now_us()
            if self.tlog is not None:
                buf = msg.get_msgbuf() if msg.get_type() != "BAD_DATA" else None
                if buf:
                    self.tlog.write(buf)
            out.append((t, msg))
        return out

    def wait(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` [s] of wall time for data; True if some is waiting."""
        try:
            return bool(self.conn.select(timeout_s))
        except (OSError, ValueError):
            return False

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


class _BadData:
    """Stands in for a packet pymavlink could not even turn into a BAD_DATA message."""

    def get_type(self) -> str:
        return "BAD_DATA"
