"""dbee.sysid screening, effects, identify, bench and scripts/sysid.py: the effect library against closed forms,
parameters recovered from synthetic signals, the null and unexplained cases, and the real supply-voltage effect
on the thrust-stand data (skipped when the data folder is absent). CPU only, numpy only."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from script_module import load_script

from dbee.sysid.bench import analyse_bench
from dbee.sysid.effects import (
    BackEmfTorqueLimit,
    CommandDelay,
    EffectError,
    GroundEffect,
    RollingResistance,
    RotorDragTorque,
    RotorLag,
    RotorTimeConstant,
    SupplyVoltage,
    linear_recurrence,
)
from dbee.sysid.identify import Dataset, identify, minimise_scalar
from dbee.sysid.screening import chi2_sf, cross_correlation, ljung_box, screen

ROOT = Path(__file__).resolve().parents[3]
# The robot whose rotors were fitted on these bench sweeps (3S, 11.11 V): the 5-inch DoubleBee. The paper's robot
# (assets/doublebee, since ec2c975) is fitted at 22.2 V on its own propulsion table.
ASSET = ROOT / "assets" / "doublebee_5in" / "doublebee_5in.usda"


def load_sysid():
    """scripts/sysid.py as a module."""
    return load_script("scripts/sysid.py")


def flights(rng, count=6, duration=3.0, rate=100.0):
    """Stacked synthetic flights: time [s], PWM steps every 0.2-0.5 s [µs], and thrust 2 (x + 1)^2 [N]."""
    time, pwm, segment = [], [], []
    for k in range(count):
        t = np.arange(0.0, duration, 1.0 / rate)
        switches = np.cumsum(rng.uniform(0.2, 0.5, 20))
        levels = rng.uniform(1100.0, 1900.0, 21)
        time.append(t)
        pwm.append(levels[np.searchsorted(switches, t)])
        segment.append(np.full(len(t), k))
    time, pwm, segment = map(np.concatenate, (time, pwm, segment))
    return time, pwm, segment, 2.0 * ((pwm - 1500.0) / 500.0 + 1.0) ** 2


def dataset(output, measured, declared, columns, segment, unit="N"):
    return Dataset(output, unit, measured, declared, columns, segment, segment)


# --- screening ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("q", "dof", "p"), [(18.307, 10, 0.05), (11.070, 5, 0.05), (37.566, 20, 0.01), (7.815, 3, 0.05)]
)
def test_chi2_tail_by_wilson_hilferty(q, dof, p):
    assert chi2_sf(q, dof) == pytest.approx(p, abs=2.5e-3)  # table values of the chi-square quantiles


def test_ljung_box_and_cross_correlation():
    rng = np.random.default_rng(1)
    white = rng.normal(size=2000)
    ar = linear_recurrence(np.full(2000, 0.6), rng.normal(size=2000))
    assert ljung_box(white, 10).p_value > 0.01 and ljung_box(ar, 10).p_value < 1e-9
    # Rows of different segments are never paired: with every row its own segment there is nothing to test.
    assert ljung_box(ar, 10, np.ones(2000, dtype=bool)).p_value == 1.0
    u = rng.normal(size=2000)
    r = np.roll(u, 3) + 0.3 * rng.normal(size=2000)
    lags, ccf = cross_correlation(r, u, 5)
    assert lags[np.argmax(ccf)] == 3 and ccf.max() > 0.9


def test_screen_names_the_structured_regressor():
    rng = np.random.default_rng(2)
    x, other = rng.uniform(-1, 1, 1500), rng.uniform(-1, 1, 1500)
    r = np.sin(3.0 * x) + 0.3 * rng.normal(size=1500)
    result = screen(r, {"x": x, "other": other}, folds=np.arange(1500) % 5)
    assert result.structured == ["x"]
    assert result.scores[0].heldout_r2 > 0.8 and result.scores[1].heldout_r2 < 0.01


# --- effects against closed forms ---------------------------------------------------------------------------


def test_every_effect_reproduces_base_at_its_null_value():
    rng = np.random.default_rng(3)
    n = 50
    table = {c: rng.uniform(0.2, 2.0, n) for c in ("voltage", "reference_voltage", "rotor_height", "thrust_left",
                                                   "thrust_right", "wheel_normal_load", "wheel_speed")}  # fmt: skip
    table["time"] = np.arange(n) * 0.01
    base = rng.uniform(0.1, 0.9, n)
    starts = np.zeros(n, dtype=bool)
    starts[0] = True
    for effect in (SupplyVoltage(), RotorLag(), CommandDelay(), GroundEffect(), RotorDragTorque(),
                   RollingResistance(), BackEmfTorqueLimit()):  # fmt: skip
        null = [p.null for p in effect.parameters]
        np.testing.assert_allclose(effect.simulate(null, table, base, starts), base, err_msg=effect.key)
    with pytest.raises(EffectError, match="rotor_height"):
        GroundEffect().simulate([0.1], {}, base, starts)


def test_static_effects_match_closed_forms():
    v, vr, base = np.array([7.4, 11.1]), np.array([11.1, 11.1]), np.array([2.0, 2.0])
    np.testing.assert_allclose(SupplyVoltage().simulate([2.0], {"voltage": v, "reference_voltage": vr}, base, None),
                               [2.0 * (7.4 / 11.1) ** 2, 2.0])  # fmt: skip
    z = np.array([0.05, 0.2, 0.01])
    got = GroundEffect().simulate([0.1], {"rotor_height": z}, np.ones(3), None)
    np.testing.assert_allclose(got, [1 / (1 - (0.1 / 0.2) ** 2), 1 / (1 - (0.1 / 0.8) ** 2), 4.0 / 3.0])  # capped
    thrust = {"thrust_left": np.array([3.0]), "thrust_right": np.array([1.0])}
    assert RotorDragTorque().simulate([0.02], thrust, np.zeros(1), None)[0] == pytest.approx(-0.02 * (3.0 - 1.0))
    wheel = {"wheel_normal_load": np.array([10.0, 10.0, 10.0]), "wheel_speed": np.array([2.0, -3.0, 5e-4])}
    np.testing.assert_allclose(RollingResistance(radius=0.05).simulate([0.03], wheel, np.zeros(3), None),
                               [-0.015, 0.015, -0.0075])  # fmt: skip
    speed = {"wheel_speed": np.array([0.0, 20.0, -20.0, 20.0])}
    got = BackEmfTorqueLimit(stall_torque=0.5).simulate([0.01], speed, np.array([0.9, 0.9, 0.9, -0.9]), None)
    np.testing.assert_allclose(got, [0.5, 0.3, 0.7, -0.7])  # against the motion the band shifts the other way


def test_lag_and_delay_match_closed_forms():
    t = np.arange(0.0, 1.0, 0.01)
    starts = np.zeros(len(t), dtype=bool)
    starts[0] = True
    speed = np.where(t >= 0.3, 3.0, 1.0)  # the command at sample k acts over (t_{k-1}, t_k]
    got = RotorLag(power_law=2.0).simulate([0.05], {"time": t}, speed**2, starts)
    step = t[np.argmax(t >= 0.3) - 1]
    expected = np.where(t >= 0.3, 3.0 + (1.0 - 3.0) * np.exp(-(t - step) / 0.05), 1.0) ** 2
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    a, b = np.random.default_rng(4).uniform(0, 1, (2, 300))
    loop, y = [], 0.0
    for ak, bk in zip(a, b, strict=True):
        y = ak * y + bk
        loop.append(y)
    np.testing.assert_allclose(linear_recurrence(a, b), loop, rtol=1e-12)
    two = np.concatenate([t, t])  # two segments: each starts from its own first value
    starts2 = np.zeros(len(two), dtype=bool)
    starts2[[0, len(t)]] = True
    signal = np.sin(2 * np.pi * 1.5 * two) + 2.0
    got = CommandDelay().simulate([0.03], {"time": two}, signal, starts2)
    expected = np.where(two >= 0.03, np.sin(2 * np.pi * 1.5 * (two - 0.03)) + 2.0, 2.0)
    np.testing.assert_allclose(got, expected, atol=2e-3)  # linear interpolation between 10 ms samples


def _rotor_law(command: np.ndarray, tau: float, effect: RotorTimeConstant) -> np.ndarray:
    """Per row (n,): the rotor kernel's law step by step (dbee/kernels/rotor.py), summed over both rotors and
    averaged over the row's physics steps, from steady state on the first command."""
    dt, speed, previous, out = effect.physics_dt, command[0].copy(), command[0], []
    for u in command:
        total = 0.0
        for i in range(effect.decimation):
            speed = speed + (1.0 - math.exp(-dt / tau)) * (np.where(i * dt < effect.delay, previous, u) - speed)
            total += effect._curve(speed).sum()
        out.append(total / effect.decimation)
        previous = u
    return np.array(out)


