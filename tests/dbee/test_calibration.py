"""dbee.calibration on the measured thrust-stand data (and on small synthetic exports for the error paths)."""

from __future__ import annotations

import csv
import re

import numpy as np
import pytest

from dbee.asset import load_robot_params, open_stage
from dbee.calibration import (
    DATA_ENV,
    GRAM_FORCE,
    REFERENCE_TABLES,
    SAG_LIMIT,
    CalibrationError,
    data_dir,
    fit_polynomial,
    fit_propulsion_table,
    fit_rotor,
    fit_wheel_power_table,
    normalise_pwm,
    raw_pwm_coefficients,
    read_bench_csv,
    select_rotor,
)
from dbee.description import RobotDescription
from dbee.sim import DEFAULT_ASSET, FIVE_INCH_ASSET

# The Strawson bench data are 5-inch motors and propellers: they belong to the frozen 0.38 kg 5-inch robot
# (assets/doublebee_5in/README.md), whose rotors select_rotor picked from them. The shipped (paper's) robot's
# rotors come from the paper's own PWM2TE.csv (SPEC §6).
FIVE_INCH_MASS = 0.38  # [kg] the 5-inch robot's bench_mass (dbee/description.py at 1d8f102)

COLUMNS = [
    "ESC signal (µs)",
    "Thrust (gf)",
    "Voltage (V)",
    "Current (A)",
    "Electrical Power (W)",
    "Motor Electrical Speed (RPM)",
]


def asset_run() -> str:
    """The bench run the 5-inch robot's asset names as its calibration source (e.g. 'f4_11')."""
    stage = open_stage(FIVE_INCH_ASSET)
    source = stage.GetPrimAtPath("/DoubleBee/left_arm").GetAttribute("dbee:rotor:calibrationSource").Get()
    match = re.search(r"bench/strawson/(\w+)\.csv", source)
    assert match, f"calibrationSource {source!r} names no bench run"
    return match.group(1)


