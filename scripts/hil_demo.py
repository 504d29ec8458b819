"""The 8 cm gap climb end to end: runtime and simulated vehicle over UDP loopback, lock-step.

    python scripts/hil_demo.py --policy runs/ppo/deploy/policy.onnx --out runs/hil

Runs the exported policy and the decoupled controller's two presets (Decouple-1: lean back, the paper's
successful human-piloted climb; Decouple-2: standing, theta_ref = 0) through the same runtime,
failsafes and MAVLink link against the Newton simulation of the robot on the gap8 terrain. From each
trial's tlogs it computes the paper's metrics (accumulated energy ∫V·I dt over the trial window, average
power, pitch mean/std/peak, propeller PWM range and mean, ground speed, the three phases), prints the
comparison beside the paper's hardware numbers and writes ``OUT/summary.json`` and ``OUT/comparison.png``
(pitch, PWM, accumulated energy, ground speed). Per-trial logs: ``OUT/<controller>/``.
An untrained policy will not climb: the demo runs whatever policy it is given.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from dbee.atomic import write_text_atomic
from dbee.deploy import metrics
from dbee.deploy.contract import PolicyContract, to_jsonable
from dbee.deploy.hil import TrialConfig, run_trial
from dbee.deploy.policy import DecoupledPolicy, OnnxPolicy
from dbee.deploy.terrain_map import TerrainSpec

NAMES = {"policy": "rl", "decouple1": "decouple_1", "decouple2": "decouple_2"}


@dataclass(frozen=True)
class Args:
    policy: Path | None = None  # policy.onnx with policy.json beside it; required when "policy" is run
    out: Path = Path("runs/hil")
    controllers: tuple[str, ...] = ("policy", "decouple1", "decouple2")
    duration: float = 8.0  # [s] per trial, including ~1 s until the autopilot's heartbeat reports armed
    stair_distance: float = 1.0  # [m] spawn to the step edge
    physics_dt: float = 1.0e-3  # [s]
    post_climb: float = 0.5  # [s] of phase III inside the window
    quiet: bool = False


def main(args: Args) -> int:
    unknown = [c for c in args.controllers if c not in NAMES]
    if unknown:
        print(f"error: --controllers {unknown}: choose from {list(NAMES)}", file=sys.stderr)
        return 2
    if "policy" in args.controllers and (args.policy is None or not Path(args.policy).is_file()):
        print(f"error: --policy {args.policy}: no such policy.onnx (export one with scripts/export_policy.py)",
              file=sys.stderr)  # fmt: skip
        return 2
    contract = PolicyContract.load(args.policy) if "policy" in args.controllers else PolicyContract.for_asset()
    terrain = TerrainSpec("gap8", stair_distance=args.stair_distance)
    cfg = TrialConfig(terrain=terrain, duration_s=args.duration, physics_dt=args.physics_dt)
    args.out.mkdir(parents=True, exist_ok=True)
    results, series, trials = {}, {}, {}
    for key in args.controllers:
        name = NAMES[key]
        controller = (
            OnnxPolicy(args.policy, contract) if key == "policy" else DecoupledPolicy(int(key[-1]), contract.layout)
        )
        if not args.quiet:
            print(f"{name}: {args.duration:.1f} s on gap8 (step at {args.stair_distance:.2f} m), lock-step", flush=True)
        started = time.monotonic()
        trial = run_trial(controller, contract, cfg, args.out / name, progress=not args.quiet)
        s = metrics.trial_series(trial["vehicle_tlog"], trial["runtime_tlog"], contract.channels.rc_channels[:2])
        try:
            m = metrics.trial_metrics(s, terrain, contract.geometry.wheel_radius[0], args.post_climb)
        except ValueError as error:
            m = {"success": False, "error": str(error)}
        logs = {k: trial[k] for k in ("vehicle_tlog", "runtime_tlog", "runtime_csv")}
        m.update(failsafe=trial["failsafe"], crashed=trial["crashed"], wall_s=time.monotonic() - started,
                 runtime_counts=trial["counts"], logs=logs)  # fmt: skip
        results[name], trials[name] = m, trial
        if "window_s" in m:
            series[name] = s
    ok = {n: m for n, m in results.items() if "window_s" in m}
    if ok:
        print(metrics.comparison_table(ok))
    if series:
        metrics.plot_comparison(series, ok, args.out / "comparison.png")
    summary = {"terrain": {"name": terrain.name, "stair_distance_m": terrain.stair_distance,
                           "step_height_m": terrain.step_height},
               "trial_duration_s": args.duration, "physics_dt_s": args.physics_dt, "policy": str(args.policy),
               "controllers": results, "paper": metrics.PAPER}  # fmt: skip
    if "rl" in ok and "decouple_1" in ok:
        saving = metrics.savings(ok)
        summary["power_reduction_vs_decouple_1_pct"] = saving["power_saving_pct"]
        summary["energy_reduction_vs_decouple_1_common_window_pct"] = saving["common_energy_saving_pct"]
        summary["common_window_s"] = saving["common_window_s"]
    write_text_atomic(args.out / "summary.json", json.dumps(to_jsonable(summary), indent=2) + "\n")
    print(f"wrote {args.out / 'summary.json'} and {args.out / 'comparison.png'}")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    d = Args()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, default=d.policy, help="policy.onnx (policy.json beside it)")
    p.add_argument("--out", type=Path, default=d.out)
    p.add_argument("--controllers", default=",".join(d.controllers), help="comma list of policy, decouple1, decouple2")
    p.add_argument("--duration", type=float, default=d.duration, help="[s] per trial")
    p.add_argument("--stair-distance", type=float, default=d.stair_distance, help="[m] spawn to the step edge")
    p.add_argument("--physics-dt", type=float, default=d.physics_dt, help="[s] simulator step")
    p.add_argument("--post-climb", type=float, default=d.post_climb, help="[s] of phase III in the window")
    p.add_argument("--quiet", action="store_true")
    a = vars(p.parse_args(argv))
    a["controllers"] = tuple(c.strip() for c in a["controllers"].split(",") if c.strip())
    return Args(**a)


if __name__ == "__main__":
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main(parse()))
