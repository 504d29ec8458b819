"""Close the loop (issue 7 §6): evaluate one controller on the nominal model and on the model corrected by
scripts/sysid.py, at the same pack voltage; writes OUT/loop.json and OUT/loop.md.

    python scripts/sysid.py ../shared/data/bench/strawson --out runs/sysid/bench --asset assets/doublebee/doublebee.usda
    python scripts/sysid_loop.py --controller decoupled --sysid-dir runs/sysid/bench --supply-voltage 10.8 \\
        --terrain single_stair --worlds 4 --episodes 8 --device cpu --seed 0 --out runs/sysid_loop/decoupled_10v8

Nominal: the asset the override layer sits on (the shipped asset, the PWM-only rotor model: its thrust and
power voltage exponents are 0, so the pack voltage changes nothing). Corrected: the override layer
scripts/sysid.py wrote (SYSID_DIR/asset_edits.json names it), which adds thrust ∝ (V/V_ref)^a and electrical
power ∝ (V/V_ref)^b at a fixed PWM. Both runs use the same controller, seed, worlds, episodes, terrain and
domain randomisation and the same pack voltage, so they differ only in the identified effect. Each is a full
scripts/evaluate.py run (OUT/nominal, OUT/corrected: summary.json and summary.png).

--supply-voltage takes a voltage [V] or a pack state: ``loaded`` (3.6 V a cell, the default) or ``full`` (4.2 V a
cell), times the robot's cell count (6S on the paper's robot: 21.6 / 25.2 V; 3S on the 5-inch: 10.8 / 12.6 V).
Exit status 0 after both evaluations, 2 on bad arguments (the message says which).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import shlex
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from dbee.tasks.stair import TERRAINS

from dbee.evaluate_process import run_evaluate
from dbee.evaluation import write_json_atomic
from dbee.provenance import git_commit

# [V] pack voltages of the 3S LiPo the bench reference (V_ref = 11.11 V, the 3S sweeps' idle voltage) belongs to:
# "loaded": 3.6 V/cell, a 3S pack under load late in a flight (the bench's 3S sweeps sag from 11.11 V at idle
# to a median 10.34 V at full throttle, so a flying pack sits a little below V_ref most of the time);
# "full": 4.2 V/cell, a freshly charged pack (above V_ref: more thrust and power at the same PWM).
# [V per cell] named pack states; the cell count is the robot's (its rotors' reference voltage at 3.7 V a cell,
# dbee.deploy.vehicle_backend.cells_for_voltage): 3S on the 5-inch robot, 6S on the paper's.
PACK_CELL_VOLTAGES = {"loaded": 3.6, "full": 4.2}
PACK_REASONS = {
    "loaded": "LiPo at 3.6 V/cell, under load late in a flight",
    "full": "LiPo at 4.2 V/cell, freshly charged",
}
DEFAULT_PACK = "loaded"
CASES = ("nominal", "corrected")
# Summary keys compared between the two models, with their units.
METRICS = {
    "success_rate": "-",
    "energy_j_mean": "J",
    "success_energy_j_mean": "J",
    "power_w_mean": "W",
    "success_power_w_mean": "W",
    "time_to_goal_s_mean": "s",
    "duration_s_mean": "s",
}
LABELS = {
    "success_rate": "success rate",
    "energy_j_mean": "mean energy per episode",
    "success_energy_j_mean": "energy of successful episodes",
    "power_w_mean": "mean power",
    "success_power_w_mean": "mean power of successful episodes",
    "time_to_goal_s_mean": "time to goal",
    "duration_s_mean": "episode duration",
}


@dataclass(frozen=True)
class LoopArgs:
    """The command line; the evaluation flags mean what they mean in scripts/evaluate.py."""

    sysid_dir: Path
    out: Path
    controller: str = "decoupled"
    decoupled_preset: int = 1
    supply_voltage: float | str = DEFAULT_PACK  # [V], or a PACK_CELL_VOLTAGES state resolved on the robot's pack
    terrain: str = "single_stair"
    stair_height: float = 0.10  # [m]
    worlds: int = 4
    episodes: int = 8
    episode_length: float = 20.0  # [s]
    goal_distance: float | None = None  # [m]
    randomization: float = 0.2  # [-]
    device: str = "cpu"
    seed: int = 0
    quiet: bool = False


def pack_voltage(text: str) -> float | str:
    """A voltage [V] from ``text``, or a pack state of PACK_CELL_VOLTAGES (resolved once the robot is known)."""
    if text in PACK_CELL_VOLTAGES:
        return text
    try:
        return float(text)
    except ValueError:
        states = ", ".join(f"{k} ({v} V a cell)" for k, v in PACK_CELL_VOLTAGES.items())
        raise argparse.ArgumentTypeError(f"{text!r}: give a voltage in V or one of {states}") from None


def resolved_voltage(args: LoopArgs, base: Path) -> tuple[float, str]:
    """The pack voltage [V] every world runs at and the reason recorded with it: a named state times the cell count
    of the robot in ``base`` (from its rotors' reference voltage), or the number given."""
    if not isinstance(args.supply_voltage, str):
        return float(args.supply_voltage), "given on the command line"
    from dbee.asset import load_robot_params, open_stage
    from dbee.deploy.vehicle_backend import cells_for_voltage

    cells = cells_for_voltage(load_robot_params(open_stage(base)).reference_voltage[0])
    state = args.supply_voltage
    return cells * PACK_CELL_VOLTAGES[state], f"{cells}S {PACK_REASONS[state]}"


def parse_args(argv: list[str] | None = None) -> LoopArgs:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = LoopArgs(sysid_dir=Path(), out=Path())
    parser.add_argument("--sysid-dir", type=Path, required=True, help="scripts/sysid.py's --out folder")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--controller", default=d.controller, help="decoupled, random or a TorchScript policy path")
    parser.add_argument("--decoupled-preset", type=int, default=d.decoupled_preset, help="1 or 2")
    parser.add_argument(
        "--supply-voltage", type=pack_voltage, default=d.supply_voltage,
        help=f"[V] pack voltage of every world, or {' / '.join(PACK_CELL_VOLTAGES)} (per cell, times the robot's "
        f"cells); default {DEFAULT_PACK} ({PACK_CELL_VOLTAGES[DEFAULT_PACK]} V a cell)",
    )  # fmt: skip
    parser.add_argument("--terrain", default=d.terrain, help=f"one of {', '.join(TERRAINS)}")
    parser.add_argument("--stair-height", type=float, default=d.stair_height, help="[m] single_stair step")
    parser.add_argument("--worlds", type=int, default=d.worlds, help="parallel worlds")
    parser.add_argument("--episodes", type=int, default=d.episodes, help="finished episodes per model")
    parser.add_argument("--episode-length", type=float, default=d.episode_length, help="[s] episode timeout")
    parser.add_argument("--goal-distance", type=float, default=d.goal_distance, help="[m] fixed goal distance")
    parser.add_argument("--randomization", type=float, default=d.randomization, help="[-] domain randomisation")
    parser.add_argument("--device", default=d.device, help="cpu or cuda")
    parser.add_argument("--seed", type=int, default=d.seed, help="the same for both models")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    return LoopArgs(**vars(parser.parse_args(argv)))


def command_line(args: LoopArgs) -> str:
    """The command that repeats this comparison."""
    parts = ["python", "scripts/sysid_loop.py"]
    for key, value in asdict(args).items():
        flag = f"--{key.replace('_', '-')}"
        if isinstance(value, bool):
            parts += [flag] if value else []
        elif value is not None:
            parts += [flag, str(value)]
    return shlex.join(parts)


class LoopError(ValueError):
    """Bad arguments or a sysid folder that cannot be used; the message names the fix."""


def corrected_model(sysid_dir: Path) -> tuple[Path, Path]:
    """The override layer scripts/sysid.py wrote into ``sysid_dir`` and the asset it sits on (the nominal)."""
    edits_path = sysid_dir / "asset_edits.json"
    if not edits_path.is_file():
        raise LoopError(
            f"--sysid-dir {sysid_dir}: no asset_edits.json; run scripts/sysid.py DATA --out {sysid_dir} "
            "--asset assets/doublebee/doublebee.usda first"
        )
    edits = json.loads(edits_path.read_text())
    written = edits.get("written_override")
    if not written:
        missing = edits.get("missing_attributes") or []
        why = f"the asset lacks {', '.join(missing)}" if missing else "it identified no effect to store"
        raise LoopError(f"--sysid-dir {sysid_dir}: scripts/sysid.py wrote no override layer ({why})")
    override = sysid_dir / Path(written).name  # the folder may have moved since sysid.py wrote it
    if not override.is_file():
        override = Path(written)
    if not override.is_file():
        raise LoopError(f"--sysid-dir {sysid_dir}: the override layer {written} is missing; rerun scripts/sysid.py")
    from pxr import Sdf  # heavy; only once the arguments are good

    layer = Sdf.Layer.FindOrOpen(str(override))
    if layer is None or not layer.subLayerPaths:
        raise LoopError(f"{override}: not an override layer over a base asset (no subLayers)")
    base = (override.parent / layer.subLayerPaths[0]).resolve()
    if not base.is_file():
        raise LoopError(f"{override}: its base asset {base} is missing; rerun scripts/sysid.py with --asset")
    return override.resolve(), base


def check(args: LoopArgs) -> str | None:
    """The first problem with ``args`` that scripts/evaluate.py would not report, or None."""
    if not isinstance(args.supply_voltage, str) and not (
        math.isfinite(args.supply_voltage) and args.supply_voltage > 0.0
    ):
        return f"--supply-voltage {args.supply_voltage}: must be a positive, finite voltage in V"
    if not args.sysid_dir.is_dir():
        return f"--sysid-dir {args.sysid_dir}: no such folder (scripts/sysid.py's --out)"
    return None


def evaluate_args(args: LoopArgs, case: str, asset: Path) -> dict:
    """scripts/evaluate.py's settings for one of the two runs."""
    return dict(
        controller=args.controller, terrain=args.terrain, worlds=args.worlds, episodes=args.episodes,
        device=args.device, seed=args.seed, out=args.out / case, goal_distance=args.goal_distance,
        randomization=args.randomization, episode_length=args.episode_length, stair_height=args.stair_height,
        decoupled_preset=args.decoupled_preset, asset=asset, supply_voltage=args.supply_voltage, quiet=args.quiet,
    )  # fmt: skip


def row(summary: dict) -> dict:
    """The compared metrics of one evaluation summary, its failures and the model it ran on."""
    out = {key: summary.get(key) for key in METRICS}
    out.update(episodes=summary["episodes"], failures=summary["failures"], model=summary["config"]["model"])
    return out


def differences(nominal: dict, corrected: dict) -> tuple[dict, dict]:
    """corrected - nominal per metric, and the same relative to nominal [-]; None where either is missing."""
    absolute, relative = {}, {}
    for key in METRICS:
        a, b = nominal.get(key), corrected.get(key)
        absolute[key] = b - a if a is not None and b is not None else None
        relative[key] = (b - a) / abs(a) if a is not None and b is not None and a != 0.0 else None
    return absolute, relative


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "–"
    return f"{100.0 * value:.1f} %" if unit == "-" else f"{value:.2f} {unit}"


def _fmt_delta(value: float | None, rel: float | None, unit: str) -> str:
    if value is None:
        return "–"
    text = f"{100.0 * value:+.1f} pp" if unit == "-" else f"{value:+.2f} {unit}"
    return text + (f" ({100.0 * rel:+.1f} %)" if rel is not None and unit != "-" else "")


def markdown(loop: dict) -> str:
    """loop.md from loop.json's content."""
    effect, rows = loop["effect"], loop["rows"]
    v = loop["supply_voltage_v"]
    lines = [
        "# Closing the loop: nominal vs corrected model",
        "",
        f"Controller: `{loop['controller']}` on `{loop['settings']['terrain']}`, {loop['settings']['episodes']} "
        f"episodes per model in {loop['settings']['worlds']} worlds, seed {loop['settings']['seed']}, domain "
        f"randomisation {loop['settings']['randomization']}, device {loop['settings']['device']}.",
        "",
        f"Pack voltage: **{v:.2f} V** in every world ({loop['supply_voltage_reason']}).",
        "",
        f"- nominal: `{loop['nominal_asset']}` (PWM-only rotors: thrust and power do not depend on the voltage)",
        f"- corrected: `{loop['corrected_asset']}` (scripts/sysid.py's override layer): thrust ∝ "
        f"(V/V_ref)^{effect['thrust_voltage_exponent']:.4g}, power ∝ (V/V_ref)^{effect['power_voltage_exponent']:.4g},"
        f" V_ref = {effect['reference_voltage_v']:.4g} V; at {v:.2f} V a fixed PWM gives "
        f"{effect['thrust_factor']:.4f} x the thrust and {effect['power_factor']:.4f} x the power",
        "",
        "| metric | nominal | corrected | corrected - nominal |",
        "|---|---|---|---|",
    ]
    for key, unit in METRICS.items():
        a, b = rows["nominal"][key], rows["corrected"][key]
        delta = _fmt_delta(loop["difference"][key], loop["relative_difference"][key], unit)
        lines.append(f"| {LABELS[key]} | {_fmt(a, unit)} | {_fmt(b, unit)} | {delta} |")
    lines += ["", "Failures (episodes):", "", "| mode | nominal | corrected |", "|---|---|---|"]
    for mode in rows["nominal"]["failures"]:
        lines.append(f"| {mode} | {rows['nominal']['failures'][mode]} | {rows['corrected']['failures'][mode]} |")
    lines += [
        "",
        "Energies are per episode, from the model's electrical power; a successful episode ends at the goal. With "
        "few episodes a success-rate difference of one episode is "
        f"{100.0 / max(loop['settings']['episodes'], 1):.0f} pp: read small differences as noise.",
        "",
        f"Repeat: `{loop['command_line']}`",
        "",
    ]
    return "\n".join(lines)


def main(args: LoopArgs) -> int:
    """Evaluate both models; 0 when loop.json and loop.md were written, 2 on bad arguments."""
    problem = check(args)
    if problem is None:
        try:
            override, base = corrected_model(args.sysid_dir)
        except LoopError as exc:
            problem = str(exc)
    if problem is not None:
        print(f"sysid_loop.py: error: {problem}", file=sys.stderr)
        return 2
    volts, reason = resolved_voltage(args, base)
    args = dataclasses.replace(args, supply_voltage=volts)
    # The override carries the base's stage metadata (dbee.asset.write_override), and evaluate.py refuses a
    # layer that opens Y-up or in centimetres: it is evaluated as written.
    summaries = {}
    for case, asset in zip(CASES, (base, override), strict=True):
        status = run_evaluate(evaluate_args(args, case, asset))  # scripts/evaluate.py, a process
        if status != 0:
            return status
        summaries[case] = json.loads((args.out / case / "summary.json").read_text())
    rows = {case: row(summaries[case]) for case in CASES}
    model = rows["corrected"]["model"]
    if any(rows["nominal"]["model"][k][i] != 0.0 for k in ("thrust_voltage_exponent", "power_voltage_exponent")
           for i in range(2)):  # fmt: skip
        print(f"sysid_loop.py: warning: the nominal asset {base} already has a voltage effect", file=sys.stderr)
    absolute, relative = differences(rows["nominal"], rows["corrected"])
    loop = {
        "controller": args.controller if args.controller != "decoupled" else f"decoupled {args.decoupled_preset}",
        "supply_voltage_v": args.supply_voltage,
        "supply_voltage_reason": reason,
        "nominal_asset": str(base),
        "corrected_asset": str(override),
        "sysid_dir": str(args.sysid_dir.resolve()),
        "effect": {
            "reference_voltage_v": model["reference_voltage_v"][0],
            "thrust_voltage_exponent": model["thrust_voltage_exponent"][0],
            "power_voltage_exponent": model["power_voltage_exponent"][0],
            "thrust_factor": model["thrust_factor"][0],
            "power_factor": model["power_factor"][0],
        },
        "settings": {k: v for k, v in asdict(args).items() if k not in ("sysid_dir", "out", "quiet")},
        "rows": rows,
        "difference": absolute,
        "relative_difference": relative,
        "summaries": {case: str(args.out / case / "summary.json") for case in CASES},
        "command_line": command_line(args),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "git_commit": git_commit(),
    }
    write_json_atomic(args.out / "loop.json", loop)
    (args.out / "loop.md").write_text(markdown(json.loads((args.out / "loop.json").read_text())))
    n, c = rows["nominal"], rows["corrected"]
    print(
        f"at {args.supply_voltage:.2f} V: success {n['success_rate']:.2f} -> {c['success_rate']:.2f}, energy "
        f"{_fmt(n['energy_j_mean'], 'J')} -> {_fmt(c['energy_j_mean'], 'J')}; wrote {args.out / 'loop.json'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(parse_args()))
