"""Identify what the declared model misses from measured data, and write a report.

    python scripts/sysid.py ../shared/data/bench/strawson --out runs/sysid_bench
    python scripts/sysid.py ../shared/data/bench/strawson --out runs/sysid_bench --asset assets/doublebee/doublebee.usda

PATH is a thrust-stand .csv (analysed with its siblings of the same motor/prop at other packs), a directory of
them (one bench data set: the declared PWM-only model fitted on --fit-pack sweeps, the residual of the
--test-pack sweeps screened and explained), or a flight log (.tlog / .bin). An export is recognised by its
columns (an RCbenchmark export's, under any name); its motor, prop and pack come from --motor/--prop/--pack,
a sidecar <stem>.json ({"motor": "c", "prop": "4", "pack": "11"}) or the name <motor><prop>_<pack>.csv.
Writes DIR/report.md, DIR/summary.json, PNG plots and, with --asset, DIR/asset_edits.json (write_override edits format).
Exit status: 0 done, 2 bad input. A flight log is replayed through the simulator (dbee.sysid.replay:
one-step and multi-step errors, regimes), identified on thrust and power, and replayed again with the effect.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from dbee.sysid.bench import BenchError, analyse_bench
from dbee.sysid.report import write_report

FLIGHT_SUFFIXES = (".tlog", ".bin")


@dataclass(frozen=True)
class Args:
    path: Path
    out: Path
    asset: Path | None = None
    fit_pack: str = "11"
    test_pack: str = "7"
    bootstrap: int = 200
    seed: int = 0
    physics_dt: float = 1.0e-3  # [s] replay simulator step for flight logs (the logs' simulator's)
    motor: str | None = None  # what a single thrust-stand export measured (else its sidecar or file name)
    prop: str | None = None
    pack: str | None = None


def main(args: Args) -> int:
    path = Path(args.path)
    if not path.exists():
        print(
            f"error: {path}: not found; give a .tlog, .bin, thrust-stand .csv or a directory of .csv", file=sys.stderr
        )
        return 2
    if path.suffix.lower() in FLIGHT_SUFFIXES:
        return flight(path, args)
    if not (path.is_dir() or path.suffix.lower() == ".csv"):
        print(f"error: {path}: unsupported input; give a .tlog, .bin, thrust-stand .csv or a directory of .csv",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.asset is not None and not Path(args.asset).is_file():
        print(f"error: --asset {args.asset}: file not found; give the base asset, e.g. assets/doublebee/doublebee.usda",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        analysis = analyse_bench(path, fit_pack=args.fit_pack, test_pack=args.test_pack, bootstrap=args.bootstrap,
                                 seed=args.seed, motor=args.motor, prop=args.prop, pack=args.pack)  # fmt: skip
    except BenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    written = write_report(analysis, args.out, args.asset)
    for effect in analysis.effects:
        ((name, value),) = effect.parameters.items()
        lo, hi = effect.intervals[name]
        print(f"{effect.output}: {effect.name} {name} = {value:.4g} [{lo:.4g}, {hi:.4g}]; held-out RMSE "
              f"{effect.error_before:.4g} -> {effect.error_after:.4g}")  # fmt: skip
    if not analysis.effects:
        print("no effect proposed")
    print(f"wrote {written['report']} and {len(written) - 1} more file(s) in {args.out}")
    return 0


def flight_report(analysis, out: Path, asset: Path | None = None) -> dict[str, Path]:
    """Write ``out``/report.md, summary.json, plots and (with ``asset``) asset_edits.json for a
    :class:`dbee.sysid.analysis.FlightAnalysis` (:func:`dbee.sysid.report.write_flight_report`)."""
    from dbee.sysid.report import write_flight_report

    return write_flight_report(analysis, out, asset)


def flight(path: Path, args: Args) -> int:
    from dbee.sysid.analysis import analyse_log
    from dbee.sysid.flight import ReplayError
    from dbee.sysid.logs import LogError
    from dbee.sysid.replay import ReplayConfig

    if args.asset is not None and not Path(args.asset).is_file():
        print(f"error: --asset {args.asset}: file not found; give the asset the log is replayed on, e.g. "
              "assets/doublebee/doublebee.usda", file=sys.stderr)  # fmt: skip
        return 2
    try:
        config = ReplayConfig(asset=args.asset or ReplayConfig().asset, physics_dt=args.physics_dt,
                              bootstrap=args.bootstrap, seed=args.seed)  # fmt: skip
        analysis = analyse_log(path, config)
    except (ReplayError, LogError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    written = flight_report(analysis, args.out, args.asset)
    for e in analysis.summary()["effects"]:
        print(f"{e['output']}: {e['name']} {e['parameters']} {e['intervals']}; held-out RMSE "
              f"{e['error_before']:.4g} -> {e['error_after']:.4g}")  # fmt: skip
    if not analysis.summary()["effects"]:
        print("no effect proposed")
    print(f"wrote {written['report']} and {len(written) - 1} more file(s) in {args.out}")
    return 0


def parse(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("path", type=Path, help=".tlog, .bin, thrust-stand .csv or a directory of .csv")
    parser.add_argument("--out", type=Path, required=True, help="report directory (created)")
    parser.add_argument("--asset", type=Path, help="base asset (.usda) to prepare the effect's edits for")
    parser.add_argument("--fit-pack", default="11", help="pack the declared model is fitted on (default 11 = 3S)")
    parser.add_argument("--test-pack", default="7", help="pack the residual is analysed on (default 7 = 2S)")
    parser.add_argument("--bootstrap", type=int, default=200, help="bootstrap replicates for the intervals")
    parser.add_argument("--seed", type=int, default=0, help="random seed (bootstrap, permutations)")
    parser.add_argument("--physics-dt", type=float, default=1.0e-3, help="replay physics step [s] (flight logs)")
    for name, example in (("motor", "c"), ("prop", "4"), ("pack", "11")):
        parser.add_argument(f"--{name}", help=f"{name} a single thrust-stand export measured (e.g. {example}); "
                            "default: its sidecar <stem>.json, else its name <motor><prop>_<pack>.csv")  # fmt: skip
    ns = parser.parse_args(argv)
    if ns.bootstrap < 10:
        parser.error(f"--bootstrap {ns.bootstrap}: need at least 10 replicates for a 95 % interval")
    return Args(ns.path, ns.out, ns.asset, ns.fit_pack, ns.test_pack, ns.bootstrap, ns.seed, ns.physics_dt,
                ns.motor, ns.prop, ns.pack)  # fmt: skip


if __name__ == "__main__":
    sys.exit(main(parse()))
