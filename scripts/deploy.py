"""Run a policy (or the decoupled baseline) on the robot through ArduPilot at 50 Hz.

    python scripts/deploy.py --policy runs/ppo/deploy/policy.onnx --connect serial:/dev/ttyACM0:921600 --arm
    python scripts/deploy.py --policy runs/ppo/deploy/policy.onnx --connect udpin:0.0.0.0:14550 --dry-run
    python scripts/deploy.py --policy decouple1 --connect udpin:127.0.0.1:14550 --duration 10

Waits for the autopilot's heartbeat, requests the telemetry streams, and cycles on a monotonic 50 Hz
schedule: telemetry -> observation (the task's kernels on the known terrain map) -> ONNX Runtime ->
RC_CHANNELS_OVERRIDE on outputs set to RC passthrough (docs/deploy.md lists the ArduPilot parameters).
Neutral commands (propellers 1000 µs, wheels stopped, tilts 0) until the autopilot reports armed and on
every failsafe. ``--dry-run`` sends nothing at all. Logs: LOG_DIR/runtime.tlog, runtime.csv and
summary.json; the loop jitter (p50, p99, max) is printed at the end. Ctrl-C and SIGTERM end the run alike:
neutral commands, the logs closed and summary.json written (exit 0; 130 if no autopilot was found yet).
``--time-scale`` < 1 runs the schedule slower than real time, against a simulated vehicle at the same scale.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from dbee.atomic import write_text_atomic
from dbee.deploy.contract import PolicyContract, to_jsonable
from dbee.deploy.link import MonotonicClock, sigterm_as_interrupt
from dbee.deploy.policy import load_runtime_controller
from dbee.deploy.runtime import Runtime, RuntimeConfig
from dbee.deploy.terrain_map import TERRAIN_NAMES, TerrainSpec


@dataclass(frozen=True)
class Args:
    policy: str = "decouple1"  # path to policy.onnx (policy.json beside it), or decouple1 / decouple2
    connect: str = "udpin:127.0.0.1:14550"
    dry_run: bool = False
    arm: bool = False
    duration: float = math.inf  # [s]
    terrain: str = "gap8"
    stair_distance: float = 1.0  # [m] spawn (map origin) to the step edge
    stair_height: float = 0.10  # [m] single_stair only
    goal: tuple[float, float] = (2.0, 0.0)  # [m] in the terrain map
    map_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m] terrain-map origin in the EKF's NED frame
    telemetry_timeout: float = 0.1  # [s]
    action_limit: float = 8.0  # [-] see dbee.deploy.runtime.RuntimeConfig
    time_scale: float = 1.0
    wait: float = 30.0  # [s] for the autopilot's heartbeat
    log_dir: Path = Path("runs/deploy")
    quiet: bool = False


def load_policy(spec: str) -> tuple[PolicyContract, object]:
    """The contract and controller of ``--policy``; a damaged policy.json or policy.onnx is a ValueError that
    names the file (json's and onnxruntime's own errors do not)."""
    if not spec.endswith(".onnx"):
        contract = PolicyContract.for_asset()
        return contract, load_runtime_controller(spec, contract)
    sidecar = Path(spec).with_name("policy.json")
    try:
        contract = PolicyContract.load(spec)
    except FileNotFoundError:
        raise
    except json.JSONDecodeError as error:
        raise ValueError(f"{sidecar}: not valid JSON (line {error.lineno}, column {error.colno}: {error.msg}); "
                         "export the policy again with scripts/export_policy.py") from None  # fmt: skip
    except (KeyError, TypeError, ValueError, AttributeError) as error:  # a field missing, of the wrong kind
        detail = f"no field {error}" if isinstance(error, KeyError) else str(error)
        raise ValueError(f"{sidecar}: not a policy contract this runtime reads ({detail}); export the policy "
                         "again with scripts/export_policy.py") from None  # fmt: skip
    try:
        return contract, load_runtime_controller(spec, contract)
    except Exception as error:
        if not type(error).__module__.startswith("onnxruntime"):  # ours name the file already
            raise
        detail = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ValueError(f"{spec}: onnxruntime cannot load it ({detail}); export the policy again with "
                         "scripts/export_policy.py") from None  # fmt: skip


def main(args: Args) -> int:
    try:
        contract, controller = load_policy(args.policy)
        terrain = TerrainSpec(args.terrain, args.stair_distance, args.stair_height).build()
        cfg = RuntimeConfig(connect=args.connect, dry_run=args.dry_run, arm=args.arm, goal=tuple(args.goal),
                            map_origin_ned=tuple(args.map_origin), telemetry_timeout_s=args.telemetry_timeout,
                            action_limit=args.action_limit, log_dir=args.log_dir)  # fmt: skip
        runtime = Runtime(cfg, controller, contract, terrain, MonotonicClock(args.time_scale))
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    with sigterm_as_interrupt() as stop:  # SIGTERM ends the run as Ctrl-C does: neutral, logs closed, summary
        try:
            found = runtime.wait_for_autopilot(args.wait, progress=not args.quiet, stop=stop)
        except KeyboardInterrupt:
            found = None
        if not found:
            runtime.close()
            if found is None:
                print("interrupted while waiting for the autopilot; nothing was run", file=sys.stderr)
                return 130
            print(f"error: no autopilot heartbeat on {args.connect} within {args.wait:.0f} s", file=sys.stderr)
            return 4
        note = " (dry run: sending nothing)" if args.dry_run else ""
        print(f"autopilot {runtime.store.target_system}/{runtime.store.target_component} on {args.connect}; "
              f"{controller.name} at {contract.control_rate_hz:.0f} Hz{note}", flush=True)  # fmt: skip
        summary = runtime.run(args.duration, progress=not args.quiet, stop=stop)
    t = summary.timing
    if "jitter_ms_p50" in t:
        print(f"{t['cycles']} cycles | period jitter p50 {t['jitter_ms_p50']:.3f} ms, "
              f"p99 {t['jitter_ms_p99']:.3f} ms, max {t['jitter_ms_max']:.3f} ms | cycle work "
              f"p50 {t['latency_ms_p50']:.2f} ms, p99 {t['latency_ms_p99']:.2f} ms, "
              f"max {t['latency_ms_max']:.2f} ms | {t['overruns']} overruns")  # fmt: skip
    if summary.failsafe:
        print(f"failsafe: {summary.failsafe} at cycle {summary.failsafe_cycle} (t = {summary.failsafe_t_s:.3f} s)")
    print(f"messages: {summary.counts}")
    args.log_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.log_dir / "summary.json", json.dumps(to_jsonable(asdict(summary)), indent=2) + "\n")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--policy", default=d.policy, help="policy.onnx (with policy.json beside it), decouple1 or decouple2"
    )
    p.add_argument(
        "--connect", default=d.connect, help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, serial:DEV:BAUD"
    )
    p.add_argument("--dry-run", action="store_true", help="send nothing: listen, build observations, run the policy")
    p.add_argument("--arm", action="store_true", help="arm the autopilot once telemetry flows")
    p.add_argument("--duration", type=float, default=d.duration, help="[s] stop after this long (default: Ctrl-C)")
    p.add_argument("--terrain", default=d.terrain, choices=TERRAIN_NAMES, help="the known terrain map")
    p.add_argument("--stair-distance", type=float, default=d.stair_distance, help="[m] map origin to the step edge")
    p.add_argument("--stair-height", type=float, default=d.stair_height, help="[m] single_stair's step")
    p.add_argument("--goal", type=float, nargs=2, default=d.goal, metavar=("X", "Y"), help="[m] goal in the map")
    p.add_argument("--map-origin", type=float, nargs=3, default=d.map_origin, metavar=("N", "E", "D"),
                   help="[m] the terrain map's origin in the EKF's local NED frame")  # fmt: skip
    p.add_argument("--telemetry-timeout", type=float, default=d.telemetry_timeout, help="[s] failsafe deadline")
    p.add_argument("--action-limit", type=float, default=d.action_limit, help="|action| beyond this: failsafe")
    p.add_argument("--time-scale", type=float, default=d.time_scale, help="1 = real time; <1 against a slowed vehicle")
    p.add_argument("--wait", type=float, default=d.wait, help="[s] to wait for the autopilot's heartbeat")
    p.add_argument("--log-dir", type=Path, default=d.log_dir)
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    a = vars(p.parse_args(argv))
    a["goal"], a["map_origin"] = tuple(a["goal"]), tuple(a["map_origin"])
    return Args(**a)


if __name__ == "__main__":
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
