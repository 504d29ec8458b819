"""How long headless Chromium takes to screenshot the viser page with software WebGL, per window size and
virtual-time budget: the measurement behind the viewer test's 640 x 450 window (docs/notebook/2026-12-24.md,
"Test suite").

    python scripts/play.py decoupled --terrain gap8 --worlds 2 --max-steps 6 --goal-distance 2.0 --viewer file \\
        --out runs/play_bench
    python benchmarks/bench_viser_screenshot.py runs/play_bench/recording.json --variants 1280,900:25000 \\
        640,450:25000 640,450:8000 --repeats 2 --json runs/bench_viser.json

Serves the recording with ``play.py --replay ... --viewer viser`` (its own process, as a user runs it), then
runs each variant ``--repeats`` times in turn, one Chromium at a time with a fresh profile, waiting at most
``--timeout`` s for the screenshot. Prints one line per run (wall and CPU seconds, drawn share of the 3D
view) and writes the rows and the configuration to ``--json``. Needs chromium and the viser package.
"""

from __future__ import annotations

import argparse
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dbee.evaluation import write_json_atomic
from dbee.provenance import record
from dbee.viewing.screenshot import CHROMIUM, chromium_flags, drawn_share, screenshot, stop_process, wait_for_page

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Args:
    recording: Path = Path("runs/play/recording.json")  # a Newton recording of play.py --viewer file
    variants: list[str] = field(default_factory=lambda: ["1280,900:25000", "640,450:25000", "640,450:8000"])
    """WIDTH,HEIGHT:VIRTUAL_MS each: the window [px] and the virtual-time budget [ms]."""
    repeats: int = 2
    timeout: float = 200.0  # [s] per screenshot
    json: Path | None = None


def parse_variant(text: str) -> tuple[str, int]:
    """``"640,450:8000"`` -> ("640,450", 8000); a clear error naming the variant otherwise."""
    try:
        window, budget = text.split(":")
        width, height = (int(v) for v in window.split(","))
        budget_ms = int(budget)
    except ValueError:
        raise ValueError(f"--variants {text!r}: give WIDTH,HEIGHT:VIRTUAL_MS, e.g. 640,450:8000") from None
    if min(width, height, budget_ms) <= 0:
        raise ValueError(f"--variants {text!r}: the window and the budget must be positive")
    return f"{width},{height}", budget_ms


def main(args: Args) -> int:
    try:
        variants = [parse_variant(v) for v in args.variants]
    except ValueError as error:
        print(f"bench_viser_screenshot.py: error: {error}", file=sys.stderr)
        return 2
    if not args.recording.is_file():
        print(f"bench_viser_screenshot.py: error: {args.recording}: no recording; make one with "
              "scripts/play.py ... --viewer file", file=sys.stderr)  # fmt: skip
        return 2
    if CHROMIUM is None or args.repeats < 1:
        print("bench_viser_screenshot.py: error: needs chromium (apt-get install -y chromium) and --repeats >= 1",
              file=sys.stderr)  # fmt: skip
        return 2
    work = Path(tempfile.mkdtemp(prefix="bench_viser_"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    play = REPO / "scripts" / "play.py"
    command = [sys.executable, str(play), "--replay", str(args.recording), "--viewer", "viser", "--port", str(port),
               "--speed", "0", "--linger", "3600", "--out", str(work / "play")]  # fmt: skip
    with (work / "play.log").open("w") as sink:
        server = subprocess.Popen(command, stdout=sink, stderr=subprocess.STDOUT)
    rows = []
    try:
        launched = time.perf_counter()
        if "<html" not in wait_for_page(port, 120.0).lower():
            print(f"bench_viser_screenshot.py: error: play.py served no page: {(work / 'play.log').read_text()}",
                  file=sys.stderr)  # fmt: skip
            return 1
        print(f"page served after {time.perf_counter() - launched:.1f} s", flush=True)
        from PIL import Image

        for k in range(args.repeats * len(variants)):
            window, budget_ms = variants[k % len(variants)]
            shot, profile = work / f"shot{k}.png", work / f"profile{k}"
            row = {"window": window, "virtual_ms": budget_ms, "repeat": k // len(variants)}
            try:
                row["wall_s"], row["cpu_s"] = screenshot([*chromium_flags(shot, profile, budget_ms, window),
                                                          f"http://127.0.0.1:{port}/"], shot, args.timeout)  # fmt: skip
                row["drawn_share"] = (
                    drawn_share(np.asarray(Image.open(shot).convert("RGB"))) if shot.is_file() else None
                )
            except subprocess.TimeoutExpired as stopped:
                row.update(
                    wall_s=None, cpu_s=None, drawn_share=None, timed_out=f"{args.timeout:.0f} s, {stopped.output}"
                )
            rows.append(row)
            wall = "timed out" if row["wall_s"] is None else f"{row['wall_s']:6.1f} s wall, {row['cpu_s']:5.0f} s CPU"
            print(f"{window:>9s} px, {budget_ms:6d} ms virtual, run {row['repeat']}: {wall}, "
                  f"drawn {row['drawn_share']}", flush=True)  # fmt: skip
    finally:
        stop_process(server, 30.0)
        shutil.rmtree(work, ignore_errors=True)  # the profiles and screenshots: tens of MB
    if args.json is not None:
        config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
        write_json_atomic(args.json, {**record(None), "config": config, "rows": rows})
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", type=Path, help="OUT/recording.json of scripts/play.py --viewer file")
    p.add_argument("--variants", nargs="+", default=d.variants, help="WIDTH,HEIGHT:VIRTUAL_MS each")
    p.add_argument("--repeats", type=int, default=d.repeats)
    p.add_argument("--timeout", type=float, default=d.timeout, help="seconds per screenshot")
    p.add_argument("--json", type=Path, default=d.json)
    return Args(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main(parse()))
