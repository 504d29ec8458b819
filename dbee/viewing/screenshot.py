"""Screenshots of the viser page in headless Chromium with software WebGL, timed: what the viewer test
checks (the page draws) and what ``benchmarks/bench_viser_screenshot.py`` measures (how long that takes).

Software WebGL renders every frame of ``--virtual-time-budget``, so the time to the screenshot grows with
the window's pixels: on 2026-12-21 (2 cores, the same page) 1280 x 900 took 7 s once and 99 s to over 200 s
in three other runs, where ten runs at 640 x 450 took 2.5-14 s (docs/notebook/2026-12-24.md, "Test suite"). Hence
:data:`WINDOW`.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WINDOW = "640,450"  # [px] width,height: small, since software WebGL's cost grows with the pixels


def stop_process(process: subprocess.Popen, seconds: float = 10.0) -> None:
    """Terminate ``process``, and kill it if it has not exited within ``seconds`` [s]; reaped either way."""
    process.terminate()
    try:
        process.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def chromium_flags(shot: Path, profile: Path, budget_ms: int, window: str = WINDOW) -> list[str]:
    """Headless Chromium as root, without a GPU, on a closed network: software WebGL, no sandbox, no
    background traffic; a fresh ``profile`` folder; the screenshot after ``budget_ms`` of virtual time."""
    return ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
            "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", f"--user-data-dir={profile}", f"--window-size={window}",
            f"--virtual-time-budget={budget_ms}", f"--screenshot={shot}"]  # fmt: skip


def wait_for_page(port: int, seconds: float = 60.0) -> str:
    """The page served on 127.0.0.1:``port``, or "" if none came within ``seconds`` [s]."""
    deadline, page = time.monotonic() + seconds, ""
    while time.monotonic() < deadline and not page:
        try:
            page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).read().decode()
        except OSError:
            time.sleep(0.2)
    return page


def drawn_share(pixels: np.ndarray) -> float:
    """Share of the 3D view's pixels that are not page-white, pixels (height, width, 3): below viser's
    software-WebGL notice, left of its control panel (at 640 x 450 the notice ends 132 px down, the panel
    starts 305 px across; both are fixed in pixels, so larger windows leave more margin). A canvas that drew
    nothing stays white; the terrain and robots fill most of it."""
    height, width = pixels.shape[:2]
    scene = pixels[int(0.31 * height) :, : int(0.45 * width)]
    return float((scene < 245).any(axis=-1).mean())


def cpu_seconds(pid: int | None = None) -> float:
    """CPU time [s] used so far by this process (all its threads), or by process ``pid`` (0.0 once it is gone)."""
    if pid is None:
        t = os.times()
        return t.user + t.system
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def tree_cpu_seconds(pid: int) -> float:
    """CPU time [s] used so far by process ``pid`` and its live descendants (Chromium's GPU and renderer
    processes, which the browser reaps itself, so they never reach this process's children times)."""
    parents = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parents[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    tree, grew = {pid}, True
    while grew:
        children = {child for child, parent in parents.items() if parent in tree} - tree
        tree |= children
        grew = bool(children)
    return sum(cpu_seconds(member) for member in tree)


def screenshot(arguments: list[str], shot: Path, seconds: float) -> tuple[float, float]:
    """Run headless Chromium with ``arguments`` until it reports ``shot`` written (or exits), then stop it;
    the wall and CPU seconds [s] of all its processes until then. ``subprocess.TimeoutExpired`` (its output:
    the CPU seconds used) if nothing came within ``seconds``.

    For the same page the time varies: at 1280 x 900, by hand, two runs one after the other took 6 s and
    144 s, and in a full suite its GPU process once ran at about 185 % CPU for 180 s without writing. The
    CPU figure tells a slow render from a stalled one."""
    if CHROMIUM is None:
        raise FileNotFoundError("headless Chromium not found (Debian: apt-get install -y chromium)")
    log = shot.with_suffix(".log")
    with log.open("w") as sink:  # a file, not a pipe nobody reads
        browser = subprocess.Popen([CHROMIUM, *arguments], stdout=sink, stderr=subprocess.STDOUT)
    started, cpu = time.perf_counter(), 0.0
    try:
        while time.perf_counter() - started < seconds:
            cpu = max(cpu, tree_cpu_seconds(browser.pid))
            if f"written to file {shot}" in log.read_text(errors="replace") or browser.poll() is not None:
                return time.perf_counter() - started, cpu
            time.sleep(0.25)
        raise subprocess.TimeoutExpired(CHROMIUM, seconds, output=f"{cpu:.0f} s of CPU")
    finally:
        stop_process(browser)
