"""Identify what the declared model misses from a flight log: effect libraries, datasets, the analysis.

:func:`analyse_flight` (:func:`analyse_log` from a file) replays a :class:`dbee.sysid.flight.Flight` with the
declared model (:class:`dbee.sysid.replay.Replayer`), builds measured against one-step predicted data per output
(:func:`datasets`: thrust and rotor power; yaw torque where the rotor thrusts differ; wheel force where the log
drives), identifies on them the candidates of each output's library (:func:`thrust_library` and the like;
:func:`sensitivity` and :func:`back_emf_candidate` add the simulated basis columns some candidates need) with
:func:`dbee.sysid.identify.identify`, and replays again with what was found switched on: a
:class:`FlightAnalysis` with the one-step and multi-step errors before and after.

The flight table and log-side helpers are :mod:`dbee.sysid.flight`; the simulator side is
:mod:`dbee.sysid.replay`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from dbee.sim import ROTOR
from dbee.sysid.effects import (
    BackEmfTorqueLimit,
    CommandDelay,
    Effect,
    GroundEffect,
    RollingResistance,
    RotorCommandDelay,
    RotorDragTorque,
    RotorLag,
    RotorTimeConstant,
    SupplyVoltage,
)
from dbee.sysid.flight import (
    REGIMES,
    Flight,
    ReplayError,
    drives,
    encoder_speed,
    fused_state,
    read_flight,
    rolling_speed,
    rotor_history,
    row_voltage,
    saturated,
    split_segments,
)
from dbee.sysid.identify import Dataset, Identification, identify, rmse
from dbee.sysid.logs import LogError
from dbee.sysid.replay import ReplayConfig, Replayer

# [s] command history each identification row carries for the rotor-lag fit (RotorTimeConstant): its start
# speed is the lag run over this history from steady state, off by exp(-HISTORY_S / tau) of the speed change
# over it: 4e-6 at the truth's 0.08 s, 4 % at the fit's upper bound 0.3 s (where no fit ends up).
ROTOR_HISTORY_S = 1.0
# [N] spread of T_left - T_right below which a log holds no yaw-torque information on the rotors: 1 % of a
# rotor's hover thrust; the symmetric truth hops have 0 (one PWM for both), the drag-torque flights ~0.1 N.
MIN_THRUST_DIFFERENCE = 0.02
DRAG_PROBE = 0.01  # [m] drag coefficient step of the yaw sensitivity replay: the size of a real one (0.01-0.02 m)
ROLLING_PROBE = 0.03  # [-] C_rr step of the wheel-force sensitivity replay: a hard floor's value (0.01-0.05)
MIN_SATURATED_ROWS = 10  # [rows] fewer saturated rows (0.2 s) hold no torque-limit information: no candidate
# [-] relative spacing of the back-EMF response replays around b_0 = tau_s / (the encoder speed the saturated rows
# reach): on a plateau at the free speed the band's torque is ~0, so b_0 is the slope the log's top speed implies,
# and the probes 0.9 b_0 and 1.1 b_0 bracket it (the speed's noise and its approach from below shift it by ~5 %).
BACK_EMF_SPREAD = 0.1
MIN_DATASET_ROWS = 10  # [rows] an output with fewer identification rows (0.2 s at 50 Hz) is not identified


def check_length(flight: Flight, config: ReplayConfig) -> None:
    """Raise :class:`ReplayError` when no segment of ``flight`` is long enough for one multi-step window
    (``config.horizon_s``) or one output's identification rows: no regime can be analysed on such a log, and
    every error of its report would be NaN. Needs no simulator, so a short log is refused before one is built."""
    if len(flight) < 2:
        raise _too_short(flight, f"{len(flight)} row(s)")
    period = float(np.median(np.diff(flight.time)))
    longest = max(int(np.sum(flight.segment == s)) for s in np.unique(flight.segment))
    window = max(int(round(config.horizon_s / period)), 1) + 1 if period > 0 else len(flight) + 1
    if longest < max(window, MIN_DATASET_ROWS + 1):
        raise _too_short(flight, f"its longest segment has {longest} row(s) ({longest * period:.2f} s at "
                         f"{period * 1e3:.0f} ms); a {config.horizon_s} s multi-step window needs {window} and an "
                         f"output's identification {MIN_DATASET_ROWS + 1}")  # fmt: skip


def _too_short(flight: Flight, why: str) -> ReplayError:
    span = float(flight.time[-1] - flight.time[0]) if len(flight) else 0.0
    return ReplayError(f"{flight.source}: too short for any regime ({len(flight)} rows over {span:.2f} s): {why}; "
                       "replay a longer log")  # fmt: skip


def rotor_time_constant(replayer: Replayer, output: str) -> RotorTimeConstant:
    """The total-rotor-lag candidate on ``output`` ("thrust": the period mean of the thrust polynomial;
    "power": the rotor power polynomial at the period's end), with the replayer's declared time constant,
    kernel delay, physics step and PWM map: the rotor kernel's law, re-run on the host."""
    robot, params = replayer.robot, replayer.sim.params
    polynomial = robot.thrust_polynomial if output == "thrust" else robot.power_polynomial
    return RotorTimeConstant(
        output, declared=float(params.rotor_time_constant.numpy()[0]), delay=float(params.rotor_delay.numpy()[0]),
        physics_dt=replayer.config.physics_dt, decimation=replayer.sim.decimation,
        polynomial=tuple(tuple(float(c) for c in row) for row in polynomial), pwm_offset=float(robot.pwm_offset),
        pwm_gain=float(robot.pwm_gain), pwm_limits=tuple(float(x) for x in robot.pwm_limits),
        sample="mean" if output == "thrust" else "end",
    )  # fmt: skip


def thrust_library(replayer: Replayer | None = None) -> list[Effect]:
    """Candidates on the thrust output: supply voltage, rotor lag, command delay, ground effect. With a
    ``replayer`` the rotor lag is its total time constant through the rotor law (:class:`RotorTimeConstant`,
    needs the "rotor_target"/"rotor_history" columns); without, an extra lag in series (:class:`RotorLag`)."""
    lag = rotor_time_constant(replayer, "thrust") if replayer is not None else RotorLag("thrust")
    return [SupplyVoltage("thrust"), lag, CommandDelay("thrust"), GroundEffect("thrust")]


def power_library(replayer: Replayer | None = None) -> list[Effect]:
    """Candidates on the power output (as :func:`thrust_library`, the delay too through the rotor law:
    :class:`RotorCommandDelay`; without a replayer, shaft power ∝ speed³: lag power law 3)."""
    if replayer is None:
        return [SupplyVoltage("power"), RotorLag("power", power_law=3.0), CommandDelay("power")]
    # The power rows are the 10 Hz battery samples, five rows apart: CommandDelay's interpolation between rows
    # cannot delay them by 20 ms; RotorCommandDelay delays each row's command history instead.
    lag = rotor_time_constant(replayer, "power")
    return [SupplyVoltage("power"), lag, RotorCommandDelay(**{f.name: getattr(lag, f.name) for f in fields(lag)})]


def yaw_library(replayer: Replayer) -> list[Effect]:
    """Candidates on the yaw-torque output: the rotors' drag reaction torque, with the asset's spin directions,
    its basis the simulated sensitivity column "yaw_torque_sensitivity" (:func:`sensitivity`)."""
    spins = tuple(int(s) for s in replayer.robot.spin_direction)
    return [RotorDragTorque("yaw_torque", spins=spins, sensitivity=SENSITIVITIES["yaw_torque"][3])]


# Outputs fitted on a simulated sensitivity column: output -> (Replayer.set_model keyword and nominal key of the
# kernel term, its probe step, the column the effect's basis reads).
SENSITIVITIES = {
    "yaw_torque": ("drag_torque_coefficient", "drag_torque_coefficient", DRAG_PROBE, "yaw_torque_sensitivity"),
    "wheel_force": ("rolling_resistance", "wheel_rolling_resistance", ROLLING_PROBE, "wheel_force_sensitivity"),
}


def sensitivity(flight: Flight, replayer: Replayer, declared: np.ndarray, output: str) -> np.ndarray:
    """(n,) one-step ``output``'s change per unit of its kernel term (:data:`SENSITIVITIES`): a second one-step
    replay with the term raised by its probe step on top of the declared model (whose prediction is
    ``declared``), differenced. It carries what an analytic basis misses: for the yaw torque [N*m/m], the tilt
    servos' give and the tilted thrusts; for the wheel force [N per unit C_rr], the wheel PI's proportional
    action making up part of the resistance within a 20 ms period (the robot's reflected inertia over kp)."""
    term, nominal, probe, _ = SENSITIVITIES[output]
    replayer.set_model(**{term: float(np.mean(replayer.nominal[nominal])) + probe})
    try:
        probed = replayer.one_step(flight)[output]
    finally:
        replayer.set_model()
    return (probed - declared) / probe


def wheel_library(back_emf: BackEmfTorqueLimit | None = None) -> list[Effect]:
    """Candidates on the wheel-force output: rolling resistance (the wheel kernel's law), its basis the simulated
    sensitivity column "wheel_force_sensitivity" (:func:`sensitivity`), and, where the log saturates its wheel
    loop, the back-EMF torque limit on its response replays (:func:`back_emf_candidate`)."""
    out: list[Effect] = [RollingResistance("wheel_force", sensitivity=SENSITIVITIES["wheel_force"][3])]
    return out + ([back_emf] if back_emf is not None else [])


def back_emf_candidate(
    flight: Flight, replayer: Replayer, declared: np.ndarray, regimes: np.ndarray
) -> tuple[BackEmfTorqueLimit, dict[str, np.ndarray]] | None:
    """The back-EMF torque-limit candidate on the wheel force and its response columns [N] (n,), or None where
    fewer than MIN_SATURATED_ROWS rows saturate the wheel loop (:func:`saturated`: a torque limit shows nowhere
    else). The probes are (1 -+ BACK_EMF_SPREAD) b_0, b_0 = tau_s / the median |encoder speed| of the saturated
    rows; each is a one-step replay with that slope, less ``declared`` (the declared model's wheel force)."""
    radius = float(np.mean(replayer.wheel_radius))
    rows = saturated(flight, regimes, radius, replayer.applied_commands(flight))
    if rows.sum() < MIN_SATURATED_ROWS:
        return None
    stall = float(np.mean(replayer.robot.wheel_torque_limit))
    b0 = stall / float(np.median(np.abs(encoder_speed(flight, radius)[rows])))
    probes = (b0 * (1.0 - BACK_EMF_SPREAD), b0 * (1.0 + BACK_EMF_SPREAD))
    columns = {}
    try:
        for i, b in enumerate(probes):
            replayer.set_model(torque_speed_slope=b)
            columns[f"wheel_force_back_emf_{i}"] = replayer.one_step(flight)["wheel_force"] - declared
    finally:
        replayer.set_model()
    effect = BackEmfTorqueLimit("wheel_force", speed="wheel_speed", stall_torque=stall,
                                responses=tuple(columns), probes=probes)  # fmt: skip
    return effect, columns


def datasets(flight: Flight, predicted: dict[str, np.ndarray], regimes: np.ndarray, reference_voltage: float,
             mass: float, rotor_target: np.ndarray | None = None, history_rows: int = 50,
             yaw_inertia: float | None = None, control_dt: float | None = None,
             thrust_law: RotorTimeConstant | None = None, wheel_radius: float | None = None,
             ) -> dict[str, Dataset]:  # fmt: skip
    """Identification data: measured vs one-step predicted "thrust" [N] (airborne rows) and rotor "power" [W]
    (rows with a battery sample at t_{k+1}: V*I minus the declared wheel power, so that an effect on the
    rotors is not diluted by the wheel drives); the measurement of row k is the sample at k+1. With
    ``rotor_target`` (n, 2) [rad/s] (the rotor commands in force per row), the columns "rotor_target" and
    "rotor_history" (its ``history_rows`` rows before each row, :func:`rotor_history`) are added.

    With ``yaw_inertia`` [kg*m^2] and ``control_dt`` [s], also "yaw_torque" [N*m] on airborne rows: measured
    I (r_{k+1} - r_k) / dt from the gyro against the prediction's, with the per-rotor thrusts "thrust_left" and
    "thrust_right" [N] (the period mean: ``thrust_law``, the declared rotor law, times the kernel's ratio to it
    at the period's end; without a law, the end value) and their "thrust_difference". Only where the
    rotors' thrusts differ (standard deviation of the difference above MIN_THRUST_DIFFERENCE): with equal
    thrusts the counter-rotating rotors' drag torques cancel and no yaw effect of them can be seen.

    With ``wheel_radius`` [m], also "wheel_force" [N] on ground rows of a log that drives (:func:`drives`):
    measured m a_x from the accelerometer's body-x sample against the prediction's, with the columns
    "wheel_normal_load" [N] (the prediction's m g - F_z) and "wheel_speed" [rad/s] (:func:`rolling_speed`).
    The hops stand on the ground: no wheel output there (it would hold nothing a wheel effect could explain)."""
    n = len(flight)
    nxt = np.arange(1, n)
    same = flight.segment[nxt] == flight.segment[nxt - 1]
    rows = nxt[same] - 1
    voltage = row_voltage(flight, predicted["power"] + predicted["wheel_power"], reference_voltage)
    columns = {"time": flight.time, "voltage": voltage, "reference_voltage": np.full(n, reference_voltage),
               "rotor_height": predicted["rotor_height"]}  # fmt: skip
    if rotor_target is not None:
        columns["rotor_target"] = np.asarray(rotor_target, np.float64)
        columns["rotor_history"] = rotor_history(flight, columns["rotor_target"], history_rows)
    out = {}
    wheel_next = np.append(predicted["wheel_power"][:-1], np.nan)  # declared wheel power at each row's end
    measured = {"thrust": mass * flight.specific_force[:, 2], "power": flight.power - np.roll(wheel_next, 1)}
    targets = [("thrust", "N", regimes != "ground"), ("power", "W", np.ones(n, bool))]
    if yaw_inertia is not None and control_dt is not None and "yaw_torque" in predicted:
        law = thrust_law if thrust_law is not None and rotor_target is not None else None
        for k, side in enumerate(("left", "right")):
            end = predicted[f"thrust_{side}"]
            if law is None:
                columns[f"thrust_{side}"] = end
                continue
            # The kernel's end-of-period thrust carries the factors the rotor law lacks (supply voltage, thrust
            # scale, ground effect, arm tilt is not in it): scale the law's period mean by their ratio.
            mean = law.rotor_outputs(law.declared, columns["rotor_target"], columns["rotor_history"])[:, k]
            at_end = replace(law, sample="end").rotor_outputs(law.declared, columns["rotor_target"],
                                                              columns["rotor_history"])[:, k]  # fmt: skip
            columns[f"thrust_{side}"] = np.where(at_end > 1e-9, end * mean / np.maximum(at_end, 1e-9), end)
        columns["thrust_difference"] = columns["thrust_left"] - columns["thrust_right"]
        r = flight.angular_velocity[:, 2]
        measured["yaw_torque"] = yaw_inertia * (r - np.roll(r, 1)) / control_dt  # row k+1: the period k -> k+1
        keep = (regimes != "ground") & np.isfinite(columns["thrust_difference"])
        if keep.any() and np.std(columns["thrust_difference"][keep]) > MIN_THRUST_DIFFERENCE:
            targets.append(("yaw_torque", "N*m", keep))
    if wheel_radius is not None and "wheel_force" in predicted and drives(flight, regimes, wheel_radius):
        columns["wheel_normal_load"] = predicted["wheel_normal_load"]
        columns["wheel_speed"] = rolling_speed(flight, wheel_radius)
        measured["wheel_force"] = mass * flight.specific_force[:, 0]
        targets.append(("wheel_force", "N", regimes == "ground"))
    for output, unit, keep in targets:
        m = measured[output][rows + 1]
        use = rows[keep[rows] & keep[rows + 1] & np.isfinite(m) & np.isfinite(predicted[output][rows])]
        if len(use) < MIN_DATASET_ROWS:
            continue
        out[output] = Dataset(output, unit, measured[output][use + 1], predicted[output][use],
                              {k: v[use] for k, v in columns.items()}, flight.segment[use],
                              flight.segment[use])  # fmt: skip
    return out


@dataclass(frozen=True)
class FlightAnalysis:
    """Everything :func:`analyse_flight` found: identifications per output and the errors before/after."""

    source: str
    identifications: dict[str, Identification]
    one_step: dict[str, dict]  # output -> {"before", "after", "per_regime": {regime: (before, after)}}
    multi_step: dict[str, dict]  # metric -> {"before", "after", "per_regime": ...} (RMS over windows)
    regime_counts: dict[str, int]
    model: dict[str, float]  # kernel terms switched on for the "after" replay
    skipped: list[str]
    timings: dict[str, float]
    data: dict[str, Dataset] = field(default_factory=dict)  # output -> identification rows (plots)
    row_regimes: dict[str, np.ndarray] = field(default_factory=dict)  # output -> (n_rows,) regime per data row
    windows: dict[str, np.ndarray] = field(default_factory=dict)  # per window: "<metric>_before/_after", "regime"
    nominal: dict[str, float] = field(default_factory=dict)  # declared kernel terms (the asset's), SI units

    def effects(self) -> list[dict]:
        out = []
        for ident in self.identifications.values():
            for e in ident.effects:
                out.append({**e.to_dict(ident.unit), "multi_step": self.multi_step})
        return out

    def unexplained(self) -> list[dict]:
        return [{"output": k, **u} for k, ident in self.identifications.items() for u in ident.unexplained]

    def summary(self) -> dict:
        return {"source": self.source, "effects": self.effects(), "unexplained": self.unexplained(),
                "one_step": self.one_step, "multi_step": self.multi_step, "regimes": self.regime_counts,
                "model_after": self.model, "skipped": self.skipped, "timings_s": self.timings}  # fmt: skip


def _model_terms(identifications: dict[str, Identification]) -> dict[str, float]:
    terms: dict[str, float] = {}
    for output, ident in identifications.items():
        for e in ident.effects:
            if e.name == "supply_voltage":
                terms[f"{output}_exponent"] = e.parameters["exponent"]
            elif e.name == "command_delay" and "extra_delay" not in terms:
                terms["extra_delay"] = e.parameters["delay"]
            elif e.name == "rotor_lag" and "time_constant" not in terms:
                terms["time_constant"] = e.parameters["time_constant"]  # the total (RotorTimeConstant)
            elif e.name == "ground_effect":
                terms["ground_effect_radius"] = e.parameters["radius"]
            elif e.name == "rotor_drag_torque":
                terms["drag_torque_coefficient"] = e.parameters["drag_coefficient"]
            elif e.name == "rolling_resistance":
                terms["rolling_resistance"] = e.parameters["rolling_coefficient"]
            elif e.name == "back_emf_torque_limit":
                terms["torque_speed_slope"] = e.parameters["torque_speed_slope"]
    return terms


def analyse_flight(flight: Flight, replayer: Replayer) -> FlightAnalysis:
    """Replay ``flight`` with the declared model, identify what is missing, replay again with it.

    A log that drives on the ground (:func:`drives`) is replayed in drive mode (Replayer.drive): every row and
    window runs from its run's start with the base forced onto the log, so the wheel PI integrals carry the
    run's whole speed-error history, and the wheels are loaded rolling without slip; the other logs as before."""
    check_length(flight, replayer.config)
    flight = split_segments(flight, replayer.config.segment_s)
    regimes = replayer.regimes(flight)
    replayer.drive = drives(flight, regimes, float(np.mean(replayer.wheel_radius)))
    try:
        return _analyse(flight, replayer, regimes)
    finally:
        replayer.drive = False


def _analyse(flight: Flight, replayer: Replayer, regimes: np.ndarray) -> FlightAnalysis:
    import time as _time

    cfg = replayer.config
    timings = {}
    logged = flight  # what the measurements come from
    if replayer.drive:  # what the replays force the base onto
        flight = fused_state(flight, cfg)
    replayer.set_model()
    t0 = _time.perf_counter()
    predicted = replayer.one_step(flight)
    timings["one_step"] = _time.perf_counter() - t0
    v_ref = float(replayer.robot.reference_voltage[0])
    target = np.abs(replayer.applied_commands(flight)[:, ROTOR : ROTOR + 2])
    history = int(round(ROTOR_HISTORY_S / replayer.sim.control_dt))
    data = datasets(logged, predicted, regimes, v_ref, replayer.mass, target, history,
                    yaw_inertia=replayer.yaw_inertia, control_dt=replayer.sim.control_dt,
                    thrust_law=rotor_time_constant(replayer, "thrust"),
                    wheel_radius=float(np.mean(replayer.wheel_radius)))  # fmt: skip
    if not data:
        counts = ", ".join(f"{int(np.sum(regimes == g))} {g}" for g in REGIMES)
        raise _too_short(flight, f"no output has {MIN_DATASET_ROWS} identification rows ({counts} rows; thrust "
                         "needs airborne rows, power rows with a battery sample)")  # fmt: skip
    for output, (*_, column) in SENSITIVITIES.items():
        if output not in data:
            continue
        t0 = _time.perf_counter()
        ds = data[output]
        rows = np.searchsorted(flight.time, ds.columns["time"])
        values = sensitivity(flight, replayer, predicted[output], output)[rows]
        data[output] = replace(ds, columns={**ds.columns, column: values})
        timings[f"{output}_sensitivity"] = _time.perf_counter() - t0
    back_emf = None
    if "wheel_force" in data:
        t0 = _time.perf_counter()
        back_emf = back_emf_candidate(flight, replayer, predicted["wheel_force"], regimes)
        if back_emf is not None:
            ds = data["wheel_force"]
            rows = np.searchsorted(flight.time, ds.columns["time"])
            extra = {name: values[rows] for name, values in back_emf[1].items()}
            data["wheel_force"] = replace(ds, columns={**ds.columns, **extra})
            timings["wheel_force_back_emf"] = _time.perf_counter() - t0
    t0 = _time.perf_counter()
    idents = {}
    for output, ds in data.items():
        if output == "yaw_torque":
            library, screened = yaw_library(replayer), ["thrust_difference", "rotor_height", "time"]
        elif output == "wheel_force":
            library = wheel_library(back_emf[0] if back_emf is not None else None)
            screened = ["wheel_speed", "wheel_normal_load", "time"]
        else:
            library = thrust_library(replayer) if output == "thrust" else power_library(replayer)
            screened = ["voltage", "rotor_height", "time"]
        idents[output] = identify(ds, library, regressors=screened, bootstrap=cfg.bootstrap, seed=cfg.seed)
    timings["identify"] = _time.perf_counter() - t0
    one, row_regimes = {}, {}
    for output, ident in idents.items():
        ds = data[output]
        row_regime = regimes[np.searchsorted(flight.time, ds.columns["time"])]
        row_regimes[output] = row_regime
        before, after = ds.measured - ident.heldout_before, ds.measured - ident.heldout_after
        one[output] = {"unit": ds.unit, "before": rmse(before), "after": rmse(after),
                       "per_regime": {g: (rmse(before[row_regime == g]), rmse(after[row_regime == g]))
                                      for g in REGIMES if np.any(row_regime == g)}}  # fmt: skip
    terms = _model_terms(idents)
    t0 = _time.perf_counter()
    replayer.set_model()
    ms_before = replayer.multi_step(flight)
    multi = {}
    if terms:
        replayer.set_model(extra_delay=terms.get("extra_delay", 0.0), thrust_exponent=terms.get("thrust_exponent"),
                           power_exponent=terms.get("power_exponent"), time_constant=terms.get("time_constant"),
                           ground_effect_radius=terms.get("ground_effect_radius"),
                           drag_torque_coefficient=terms.get("drag_torque_coefficient"),
                           rolling_resistance=terms.get("rolling_resistance"),
                           torque_speed_slope=terms.get("torque_speed_slope"))  # fmt: skip
        ms_after = replayer.multi_step(flight)
        replayer.set_model()
    else:
        ms_after = ms_before
    timings["multi_step"] = _time.perf_counter() - t0
    win_regime = regimes[ms_before["first_row"]]
    metrics = [("height_rmse", "m"), ("vertical_speed_rmse", "m/s"), ("yaw_rate_rmse", "rad/s")]
    if replayer.drive:  # the base's speed along its heading [m/s]: what the wheel effects act on
        metrics.append(("forward_speed_rmse", "m/s"))
    for metric, unit in metrics:
        b, a = ms_before[metric], ms_after[metric]
        multi[metric] = {"unit": unit, "windows": len(b), "horizon_s": cfg.horizon_s,
                         "before": float(np.sqrt(np.mean(b**2))), "after": float(np.sqrt(np.mean(a**2))),
                         "per_regime": {g: (float(np.sqrt(np.mean(b[win_regime == g] ** 2))),
                                            float(np.sqrt(np.mean(a[win_regime == g] ** 2))))
                                        for g in REGIMES if np.any(win_regime == g)}}  # fmt: skip
    counts = {g: int(np.sum(regimes == g)) for g in REGIMES}
    windows = {"regime": win_regime, "first_row": ms_before["first_row"]}
    for metric, _ in metrics:
        windows[f"{metric}_before"], windows[f"{metric}_after"] = ms_before[metric], ms_after[metric]
    nominal = {k: float(v[0]) for k, v in replayer.nominal.items()}
    nominal["control_period"] = float(replayer.sim.control_dt)
    return FlightAnalysis(flight.source, idents, one, multi, counts, terms, list(flight.skipped), timings,
                          data=data, row_regimes=row_regimes, windows=windows, nominal=nominal)  # fmt: skip


def analyse_log(
    path: str | Path,
    # B008: ReplayConfig is frozen, so one shared default is safe; ruff sees that only in its own module.
    config: ReplayConfig = ReplayConfig(),  # noqa: B008
    replayer: Replayer | None = None,
) -> FlightAnalysis:
    """:func:`read_flight` then :func:`analyse_flight` (a new :class:`Replayer` unless one is given)."""
    try:
        flight = read_flight(path)
    except LogError as exc:
        raise ReplayError(str(exc)) from exc
    check_length(flight, replayer.config if replayer is not None else config)
    return analyse_flight(flight, replayer if replayer is not None else Replayer(config))
