"""Write what identification found: ``report.md``, ``summary.json``, plots and (optionally) the asset edits.

Every file is written to a temporary name beside its target and moved into place with ``os.replace``, so a
reader never sees half a report. ``summary.json`` holds ``effects`` (each: name, output, parameters,
intervals, error_before, error_after: pooled held-out RMSE in ``error_unit``) and ``unexplained``.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from dbee.atomic import replaced_atomically
from dbee.sysid.bench import PACKS, SCREENED, BenchAnalysis
from dbee.sysid.identify import Identification

# Attributes the kernel term needs; not in dbee.asset.ATTRIBUTES yet (see asset_edits()).
VOLTAGE_ATTRIBUTES = {
    "thrust": ("dbee:rotor:thrustVoltageExponent", "-", "thrust at fixed PWM ∝ (V/V_ref)^a"),
    "power": ("dbee:rotor:powerVoltageExponent", "-", "electrical power at fixed PWM ∝ (V/V_ref)^b"),
}
REFERENCE_ATTRIBUTE = ("dbee:rotor:referenceVoltage", "V", "supply voltage V_ref the rotor polynomials hold at")
KERNEL_TERM = (
    "thrust = poly_T(x) * (V / V_ref)^a and power = poly_P(x) * (V / V_ref)^b, x = (pwm - 1500 us)/500 us, "
    "V the supply voltage [V] (battery model or logged), V_ref = dbee:rotor:referenceVoltage"
)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file beside it, then os.replace)."""
    with replaced_atomically(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_figure(path: Path, figure: Figure) -> None:
    with replaced_atomically(path) as tmp:
        figure.savefig(tmp, format="png", dpi=110)


def _outputs(analysis: BenchAnalysis) -> dict:
    data = {"thrust": analysis.data.thrust, "power": analysis.data.power}
    out = {}
    for name, ident in analysis.results.items():
        d = data[name]
        out[name] = {
            "unit": ident.unit,
            "rows": d.n,
            "heldout_rmse_before": float(np.sqrt(np.mean((d.measured - ident.heldout_before) ** 2))),
            "heldout_rmse_after": float(np.sqrt(np.mean((d.measured - ident.heldout_after) ** 2))),
            "per_group": {g: {"before": b, "after": a} for g, (b, a) in ident.per_group.items()},
            "screening_before": ident.screening_before.to_dict(),
            "screening_after": ident.screening_after.to_dict(),
            "candidates": [c.__dict__ for c in ident.candidates],
            "skipped_candidates": ident.skipped,
        }
    return out


def summary(analysis: BenchAnalysis) -> dict:
    """The JSON summary of a bench analysis (see the module docstring for the required keys)."""
    data = analysis.data
    return {
        "source": str(analysis.source),
        "kind": "bench",
        "declared_model": f"dbee.calibration.fit_rotor: degree-4 thrust(pwm), power(pwm) per motor/prop on "
        f"{PACKS.get(data.fit_pack, data.fit_pack)} sweeps",
        "fit_pack": data.fit_pack,
        "test_pack": data.test_pack,
        "heldout": analysis.heldout,
        "effects": [e.to_dict(r.unit) for r in analysis.results.values() for e in r.effects],
        "unexplained": [{"output": r.output, **u} for r in analysis.results.values() for u in r.unexplained],
        "outputs": _outputs(analysis),
        "excluded": data.excluded,
    }


def _fmt(value: float) -> str:
    return f"{value:.4g}"


def _identification_md(ident: Identification) -> list[str]:
    u = ident.unit
    lines = [f"### {ident.output} [{u}]", ""]
    if ident.effects:
        lines += ["| effect | parameter | value | 95 % interval | held-out RMSE before | after | BIC drop |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for e in ident.effects:
            for p, v in e.parameters.items():
                lo, hi = e.intervals[p]
                lines.append(
                    f"| {e.name} | {p} [{e.units[p]}] | {_fmt(v)} | [{_fmt(lo)}, {_fmt(hi)}] | "
                    f"{_fmt(e.error_before)} {u} | {_fmt(e.error_after)} {u} | {e.bic_drop:.0f} |"
                )
    else:
        lines.append("No effect proposed: no candidate passed BIC, the held-out check and the physical bounds.")
    lines += ["", "Candidates tried (step, candidate, estimate, BIC drop, held-out RMSE before -> after, verdict):", ""]
    for c in ident.candidates:
        est = ", ".join(f"{k}={_fmt(v)}" for k, v in c.parameters.items())
        lines.append(
            f"- step {c.step}: `{c.key}` {est}; BIC drop {c.bic_drop:.1f}; "
            f"{_fmt(c.heldout_before)} -> {_fmt(c.heldout_after)} {u}; **{c.verdict}**"
        )
    for key, missing in ident.skipped.items():
        lines.append(f"- `{key}` not tried: the data has no column(s) {missing}")
    lines += ["", "Screening of the residual (before: declared model; after: held-out prediction of the final model):",
              "", "| | RMSE | mean | Ljung–Box Q (dof) | p | " + " | ".join(
                  f"{name}: held-out R² (p)" for name in [s.name for s in ident.screening_before.scores]) + " |",
              "|---" * (5 + len(ident.screening_before.scores)) + "|"]  # fmt: skip
    for label, s in (("before", ident.screening_before), ("after", ident.screening_after)):
        scores = {x.name: x for x in s.scores}
        picked = [scores[n.name] for n in ident.screening_before.scores]
        cells = " | ".join(f"{x.heldout_r2:.3f} ({x.p_value:.3f}){' **S**' if x.structured else ''}" for x in picked)
        w = s.whiteness
        lines.append(f"| {label} | {_fmt(s.rmse)} | {_fmt(s.mean)} | {w.q:.1f} ({w.dof}) | {w.p_value:.2g} | {cells} |")
    for label, s in (("before", ident.screening_before), ("after", ident.screening_after)):
        for name, (lags, ccf) in s.cross_correlations.items():
            k = int(np.argmax(np.abs(ccf)))
            lines.append(
                f"\nCross-correlation {label} with {name}: largest |ccf| {abs(ccf[k]):.3f} at lag {lags[k]} "
                f"(white-residual 95 % band ±{s.band:.3f})."
            )
    lines.append("")
    if ident.unexplained:
        names = ", ".join(f"{x['regressor']} (held-out R² {x['heldout_r2']:.3f})" for x in ident.unexplained)
        lines.append(f"**Unexplained:** the remaining residual is still structured in {names}; no candidate of the "
                     "library explains it (their held-out error does not drop enough, see above).")  # fmt: skip
    else:
        lines.append("Remaining residual: no regressor carries significant held-out structure.")
    return lines + [""]


def report_markdown(analysis: BenchAnalysis, plots: list[str], asset: dict | None) -> str:
    data = analysis.data
    lines = [
        "# System identification: thrust-stand data", "",
        f"Source: `{analysis.source}`. Declared model: dbee.calibration's PWM-only degree-4 polynomials fitted per "
        f"motor/prop on the {PACKS.get(data.fit_pack, data.fit_pack)} sweeps ({len(data.calibrations)} combo(s)); "
        f"identification on the {PACKS.get(data.test_pack, data.test_pack)} sweeps ({data.thrust.n} rows). "
        f"Held-out: {analysis.heldout}; intervals: bootstrap over sweeps (runs), 95 % percentile. "
        "Screened regressors: " + ", ".join(SCREENED) + ".", "",
        "## Error per held-out motor (RMSE)", "",
        "| motor | thrust before [N] | thrust after [N] | power before [W] | power after [W] |",
        "|---|---|---|---|---|",
    ]  # fmt: skip
    thrust, power = analysis.results["thrust"].per_group, analysis.results["power"].per_group
    for g in sorted(thrust):
        lines.append(
            f"| {g} | {_fmt(thrust[g][0])} | {_fmt(thrust[g][1])} | {_fmt(power[g][0])} | {_fmt(power[g][1])} |"
        )
    lines += ["", "## Effects, candidates and screening", ""]
    for ident in analysis.results.values():
        lines += _identification_md(ident)
    lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    if asset is not None:
        lines += ["## Asset", "", f"Edits for `{asset['base']}` (override format of dbee.asset.write_override):", ""]
        lines += [f"- `{k}` = {v}" for k, v in asset["edits"].items()]
        if not asset["edits"]:
            lines.append("No supply-voltage effect identified: nothing to store in the asset.")
        elif asset["missing_attributes"]:
            missing = ", ".join(asset["missing_attributes"])
            lines += ["", f"Not written: the asset has no attribute(s) {missing} yet (they need an entry in "
                      f"dbee.asset.ATTRIBUTES and the kernel term: {KERNEL_TERM})."]  # fmt: skip
        else:
            lines += ["", f"Written as override layer `{asset['written_override']}`."]
        lines.append("")
    if data.excluded:
        lines += ["## Rows and runs left out", ""] + [f"- {x}" for x in data.excluded] + [""]
    return "\n".join(lines)


def plot_files(analysis: BenchAnalysis, out: Path) -> list[str]:
    """residual_vs_voltage.png, predicted_vs_measured.png, residual_vs_pwm.png (held-out predictions)."""
    data = analysis.data
    sets = [("thrust", data.thrust), ("power", data.power)]
    fig = Figure(figsize=(11, 4.2))
    for i, (name, d) in enumerate(sets):
        ident, ax = analysis.results[name], fig.add_subplot(1, 2, i + 1)
        ax.scatter(
            data.in_sample["voltage"],
            data.in_sample[name],
            s=6,
            c="0.6",
            label=f"pack {data.fit_pack}: fit rows, in-sample",
        )
        ax.scatter(
            d.columns["voltage"],
            d.measured - ident.heldout_before,
            s=6,
            c="tab:red",
            label=f"pack {data.test_pack}: declared",
        )
        ax.scatter(
            d.columns["voltage"],
            d.measured - ident.heldout_after,
            s=6,
            c="tab:blue",
            label=f"pack {data.test_pack}: with effects (held-out)",
        )
        ax.axhline(0.0, c="k", lw=0.6)
        ax.set(xlabel="supply voltage [V]", ylabel=f"{name} residual [{d.unit}]", title=f"{name}: measured - model")
        ax.legend(fontsize=8)
    fig.tight_layout()
    write_figure(out / "residual_vs_voltage.png", fig)
    fig = Figure(figsize=(11, 4.2))
    for i, (name, d) in enumerate(sets):
        ident, ax = analysis.results[name], fig.add_subplot(1, 2, i + 1)
        ax.scatter(d.measured, ident.heldout_before, s=6, c="tab:red", label="declared (PWM only)")
        ax.scatter(d.measured, ident.heldout_after, s=6, c="tab:blue", label="with effects (held-out)")
        top = float(max(d.measured.max(), ident.heldout_before.max()))
        ax.plot([0, top], [0, top], c="k", lw=0.6)
        ax.set(xlabel=f"measured {name} [{d.unit}]", ylabel=f"predicted [{d.unit}]", title=name)
        ax.legend(fontsize=8)
    fig.tight_layout()
    write_figure(out / "predicted_vs_measured.png", fig)
    fig = Figure(figsize=(11, 4.2))
    for i, (name, d) in enumerate(sets):
        ident, ax = analysis.results[name], fig.add_subplot(1, 2, i + 1)
        ax.scatter(d.columns["pwm"], d.measured - ident.heldout_after, s=6, c="tab:blue")
        score = {s.name: s for s in ident.screening_after.scores}["pwm"]
        ax.plot(score.centers, score.means, "k.-", label=f"bin means, held-out R² {score.heldout_r2:.2f}")
        ax.set(xlabel="PWM [µs]", ylabel=f"{name} residual after [{d.unit}]", title=f"{name}: what is left")
        ax.legend(fontsize=8)
    fig.tight_layout()
    write_figure(out / "residual_vs_pwm.png", fig)
    return ["residual_vs_voltage.png", "predicted_vs_measured.png", "residual_vs_pwm.png"]


def asset_edits(analysis: BenchAnalysis, asset_path: Path) -> dict:
    """Edits storing the voltage effect on both arms, and whether the asset can take them yet.

    V_ref is the voltage the asset's rotor polynomials were fitted at, read from its calibrationSource.
    """
    from dbee.asset import list_parameters, open_stage  # pxr is heavy; only --asset needs it

    stage = open_stage(asset_path)
    entries = list_parameters(stage)
    present = {e.attribute for e in entries}
    source = next((str(e.value) for e in entries if e.attribute == "dbee:rotor:calibrationSource"), "")
    match = re.search(r"at ([0-9.]+) V", source)
    reference = (
        float(match.group(1)) if match else float(np.median([c.voltage for c in analysis.data.calibrations.values()]))
    )
    edits, specs = {}, []
    exponents = {e.output: e.parameters["exponent"] for e in analysis.effects if e.name == "supply_voltage"}
    for output, value in exponents.items():
        name, unit, doc = VOLTAGE_ATTRIBUTES[output]
        specs.append({"name": name, "prim": "arm", "type_name": "Double", "unit": unit, "doc": doc})
        for arm in ("left_arm", "right_arm"):
            edits[f"{arm}.{name}"] = f"{value:.6g}"
    if exponents:
        name, unit, doc = REFERENCE_ATTRIBUTE
        specs.append({"name": name, "prim": "arm", "type_name": "Double", "unit": unit, "doc": doc})
        for arm in ("left_arm", "right_arm"):
            edits[f"{arm}.{name}"] = f"{reference:.6g}"
    missing = sorted({s["name"] for s in specs} - present)
    return {
        "base": str(asset_path),
        "edits": edits,
        "reference_voltage_source": source or "median no-load voltage of the fitted sweeps",
        "attribute_specs": specs,
        "missing_attributes": missing,
        "kernel_term": KERNEL_TERM,
        "written_override": None,
    }


def _write_asset_edits(edits: dict, asset: str | Path, out: Path, written: dict[str, Path]) -> dict:
    """Write ``out/asset_edits.json`` and, when every edit has its attribute, the override layer
    ``<asset stem>_sysid.usda``; records both in ``written`` and returns ``edits``."""
    if edits["edits"] and not edits["missing_attributes"]:
        from dbee.asset import write_override

        target = out / f"{Path(asset).stem}_sysid.usda"
        write_override(asset, edits["edits"], target)
        edits["written_override"], written["override"] = str(target), target
    write_text(out / "asset_edits.json", json.dumps(edits, indent=2) + "\n")
    written["asset_edits"] = out / "asset_edits.json"
    return edits


def write_report(analysis: BenchAnalysis, out: str | Path, asset: str | Path | None = None) -> dict[str, Path]:
    """Write report.md, summary.json, the plots and (with ``asset``) asset_edits.json into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plots = plot_files(analysis, out)
    written = {p: out / p for p in plots}
    edits = None if asset is None else _write_asset_edits(asset_edits(analysis, Path(asset)), asset, out, written)
    write_text(out / "summary.json", json.dumps(summary(analysis), indent=2) + "\n")
    write_text(out / "report.md", report_markdown(analysis, plots, edits))
    written["summary"], written["report"] = out / "summary.json", out / "report.md"
    return written


# -------------------------------------------------------------------------------------------------------
# flight logs (dbee.sysid.analysis.FlightAnalysis)

# Kernel terms of a flight analysis (FlightAnalysis.model keys) -> the asset attribute on both arms holding them,
# its unit and how its value follows from the term and the declared (nominal) value.
FLIGHT_TERMS = {
    "thrust_exponent": ("dbee:rotor:thrustVoltageExponent", "-", "the identified exponent"),
    "power_exponent": ("dbee:rotor:powerVoltageExponent", "-", "the identified exponent"),
    "extra_delay": ("dbee:rotor:commandDelay", "s", "declared delay + identified extra delay"),
    "time_constant": ("dbee:rotor:timeConstant", "s", "the identified total time constant"),
    "ground_effect_radius": ("dbee:rotor:groundEffectRadius", "m", "the identified effective rotor radius"),
    "drag_torque_coefficient": ("dbee:rotor:dragTorqueCoefficient", "m", "the identified drag torque per thrust"),
    "rolling_resistance": ("dbee:wheel:rollingResistance", "-", "the identified rolling-resistance coefficient"),
    "torque_speed_slope": ("dbee:wheel:torqueSpeedSlope", "N*m*s/rad", "the identified back-EMF torque-speed slope"),
}
# Prims holding each term (dbee.asset's prim names, as write_override addresses them); the default: both arms.
TERM_PRIMS = {term: ("left_wheel_joint", "right_wheel_joint") for term in ("rolling_resistance", "torque_speed_slope")}
REGIME_COLOURS = {"ground": "tab:brown", "climbing": "tab:green", "airborne": "tab:purple"}


def flight_asset_edits(analysis, asset_path: Path) -> dict:
    """Edits (``write_override`` format: ``PRIM.ATTR`` -> value text, both arms) storing the kernel terms a
    :class:`dbee.sysid.analysis.FlightAnalysis` switched on, and what cannot be stored.

    A total rotor command delay [s] longer than one control period is not storable: the asset's
    ``dbee:rotor:commandDelay`` is the kernel's sub-period delay, validated to [0, 1 / dbee:control:rate] s
    (dbee.asset.validate_stage); replay applies the whole periods by shifting the logged command, which the
    simulator has no asset term for. Such a term is listed under ``not_storable`` with the reason.
    """
    from dbee.asset import OPTIONAL_ATTRIBUTES, list_parameters, open_stage  # pxr is heavy; only --asset needs it

    stage = open_stage(asset_path)
    # Optional attributes (an effect the base asset leaves off, e.g. dbee:rotor:groundEffectRadius) are
    # authored by the override itself (dbee.asset.write_override): never "missing".
    present = {e.attribute for e in list_parameters(stage)} | {spec.name for spec, _ in OPTIONAL_ATTRIBUTES}
    nominal = {"extra_delay": analysis.nominal.get("rotor_delay", 0.0)}
    period = analysis.nominal.get("control_period", math.inf)
    edits, specs, not_storable, values = {}, [], [], {}
    for term, identified in analysis.model.items():
        if term not in FLIGHT_TERMS:
            continue
        name, unit, rule = FLIGHT_TERMS[term]
        value = float(identified) + nominal.get(term, 0.0)
        values[name] = value
        if term == "extra_delay" and not 0.0 <= value <= period + 1e-12:
            not_storable.append({"attribute": name, "value": value, "unit": unit, "rule": rule,
                                 "reason": f"{value:.4g} s exceeds one control period ({period:.4g} s), the most "
                                 "the asset's sub-period rotor delay holds; the whole periods need a command-"
                                 "history term the simulator does not have"})  # fmt: skip
            continue
        prims = TERM_PRIMS.get(term, ("left_arm", "right_arm"))
        specs.append({"name": name, "prim": "wheel_joint" if term in TERM_PRIMS else "arm", "unit": unit, "rule": rule})
        for prim in prims:
            edits[f"{prim}.{name}"] = f"{value:.6g}"
        if term == "drag_torque_coefficient":  # the asset's coefficient applies only where the term is on
            switch = "dbee:rotor:dragTorqueEnabled"
            values[switch] = True
            specs.append({"name": switch, "prim": "arm", "unit": "-", "rule": "switched on with the identified k"})
            for arm in ("left_arm", "right_arm"):
                edits[f"{arm}.{switch}"] = "true"
    return {
        "base": str(asset_path),
        "edits": edits,
        "values": values,
        "attribute_specs": specs,
        "missing_attributes": sorted({s["name"] for s in specs} - present),
        "not_storable": not_storable,
        "written_override": None,
    }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def flight_plot_files(analysis, out: Path) -> list[str]:
    """flight_residuals.png (one-step held-out residual before/after against time and supply voltage, coloured
    by regime) and flight_error_per_regime.png (one-step and multi-step RMSE per regime, before vs after)."""
    outputs = [o for o in ("thrust", "power", "yaw_torque", "wheel_force") if o in analysis.data]
    # the drag torque follows T_left - T_right; the rolling resistance the wheel speed (its sign) and load
    against = {"yaw_torque": ("time", "thrust_difference"), "wheel_force": ("wheel_speed", "wheel_normal_load")}
    units = {"time": "s", "voltage": "V", "thrust_difference": "N", "wheel_speed": "rad/s", "wheel_normal_load": "N"}
    written = []
    if outputs:
        fig = Figure(figsize=(11, 3.6 * len(outputs)))
        for i, output in enumerate(outputs):
            d, ident = analysis.data[output], analysis.identifications[output]
            regime = analysis.row_regimes[output]
            for j, column in enumerate(against.get(output, ("time", "voltage"))):
                ax = fig.add_subplot(len(outputs), 2, 2 * i + j + 1)
                x = d.columns[column]
                for g, colour in REGIME_COLOURS.items():
                    m = regime == g
                    if not m.any():
                        continue
                    ax.scatter(x[m], (d.measured - ident.heldout_before)[m], s=5, c=colour, marker="x", alpha=0.6,
                               label=f"{g}: declared")  # fmt: skip
                    ax.scatter(x[m], (d.measured - ident.heldout_after)[m], s=5, c=colour, marker="o",
                               label=f"{g}: with effects (held-out)")  # fmt: skip
                ax.axhline(0.0, c="k", lw=0.6)
                unit = units[column]
                ax.set(xlabel=f"{column} [{unit}]", ylabel=f"{output} residual [{d.unit}]",
                       title=f"{output}: measured - one-step prediction")  # fmt: skip
                ax.legend(fontsize=6, ncol=2)
        fig.tight_layout()
        write_figure(out / "flight_residuals.png", fig)
        written.append("flight_residuals.png")
    panels = [(f"one-step {o} [{v['unit']}]", v["per_regime"]) for o, v in analysis.one_step.items()]
    panels += [(f"multi-step {m} [{v['unit']}]", v["per_regime"]) for m, v in analysis.multi_step.items()]
    if panels:
        fig = Figure(figsize=(3.2 * len(panels), 3.6))
        for i, (title, per) in enumerate(panels):
            ax = fig.add_subplot(1, len(panels), i + 1)
            names = list(per)
            x = np.arange(len(names))
            ax.bar(x - 0.2, [per[g][0] for g in names], 0.4, color="tab:red", label="declared")
            ax.bar(x + 0.2, [per[g][1] for g in names], 0.4, color="tab:blue", label="with effects")
            ax.set_xticks(x, names)
            ax.set(title=title, ylabel="RMSE")
            ax.legend(fontsize=7)
        fig.tight_layout()
        write_figure(out / "flight_error_per_regime.png", fig)
        written.append("flight_error_per_regime.png")
    return written


def flight_markdown(analysis, plots: list[str], asset: dict | None) -> str:
    """report.md of a flight analysis: effects with intervals, errors per regime, plots, asset edits."""
    summary = analysis.summary()
    lines = [f"# System identification: flight log `{analysis.source}`", "",
             f"Rows per regime: {analysis.regime_counts}. Declared model: the asset's kernel terms "
             f"{ {k: round(v, 6) for k, v in analysis.nominal.items()} }.", "", "## Effects", ""]  # fmt: skip
    if summary["effects"]:
        lines += ["| output | effect | parameter | value | 95 % interval | held-out one-step RMSE before | after |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for e in summary["effects"]:
            for p, v in e["parameters"].items():
                lo, hi = e["intervals"][p]
                lines.append(f"| {e['output']} | {e['name']} | {p} | {_fmt(v)} | [{_fmt(lo)}, {_fmt(hi)}] | "
                             f"{_fmt(e['error_before'])} {e['error_unit']} | {_fmt(e['error_after'])} "
                             f"{e['error_unit']} |")  # fmt: skip
    else:
        lines.append("No effect proposed.")
    lines += ["", "## Error per regime, before (declared) and after (with the effects)", "",
              "| error | regime | before | after |", "|---|---|---|---|"]  # fmt: skip
    for o, v in analysis.one_step.items():
        for g, (b, a) in v["per_regime"].items():
            lines.append(f"| one-step {o} (held-out) [{v['unit']}] | {g} | {_fmt(b)} | {_fmt(a)} |")
    for m, v in analysis.multi_step.items():
        for g, (b, a) in v["per_regime"].items():
            lines.append(f"| multi-step {m}, {v['horizon_s']} s windows [{v['unit']}] | {g} | {_fmt(b)} | {_fmt(a)} |")
    lines += [""]
    for ident in analysis.identifications.values():
        lines += _identification_md(ident)
    lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    if asset is not None:
        lines += ["## Asset", "", f"Edits for `{asset['base']}` (override format of dbee.asset.write_override):", ""]
        lines += [f"- `{k}` = {v}" for k, v in asset["edits"].items()] or ["- none: no storable effect identified"]
        for x in asset["not_storable"]:
            lines.append(f"- not stored: `{x['attribute']}` = {x['value']:.6g} {x['unit']}: {x['reason']}")
        if asset["written_override"]:
            lines += ["", f"Written as override layer `{asset['written_override']}`."]
        elif asset["missing_attributes"]:
            lines += ["", f"Not written: the asset lacks {', '.join(asset['missing_attributes'])}."]
        lines.append("")
    lines += ["## Unexplained structure", "", *(f"- {u}" for u in summary["unexplained"] or ["none"]), ""]
    lines += ["## Skipped while reading", "", *(f"- {s}" for s in analysis.skipped or ["nothing"]), ""]
    return "\n".join(lines)


def write_flight_report(analysis, out: str | Path, asset: str | Path | None = None) -> dict[str, Path]:
    """Write report.md, summary.json, the plots and (with ``asset``) asset_edits.json and, when every edit is
    storable in the asset, the override layer ``<asset stem>_sysid.usda`` for a flight analysis."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plots = flight_plot_files(analysis, out)
    written = {p: out / p for p in plots}
    edits = None
    if asset is not None:
        edits = _write_asset_edits(flight_asset_edits(analysis, Path(asset)), asset, out, written)
    write_text(out / "summary.json", json.dumps(analysis.summary(), indent=2, default=float) + "\n")
    write_text(out / "report.md", flight_markdown(analysis, plots, edits))
    written["summary"], written["report"] = out / "summary.json", out / "report.md"
    return written