def write_csv(path, rows, columns=COLUMNS):
    with path.open("w", encoding="utf-8", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerows(rows)
    return path


# ------------------------------------------------------------------------------------------------------
# the measured data


def test_every_bench_file_parses(bench_dir):
    files = sorted(bench_dir.glob("*.csv"))
    assert len(files) >= 100  # the Strawson set has 128 sweeps; a partial copy should not pass silently
    for path in files:
        run = read_bench_csv(path)
        n = len(run.pwm)
        assert n >= 6, f"{path.name}: {n} points, too few for a degree-4 fit"
        for name in ("pwm", "thrust", "voltage", "current", "power", "rpm"):
            values = getattr(run, name)
            assert values.shape == (n,) and np.isfinite(values).all(), f"{path.name}: bad {name}"
        assert np.all(np.diff(run.pwm) > 0), f"{path.name}: PWM not sorted/unique"
        assert 900.0 <= run.pwm.min() and run.pwm.max() <= 2100.0, f"{path.name}: PWM outside an ESC's range"
        # A 2S or 3S pack on the stand: 6..13 V. Thrust in N: a 5-inch rotor makes at most ~10 N.
        assert np.all((run.voltage > 6.0) & (run.voltage < 13.0)), f"{path.name}: voltage {run.voltage}"
        assert run.thrust.max() < 10.0 and run.thrust[-1] > run.thrust[0], f"{path.name}: thrust {run.thrust}"


def test_thrust_is_converted_from_grams_force(bench_dir):
    # The stand reports gf; dbee works in N (x 9.80665e-3), in PWM order.
    path = bench_dir / f"{asset_run()}.csv"
    with path.open(encoding="utf-8-sig", newline="") as handle:
        rows = list(csv.DictReader(handle))
    raw = sorted((float(r["ESC signal (µs)"]), float(r["Thrust (gf)"])) for r in rows)
    run = read_bench_csv(path)
    np.testing.assert_allclose(run.thrust, [t * GRAM_FORCE for _, t in raw], rtol=1e-15)


def test_chosen_run_fit_quality(bench_dir):
    cal = fit_rotor(read_bench_csv(bench_dir / f"{asset_run()}.csv"))
    # f4_11 gives 0.054 N RMSE (max 0.135 N) on a 4.1 N full-scale sweep. 0.07 N RMSE = 1.7 % of full
    # scale, 0.2 N max: a worse fit would misplace hover by more than the bench's own repeatability.
    assert cal.thrust.rmse < 0.07
    assert cal.thrust.max_error < 0.2
    # Power: 2.0 W RMSE on ~190 W full scale; 3 W (1.6 %) bound.
    assert cal.power.rmse < 3.0
    assert cal.thrust.pwm_range == (1000.0, 2000.0)  # the whole ESC range, no extrapolation needed
    # The reported RMSE is the RMSE of the residuals on the fitted points.
    run = read_bench_csv(bench_dir / f"{asset_run()}.csv")
    keep = slice(0, len(run.pwm) - cal.dropped_points)
    residual = cal.thrust(run.pwm[keep]) - run.thrust[keep]
    assert cal.thrust.rmse == pytest.approx(np.sqrt(np.mean(residual**2)), rel=1e-12)


def test_fit_refuses_extrapolation(bench_dir):
    cal = fit_rotor(read_bench_csv(bench_dir / "a1_11.csv"))
    lo, hi = cal.thrust.pwm_range
    inside = np.linspace(lo, hi, 7)
    assert np.isfinite(cal.thrust(inside)).all()
    for outside in (lo - 1.0, hi + 1.0, [lo, hi + 10.0]):
        with pytest.raises(CalibrationError, match="outside the fit's validity range"):
            cal.thrust(outside)
    # extrapolate=True evaluates the same polynomial beyond the range.
    x = normalise_pwm(hi + 50.0)
    assert cal.thrust(hi + 50.0, extrapolate=True) == pytest.approx(np.polyval(cal.thrust.coefficients, x))


def test_raw_pwm_coefficients_agree_with_normalised_form(bench_dir):
    cal = fit_rotor(read_bench_csv(bench_dir / f"{asset_run()}.csv"))
    pwm = np.array([1000.0, 1137.0, 1307.0, 1395.0, 1500.0, 1592.75, 1800.0, 2000.0])
    for fit in (cal.thrust, cal.power):
        raw = raw_pwm_coefficients(fit.coefficients)
        assert len(raw) == 5
        # float64 throughout; the raw form's pwm^4 ~ 1.6e13 cancels to O(1-100) values, costing ~1e-13
        # relative at most, so 1e-9 is a loose bound that still catches any algebra error.
        np.testing.assert_allclose(np.polyval(raw, pwm), fit(pwm), rtol=1e-9)


def test_select_rotor_meets_its_rules(bench_dir):
    mass = FIVE_INCH_MASS
    choice = select_rotor(bench_dir, mass)
    cal = choice.calibration
    weight = mass * 9.81
    assert choice.thrust_to_weight >= 2.0
    assert 2.0 * cal.thrust(cal.thrust.pwm_range[1]) >= 2.0 * weight
    assert cal.thrust.pwm_range[0] <= 1000.0 and cal.thrust.pwm_range[1] >= 2000.0
    grid = np.linspace(1000.0, 2000.0, 501)
    assert np.all(np.diff(cal.thrust(grid)) > 0.0)
    # Hover: each rotor carries half the weight at the reported PWM (to the 0.25 us grid step of the search:
    # the slope is ~6 mN/us, so 2 mN).
    assert cal.thrust(choice.hover_pwm) == pytest.approx(weight / 2.0, abs=2e-3)
    assert choice.hover_power_total == pytest.approx(2.0 * cal.power(choice.hover_pwm), rel=1e-12)
    # The winner has the lowest hover power of every run that meets the same rules.
    for path in sorted(bench_dir.glob("*.csv")):
        other = fit_rotor(read_bench_csv(path))
        lo, hi = other.thrust.pwm_range
        if lo > 1000.0 or hi < 2000.0 or np.any(np.diff(other.thrust(np.linspace(lo, hi, 501))) <= 0.0):
            continue
        if 2.0 * other.thrust(hi) < 2.0 * weight:
            continue
        hover = other.hover_pwm(weight / 2.0)
        assert 2.0 * other.power(hover) >= choice.hover_power_total - 1e-9, f"{path.stem} hovers on less power"
    # ... and it is the run the 5-inch robot's asset was built from.
    assert cal.run == asset_run()


def test_the_five_inch_mass_is_that_asset_s_mass():
    # FIVE_INCH_MASS above is the robot the frozen asset describes, not a number picked to make a run qualify.
    assert load_robot_params(open_stage(FIVE_INCH_ASSET)).total_mass == pytest.approx(FIVE_INCH_MASS, rel=1e-6)


def test_five_inch_asset_thrust_and_power_come_from_the_bench(bench_dir):
    # The 5-inch asset's polynomials are a fresh fit of the bench run it names: that asset came from the data.
    robot = load_robot_params(open_stage(FIVE_INCH_ASSET))
    cal = fit_rotor(read_bench_csv(bench_dir / f"{asset_run()}.csv"))
    for side in range(2):
        # USD stores the doubles as shortest round-trip text (~1 ulp), but the least-squares fit itself differs
        # between CPUs' LAPACK builds: by up to 2e-13 relative between two machines (2026-12-20), so 1e-10.
        np.testing.assert_allclose(robot.thrust_polynomial[side], cal.thrust.coefficients, rtol=1e-10)
        np.testing.assert_allclose(robot.power_polynomial[side], cal.power.coefficients, rtol=1e-10)
        assert robot.valid_pwm_range[side] == cal.thrust.pwm_range


@pytest.fixture(scope="module")
def reference_tables():
    """The paper's own tables (SPEC §6), below dbee.calibration.data_dir(); skips when absent."""
    path = data_dir() / REFERENCE_TABLES
    if not (path / "PWM2TE.csv").is_file() or not (path / "RPM2POWER.csv").is_file():
        pytest.skip(f"the paper's tables PWM2TE.csv and RPM2POWER.csv not found at {path}; set {DATA_ENV}")
    return path


def test_shipped_asset_thrust_and_power_come_from_the_paper_s_table(reference_tables):
    # The shipped (paper's) robot's rotor polynomials are a fresh fit of PWM2TE.csv at the description's reference
    # voltage, and the asset names that table as their source.
    stage = open_stage(DEFAULT_ASSET)
    robot = load_robot_params(stage)
    voltage = RobotDescription().propulsion.reference_voltage.value
    cal = fit_propulsion_table(reference_tables / "PWM2TE.csv", voltage)
    for side, arm in enumerate(("left_arm", "right_arm")):
        source = stage.GetPrimAtPath(f"/DoubleBee/{arm}").GetAttribute("dbee:rotor:calibrationSource").Get()
        assert source.startswith("reference/doublebee/PWM2TE.csv"), source
        # rtol 1e-10: the least-squares fit differs between LAPACK builds (see the 5-inch test above).
        np.testing.assert_allclose(robot.thrust_polynomial[side], cal.thrust.coefficients, rtol=1e-10)
        np.testing.assert_allclose(robot.power_polynomial[side], cal.power.coefficients, rtol=1e-10)
        assert robot.valid_pwm_range[side] == cal.thrust.pwm_range == (1000.0, 2000.0)
    assert robot.reference_voltage == pytest.approx((voltage, voltage))
    # The table's own points, through the asset: 11 points, the fit within 0.01 N and 4 W of every one.
    table = np.loadtxt(reference_tables / "PWM2TE.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose([robot.thrust(p) for p in table[:, 0]], table[:, 1], atol=0.01)
    np.testing.assert_allclose(cal.power(table[:, 0]), table[:, 2], atol=4.0)
    # What that makes of the 3.2182 kg robot (build_asset.py prints it): hover at 1578.5 us on 717 W for both
    # rotors, thrust/weight 2.10 at 2000 us, from the weight and the fit alone.
    hover = cal.hover_pwm(robot.total_mass * 9.81 / 2.0)
    assert robot.hover_pwm() == pytest.approx(hover, abs=0.25)
    assert hover == pytest.approx(1578.5, abs=0.5) and 2.0 * cal.power(hover) == pytest.approx(717.0, abs=2.0)
    assert 2.0 * cal.thrust(2000.0) / (robot.total_mass * 9.81) == pytest.approx(2.10, abs=0.005)


def test_shipped_asset_wheel_power_comes_from_the_paper_s_table(reference_tables):
    # P_rpm is the quadratic fit of RPM2POWER.csv, held beyond the table's top speed (300 1/min).
    robot = load_robot_params(open_stage(DEFAULT_ASSET))
    model, error, top_rpm = fit_wheel_power_table(reference_tables / "RPM2POWER.csv")
    assert top_rpm == 300.0 and error < 0.1  # the table is a straight line from 72 W to 8.7 W, to its ~ rounding
    for side in range(2):
        np.testing.assert_allclose(robot.wheel_power_polynomial[side], model.coefficients, rtol=1e-10)
        assert robot.wheel_power_speed_limit[side] == top_rpm
    assert np.polyval(robot.wheel_power_polynomial[0], 0.0) == pytest.approx(72.0, abs=0.1)  # stall
    assert np.polyval(robot.wheel_power_polynomial[0], 300.0) == pytest.approx(8.7, abs=0.1)


# ------------------------------------------------------------------------------------------------------
# synthetic exports: error paths and the sag rule


def test_missing_column_names_file_and_column(tmp_path):
    path = write_csv(tmp_path / "no_thrust.csv", [[1000, 11.0, 1.0, 11.0, 3000]], COLUMNS[:1] + COLUMNS[2:])
    with pytest.raises(CalibrationError) as info:
        read_bench_csv(path)
    assert str(path) in str(info.value) and "Thrust (gf)" in str(info.value)


def test_non_numeric_value_names_file_and_line(tmp_path):
    rows = [[1000, 10.0, 11.0, 1.0, 11.0, 3000], [1100, "n/a", 11.0, 1.0, 11.0, 3000]]
    path = write_csv(tmp_path / "bad_value.csv", rows)
    with pytest.raises(CalibrationError) as info:
        read_bench_csv(path)
    assert f"{path}:3" in str(info.value)  # header is line 1, the bad row line 3


def test_empty_and_absent_files(tmp_path):
    with pytest.raises(CalibrationError, match="no data rows"):
        read_bench_csv(write_csv(tmp_path / "empty.csv", []))
    with pytest.raises(CalibrationError, match="not found"):
        read_bench_csv(tmp_path / "absent.csv")


def test_sag_rule_drops_everything_after_the_first_sagged_point(tmp_path):
    # Ten points; the 7th sags 9 % (past the 5 % limit), the later ones recover to full voltage but must
    # still be dropped. Kept points lie exactly on a known quartic, dropped ones far off it, so the fit
    # recovers the quartic only if exactly the first six points are used.
    pwm = np.linspace(1000.0, 1900.0, 10)
    true = np.array([0.1, -0.05, 0.4, 2.0, 1.5])
    thrust_n = np.polyval(true, normalise_pwm(pwm))
    thrust_n[6:] += 5.0
    voltage = np.full(10, 11.0)
    voltage[6] = 11.0 * (1.0 - SAG_LIMIT) - 0.5
    rows = [[p, t / GRAM_FORCE, v, 2.0, 22.0 + p / 100, 5000] for p, t, v in zip(pwm, thrust_n, voltage, strict=True)]
    cal = fit_rotor(read_bench_csv(write_csv(tmp_path / "sag.csv", rows)))
    assert cal.dropped_points == 4
    assert cal.thrust.samples == 6 and cal.thrust.pwm_range == (pwm[0], pwm[5])
    np.testing.assert_allclose(cal.thrust.coefficients, true, atol=1e-8)  # exact data, float64 lstsq
    assert cal.thrust.rmse < 1e-9
    assert cal.voltage == 11.0  # no-load voltage: the lowest-PWM point


def test_sag_within_limit_keeps_every_point(tmp_path):
    # A 4 % sag is inside the rule: nothing is dropped.
    pwm = np.linspace(1000.0, 2000.0, 8)
    voltage = np.linspace(11.0, 11.0 * 0.96, 8)
    rows = [[p, 100 + p / 10, v, 2.0, 20.0, 5000] for p, v in zip(pwm, voltage, strict=True)]
    cal = fit_rotor(read_bench_csv(write_csv(tmp_path / "mild.csv", rows)))
    assert cal.dropped_points == 0 and cal.thrust.samples == 8


def test_fit_needs_more_points_than_the_degree():
    with pytest.raises(CalibrationError, match="more than 4 points"):
        fit_polynomial(np.array([1000.0, 1200.0, 1400.0, 1600.0]), np.ones(4), "N")
