"""Issue 7 §5 end to end: the real bench case and the simulated flight logs with undeclared effects.

    python experiments/sysid_blind/sysid_demo.py --out runs/sysid_demo
    python experiments/sysid_blind/sysid_demo.py --out runs/sysid_demo --physics-dt 2.5e-3 --flights 4 \\
        --duration 1.6   # CPU-fast

Real: the PWM-only thrust/power polynomials fitted on the 3S bench runs, the supply-voltage effect found
on the 2S runs (``scripts/sysid.py`` on ``$DBEE_DATA/bench/strawson``; skipped when the data is absent).
Simulated: dbee.sysid.truth flies one log per case (null, supply_voltage, command_delay, ground_effect,
rotor_lag, rotor_drag_torque, rolling_resistance, back_emf_torque_limit;
``--cases`` picks some; the first three on ``--asset``, default the paper's robot, the others on the 5-inch robot
their truths belong to), written as .tlog and .bin, and each .tlog is analysed
blind (replay -> identify -> replay with the effect). Writes
DIR/bench/, DIR/logs/, DIR/<case>/ (report.md, summary.json) and DIR/demo.json (truth vs identified).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from dbee.calibration import data_dir
from dbee.sim import DEFAULT_ASSET, FIVE_INCH_ASSET
from dbee.sysid.analysis import analyse_flight
from dbee.sysid.bench import analyse_bench
from dbee.sysid.flight import read_flight
from dbee.sysid.replay import ReplayConfig, Replayer
from dbee.sysid.report import write_flight_report, write_report
from dbee.sysid.truth import CASES, EFFECT_CASES, TruthConfig, make_logs

ALL_CASES = {**CASES, **EFFECT_CASES}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--physics-dt", type=float, default=1.0e-3, help="truth and replay physics step [s]")
    parser.add_argument("--flights", type=int, default=4, help="flights per simulated case")
    parser.add_argument("--duration", type=float, default=1.6, help="seconds per flight")
    parser.add_argument("--bootstrap", type=int, default=200)
    parser.add_argument("--cases", nargs="+", default=list(ALL_CASES), choices=list(ALL_CASES),
                        help="simulated truth cases (default: all)")  # fmt: skip
    parser.add_argument("--skip-bench", action="store_true", help="leave out the real bench case")
    parser.add_argument("--asset", type=Path, default=DEFAULT_ASSET,
                        help="robot of the null, supply_voltage, command_delay cases (others: 5-inch)")  # fmt: skip
    ns = parser.parse_args(argv)
    out: Path = ns.out
    out.mkdir(parents=True, exist_ok=True)
    result: dict = {"simulated": {}}
    bench = data_dir() / "bench" / "strawson"
    if ns.skip_bench:
        print("bench case skipped (--skip-bench)")
    elif bench.is_dir():
        t0 = time.perf_counter()
        analysis = analyse_bench(bench, bootstrap=ns.bootstrap)
        write_report(analysis, out / "bench")
        result["bench"] = {"effects": [e.to_dict("") for e in analysis.effects], "wall_s": time.perf_counter() - t0}
        print(f"bench: {[(e.output, e.name, e.parameters) for e in analysis.effects]}")
    else:
        print(f"bench data not found at {bench}: real case skipped")
    t0 = time.perf_counter()
    cases = {name: ALL_CASES[name] for name in ns.cases}
    # EFFECT_CASES' truths are the 5-inch robot's (dbee.sysid.truth): they fly, and are replayed on, its asset;
    # CASES fly --asset (default: the paper's robot).
    assets = {name: FIVE_INCH_ASSET if name in EFFECT_CASES else ns.asset for name in cases}
    logs, replayers = {}, {}
    for asset in dict.fromkeys(assets.values()):
        group = {name: case for name, case in cases.items() if assets[name] == asset}
        config = TruthConfig(flights=ns.flights, duration_s=ns.duration, physics_dt=ns.physics_dt, asset=asset)
        logs.update(make_logs(out / "logs", cases=group, config=config))
    result["truth_wall_s"] = time.perf_counter() - t0
    result["assets"] = {name: str(asset) for name, asset in assets.items()}
    logs = {name: logs[name] for name in cases}
    for name, files in logs.items():
        asset = assets[name]
        if asset not in replayers:
            replayers[asset] = Replayer(ReplayConfig(asset=asset, physics_dt=ns.physics_dt, bootstrap=ns.bootstrap,
                                                     segment_s=0.8))  # fmt: skip
        replayer = replayers[asset]
        t0 = time.perf_counter()
        analysis = analyse_flight(read_flight(files["tlog"]), replayer)
        write_flight_report(analysis, out / name)
        truth = cases[name]
        summary = analysis.summary()
        result["simulated"][name] = {
            "truth": {**dataclasses.asdict(truth), "extra_delay_s": truth.delay_periods * replayer.sim.control_dt},
            "identified": [{k: e[k] for k in ("output", "name", "parameters", "intervals", "error_before",
                                              "error_after")} for e in summary["effects"]],
            "one_step": summary["one_step"], "multi_step": summary["multi_step"],
            "wall_s": time.perf_counter() - t0,
        }  # fmt: skip
        print(f"{name}: {[(e['output'], e['name'], e['parameters'], e['intervals']) for e in summary['effects']]}")
    (out / "demo.json").write_text(json.dumps(result, indent=2, default=float))
    print(f"wrote {out / 'demo.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