def test_rotor_time_constant_reruns_the_rotor_law():
    """The total-lag effect re-runs the kernel's lag (with its sub-period delay) under a new time constant:
    from the declared law's output it reproduces a 0.08 s rotor's to float64 rounding plus the history's
    exp(-1 s / 0.08 s) start error, on any subset of rows; identification recovers 0.08 s within its interval
    where a second lag in series (RotorLag) does not reach a single longer lag."""
    from dbee.sysid.flight import Flight, rotor_history

    effect = RotorTimeConstant(polynomial=((0.0, 0.0, 0.5, 2.0, 1.5),) * 2, pwm_offset=1000.0, pwm_gain=1.5)
    rng = np.random.default_rng(7)
    n = 400
    levels = rng.uniform(250.0, 450.0, (n // 10, 2))  # [rad/s] commands held for 10 rows (0.2 s)
    command = np.repeat(levels, 10, axis=0) + rng.normal(0.0, 5.0, (n, 2))
    declared, truth = _rotor_law(command, 0.03, effect), _rotor_law(command, 0.08, effect)
    flight = Flight(*(np.zeros(n) for _ in range(2)), *(np.zeros((n, 3)) for _ in range(2)), np.zeros((n, 3)),
                    *(np.zeros((n, 3)) for _ in range(2)), np.zeros(n), np.zeros(n),
                    segment=np.zeros(n, int))  # fmt: skip
    columns = {"rotor_target": command, "rotor_history": rotor_history(flight, command, 50)}
    starts = np.zeros(n, bool)
    starts[0] = True
    assert effect.parameters[0].null == 0.03
    np.testing.assert_array_equal(effect.simulate([0.03], columns, declared, starts), declared)
    got = effect.simulate([0.08], columns, declared, starts)
    np.testing.assert_allclose(got[50:], truth[50:], rtol=1e-5)  # full history: the law itself
    assert np.max(np.abs(truth - declared)) > 100 * np.max(np.abs(got[50:] - truth[50:]))
    data = Dataset("thrust", "N", truth + rng.normal(0.0, 0.02, n), declared, columns, np.arange(n) // 40)
    result = identify(data.take(np.arange(50, n)), [effect, RotorLag()], bootstrap=40)
    (e,) = result.effects
    lo, hi = e.intervals["time_constant"]
    assert (e.name, e.output) == ("rotor_lag", "thrust") and lo <= 0.08 <= hi
    assert e.parameters["time_constant"] == pytest.approx(0.08, abs=0.003)


def test_minimise_scalar_finds_interior_and_bound_minima():
    assert minimise_scalar(lambda x: (x - 0.3) ** 2, 0.0, 1.0) == pytest.approx(0.3, abs=1e-6)
    assert minimise_scalar(lambda x: x, 0.0, 1.0) == pytest.approx(0.0, abs=1e-6)


# --- recovery by identification -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("truth", "name", "value"), [(RotorLag(), "rotor_lag", 0.06), (CommandDelay(), "command_delay", 0.04)]
)
def test_dynamic_effect_recovered_by_output_error(truth, name, value):
    rng = np.random.default_rng(5)
    time, pwm, segment, declared = flights(rng)
    starts = np.r_[True, segment[1:] != segment[:-1]]
    measured = truth.simulate([value], {"time": time}, declared, starts) + rng.normal(0.0, 0.02, len(time))
    data = dataset("thrust", measured, declared, {"time": time, "pwm": pwm}, segment)
    result = identify(data, [RotorLag(), CommandDelay(), GroundEffect()], inputs=("pwm",), bootstrap=40)
    assert [e.name for e in result.effects] == [name]
    ((parameter, estimate),) = result.effects[0].parameters.items()
    lo, hi = result.effects[0].intervals[parameter]
    assert lo <= value <= hi and hi - lo < 0.2 * value
    assert result.effects[0].error_after < 0.2 * result.effects[0].error_before
    assert result.skipped == {"ground_effect:thrust": ["rotor_height"]}


def test_two_effects_selected_in_turn_and_refitted_jointly():
    rng = np.random.default_rng(10)
    time, pwm, segment, declared = flights(rng, count=4)
    starts = np.r_[True, segment[1:] != segment[:-1]]
    height = 0.06 + 0.2 * (1.0 + np.sin(2.0 * np.pi * time / 2.0 + segment))  # [m], slow take-offs and landings
    columns = {"time": time, "rotor_height": height}
    lagged = RotorLag().simulate([0.06], columns, declared, starts)
    measured = GroundEffect().simulate([0.0635], columns, lagged, starts) + rng.normal(0.0, 0.02, len(time))
    data = dataset("thrust", measured, declared, columns, segment)
    result = identify(data, [RotorLag(), CommandDelay(), GroundEffect()], bootstrap=30)
    assert [e.name for e in result.effects] == ["rotor_lag", "ground_effect"]
    for effect, truth in zip(result.effects, (0.06, 0.0635), strict=True):
        ((name, value),) = effect.parameters.items()
        assert value == pytest.approx(truth, rel=0.01), name
    assert result.effects[1].error_after < 0.5 * result.effects[1].error_before


def test_ground_effect_recovered_from_thrust_versus_height():
    rng = np.random.default_rng(6)
    n, radius = 1600, 0.0635  # a 5-inch propeller
    height = rng.uniform(0.04, 0.6, n)
    free = rng.uniform(2.0, 6.0, n)
    measured = free / (1.0 - (radius / (4.0 * height)) ** 2) + rng.normal(0.0, 0.02, n)
    data = dataset("thrust", measured, free, {"rotor_height": height}, np.arange(n) // 200)
    result = identify(data, [GroundEffect(), SupplyVoltage()], bootstrap=40)
    assert [e.name for e in result.effects] == ["ground_effect"]
    lo, hi = result.effects[0].intervals["radius"]
    assert lo <= radius <= hi and result.effects[0].parameters["radius"] == pytest.approx(radius, rel=0.05)


def test_linear_wheel_and_drag_effects_recovered():
    rng = np.random.default_rng(7)
    n = 1200
    segment = np.arange(n) // 150
    thrust = {"thrust_left": rng.uniform(1, 5, n), "thrust_right": rng.uniform(1, 5, n)}
    declared = rng.normal(0.0, 0.05, n)
    measured = RotorDragTorque().simulate([0.015], thrust, declared, None) + rng.normal(0, 0.002, n)
    result = identify(
        dataset("yaw_torque", measured, declared, thrust, segment, "N*m"), [RotorDragTorque()], bootstrap=40
    )
    assert result.effects[0].parameters["drag_coefficient"] == pytest.approx(0.015, rel=0.03)
    wheel = {"wheel_normal_load": rng.uniform(5, 10, n), "wheel_speed": rng.uniform(-30, 30, n)}
    command = rng.uniform(-0.8, 0.8, n)
    declared = np.clip(command, -0.5, 0.5)
    measured = BackEmfTorqueLimit(stall_torque=0.5).simulate([0.01], wheel, declared, None) + rng.normal(0, 0.005, n)
    library = [BackEmfTorqueLimit(stall_torque=0.5), RollingResistance(output="wheel_torque", radius=0.05)]
    result = identify(dataset("wheel_torque", measured, declared, wheel, segment, "N*m"), library, bootstrap=40)
    assert [e.name for e in result.effects] == ["back_emf_torque_limit"]
    # The clip is not smooth: the estimate is off by 0.35 % here, a little more than its bootstrap spread.
    assert result.effects[0].parameters["torque_speed_slope"] == pytest.approx(0.01, rel=0.01)
    assert result.effects[0].intervals["torque_speed_slope"][0] > 0.009
    force = rng.normal(0.0, 1.0, n)
    measured = RollingResistance().simulate([0.03], wheel, force, None) + rng.normal(0, 0.01, n)
    result = identify(dataset("wheel_force", measured, force, wheel, segment), [RollingResistance()], bootstrap=40)
    assert result.effects[0].parameters["rolling_coefficient"] == pytest.approx(0.03, rel=0.05)


def synthetic_columns(rng, n):
    return {
        "tilt": rng.uniform(-0.5, 0.5, n), "rotor_height": rng.uniform(0.05, 1.0, n),
        "voltage": rng.uniform(10.0, 11.5, n), "reference_voltage": np.full(n, 11.1),
    }  # fmt: skip


def test_structured_but_unexplained_residual_names_the_regressor():
    rng = np.random.default_rng(8)
    n = 1500
    columns = synthetic_columns(rng, n)
    declared = rng.uniform(2.0, 6.0, n)
    measured = declared + 0.2 * np.sin(2 * np.pi * columns["tilt"] / 0.4) + rng.normal(0, 0.03, n)
    result = identify(
        dataset("thrust", measured, declared, columns, np.arange(n) // 150), [GroundEffect(), SupplyVoltage()]
    )
    assert result.effects == []
    assert result.unexplained[0]["regressor"] == "tilt" and [u["regressor"] for u in result.unexplained] == ["tilt"]


def test_nothing_proposed_without_a_missing_effect():
    rng = np.random.default_rng(9)
    n = 1500
    columns = synthetic_columns(rng, n)
    declared = rng.uniform(2.0, 6.0, n)
    measured = declared + rng.normal(0, 0.03, n)
    result = identify(
        dataset("thrust", measured, declared, columns, np.arange(n) // 150), [GroundEffect(), SupplyVoltage()]
    )
    assert result.effects == [] and result.unexplained == []


# --- the real bench data ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real(bench_dir):
    return analyse_bench(bench_dir, bootstrap=100)


def test_supply_voltage_effect_found_on_real_bench_data(real):
    # Measured (3S fit, 2S test, leave one motor out): thrust exponent 1.603 [1.58, 1.62], RMSE 1.016 -> 0.059 N;
    # power exponent 2.275 [2.25, 2.30], RMSE 31.6 -> 0.93 W.
    thrust, power = real.results["thrust"], real.results["power"]
    assert [e.name for e in thrust.effects] == ["supply_voltage"] == [e.name for e in power.effects]
    a, b = thrust.effects[0], power.effects[0]
    assert 1.4 < a.intervals["exponent"][0] <= a.parameters["exponent"] <= a.intervals["exponent"][1] < 1.8
    assert 2.0 < b.intervals["exponent"][0] <= b.parameters["exponent"] <= b.intervals["exponent"][1] < 2.5
    assert a.error_before > 0.9 and a.error_after < 0.08 * a.error_before  # measured 5.8 %
    assert b.error_before > 28.0 and b.error_after < 0.05 * b.error_before  # measured 2.9 %
    assert sorted(thrust.per_group) == list("abcdefgh")
    for motor, (before, after) in thrust.per_group.items():
        assert after < 0.15 * before, motor  # worst measured: motor h, 11 %
    for motor, (before, after) in power.per_group.items():
        assert after < 0.08 * before, motor  # worst measured: motor a, 5.2 %
    assert thrust.screening_before.structured and "voltage" in thrust.screening_before.structured
    verdicts = {c.key: c.verdict for c in thrust.candidates if c.step == 1}
    assert verdicts["supply_voltage:thrust"] == "accepted" and verdicts["command_delay:thrust"] != "accepted"


def test_no_effect_when_fitted_and_tested_on_the_same_pack(bench_dir):
    null = analyse_bench(bench_dir, fit_pack="11", test_pack="11", bootstrap=20)
    assert null.effects == []


def test_script_writes_report_summary_plots_and_asset_edits(bench_dir, tmp_path, capsys):
    script = load_sysid()
    out = tmp_path / "report"
    assert script.main(script.Args(bench_dir, out, asset=ASSET, bootstrap=30)) == 0
    for name in ("report.md", "summary.json", "residual_vs_voltage.png", "predicted_vs_measured.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert {"effects", "unexplained"} <= set(summary)
    for effect in summary["effects"]:
        assert {"name", "parameters", "intervals", "error_before", "error_after"} <= set(effect)
        assert effect["error_after"] < effect["error_before"]
    edits = json.loads((out / "asset_edits.json").read_text())
    assert float(edits["edits"]["left_arm.dbee:rotor:referenceVoltage"]) == pytest.approx(11.11)
    assert math.isfinite(float(edits["edits"]["right_arm.dbee:rotor:thrustVoltageExponent"]))
    assert "held-out motor" in (out / "report.md").read_text()
    assert not list(out.glob("*.tmp"))
    capsys.readouterr()


def test_script_refuses_junk_flight_logs_and_unsupported_paths(tmp_path, capsys):
    script = load_sysid()
    log = tmp_path / "flight.bin"
    log.write_bytes(b"\0")
    assert script.main(script.Args(log, tmp_path / "out")) == 2
    assert "no DataFlash records" in capsys.readouterr().err
    other = tmp_path / "notes.txt"
    other.write_text("x")
    assert script.main(script.Args(other, tmp_path / "out")) == 2
    assert "unsupported" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# --- thrust-stand exports under their own names (issue 39 §1) ---------------------------------------------------

EXPORT_NAMES = {"c4_11": "StepsTest_2018-05-14_154523", "c4_7": "StepsTest_2018-05-14_160112"}


def rcbenchmark_exports(bench_dir, folder: Path, sidecars: bool = True) -> dict[str, Path]:
    """c4_11 and c4_7 as RCbenchmark's software names and fills them: its own file name and the columns this
    stand did not log (Torque, Accel, Mechanical Power) beside the ones the model is fitted on."""
    import csv

    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for stem, name in EXPORT_NAMES.items():
        with (bench_dir / f"{stem}.csv").open(encoding="utf-8-sig", newline="") as handle:
            rows = list(csv.reader(handle))
        with (folder / f"{name}.csv").open("w", encoding="utf-8", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(rows[0] + ["Torque (N·m)", "Accel X (g)", "Mechanical Power (W)"])
            writer.writerows(row + ["0.012", "0.01", "3.5"] for row in rows[1:])
        if sidecars:
            (folder / f"{name}.json").write_text(json.dumps({"motor": "c", "prop": 4, "pack": stem[3:]}))
        out[stem] = folder / f"{name}.csv"
    return out


def test_rcbenchmark_export_is_recognised_by_its_columns(bench_dir, tmp_path):
    """Before issue 39: refused before being read ("bench file names must read <motor letter><prop digit>...")."""
    exports = rcbenchmark_exports(bench_dir, tmp_path / "exports")
    named = tmp_path / "named"
    named.mkdir()
    for stem in EXPORT_NAMES:
        (named / f"{stem}.csv").write_bytes((bench_dir / f"{stem}.csv").read_bytes())
    reference = analyse_bench(named / "c4_11.csv", bootstrap=20)
    for found in (analyse_bench(exports["c4_11"], bootstrap=20), analyse_bench(tmp_path / "exports", bootstrap=20)):
        for output in ("thrust", "power"):
            ours, theirs = found.results[output].effects, reference.results[output].effects
            assert [e.name for e in ours] == [e.name for e in theirs] == ["supply_voltage"]
            assert ours[0].parameters == theirs[0].parameters
        assert sorted(found.data.calibrations) == ["c4"]


def test_export_identity_from_flags_sidecar_or_name(bench_dir, tmp_path):
    from dbee.sysid.bench import BenchError, bench_files

    exports = rcbenchmark_exports(bench_dir, tmp_path, sidecars=False)
    with pytest.raises(BenchError) as error:
        bench_files(exports["c4_11"])
    assert (
        "motor, prop, pack not known: give them as --motor --prop --pack, in StepsTest_2018-05-14_154523.json"
        in str(error.value)
    )
    (tmp_path / f"{EXPORT_NAMES['c4_7']}.json").write_text('{"motor": "c", "prop": "4", "pack": "7"}')
    files, excluded = bench_files(exports["c4_11"], motor="c", prop="4", pack="11")
    assert [(f.combo, f.pack) for f in files] == [("c4", "11"), ("c4", "7")] and excluded == []
    (tmp_path / "notes.csv").write_text("when,what\nmonday,props\n")
    (tmp_path / f"{EXPORT_NAMES['c4_11']}.json").write_text('{"motor": "c", "prop": "4", "pack": "11"}')
    files, excluded = bench_files(tmp_path)
    assert len(files) == 2 and excluded == ["notes.csv: not a thrust-stand export (no column(s) ['Time (s)', "
                                            "'ESC signal (µs)', 'Thrust (gf)', 'Voltage (V)', 'Current (A)', "
                                            "'Electrical Power (W)', 'Motor Electrical Speed (RPM)'])"]  # fmt: skip
    with pytest.raises(BenchError, match=r"notes.csv: not a thrust-stand export: no column\(s\) \['Time \(s\)'"):
        bench_files(tmp_path / "notes.csv")
    (tmp_path / f"{EXPORT_NAMES['c4_7']}.json").write_text('{"motor": "c", "propeller": "4"}')
    with pytest.raises(BenchError, match=r"StepsTest_2018-05-14_160112.json: unknown key\(s\) \['propeller'\]"):
        bench_files(tmp_path)


def test_script_on_an_export_with_flags(bench_dir, tmp_path, capsys):
    script = load_sysid()
    exports = rcbenchmark_exports(bench_dir, tmp_path, sidecars=False)
    (tmp_path / f"{EXPORT_NAMES['c4_7']}.json").write_text('{"motor": "c", "prop": "4", "pack": "7"}')
    args = script.parse([str(exports["c4_11"]), "--out", str(tmp_path / "out"), "--bootstrap", "20", "--motor", "c",
                         "--prop", "4", "--pack", "11"])  # fmt: skip
    assert script.main(args) == 0 and (tmp_path / "out" / "report.md").is_file()
    assert "thrust: supply_voltage exponent" in capsys.readouterr().out
    assert script.main(script.parse([str(exports["c4_11"]), "--out", str(tmp_path / "again")])) == 2
    assert "motor, prop, pack not known" in capsys.readouterr().err
