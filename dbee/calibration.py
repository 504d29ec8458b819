"""Rotor and wheel calibration from real bench data.

The paper fits degree-4 polynomials PWM -> thrust and PWM -> electrical power to hardware bench tests
(SPEC §1, eq. pwmtothrust). dbee fits the same form to the public thrust-stand measurements in
``$DBEE_DATA/bench/strawson`` (RCbenchmark 1520 exports, see that folder's README).

Numerics: the paper writes ``f = sum_k c_k pwm^(4-k)`` with pwm in µs. With pwm ~ 2000, pwm^4 ~ 1.6e13
and the float32 kernels would lose every digit to cancellation, so dbee fits and evaluates in the
normalised variable ``x = (pwm - 1500 µs) / 500 µs`` in [-1, 1]. :func:`raw_pwm_coefficients`
converts to the paper's raw-µs form for comparison.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GRAM_FORCE = 9.80665e-3
"""One gram-force [N] (the stand reports thrust in gf)."""

PWM_CENTER = 1500.0
"""Centre of the normalised PWM variable [µs]."""
PWM_HALF_RANGE = 500.0
"""Half-range of the normalised PWM variable [µs]: x = (pwm - 1500) / 500."""

DATA_ENV = "DBEE_DATA"


def data_dir() -> Path:
    """Root of the measured data: ``$DBEE_DATA``, else ``../shared/data`` beside the repository."""
    env = os.environ.get(DATA_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[1].parent / "shared" / "data"


class CalibrationError(ValueError):
    """Bad bench data or a request outside a fit's validity."""


@dataclass(frozen=True)
class BenchRun:
    """One thrust-stand sweep: a motor, a propeller, a battery; arrays of shape (n,)."""

    name: str
    pwm: np.ndarray  # [µs]
    thrust: np.ndarray  # [N]
    voltage: np.ndarray  # [V]
    current: np.ndarray  # [A]
    power: np.ndarray  # [W]
    rpm: np.ndarray  # [1/min], electrical speed as reported by the stand

    @property
    def no_load_voltage(self) -> float:
        """Voltage [V] at the lowest throttle (least sag)."""
        return float(self.voltage[np.argmin(self.pwm)])


_COLUMNS = {
    "pwm": "ESC signal (µs)",
    "thrust": "Thrust (gf)",
    "voltage": "Voltage (V)",
    "current": "Current (A)",
    "power": "Electrical Power (W)",
    "rpm": "Motor Electrical Speed (RPM)",
}


def read_bench_csv(path: str | Path) -> BenchRun:
    """Read an RCbenchmark CSV export into SI units; raise naming the file and column on bad data."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: bench file not found (set {DATA_ENV} to the data folder)")
    with path.open(encoding="utf-8-sig", newline="") as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        raise CalibrationError(f"{path}: no data rows")
    missing = [col for col in _COLUMNS.values() if col not in rows[0]]
    if missing:
        raise CalibrationError(f"{path}: missing column(s) {missing}; expected an RCbenchmark export")
    values: dict[str, list[float]] = {key: [] for key in _COLUMNS}
    for line, row in enumerate(rows, start=2):
        try:
            parsed = {key: float(row[col]) for key, col in _COLUMNS.items()}
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}:{line}: non-numeric value ({exc})") from exc
        for key, value in parsed.items():
            values[key].append(value)
    arrays = {key: np.asarray(v, dtype=np.float64) for key, v in values.items()}
    arrays["thrust"] = arrays["thrust"] * GRAM_FORCE
    order = np.argsort(arrays["pwm"])
    return BenchRun(name=path.stem, **{key: a[order] for key, a in arrays.items()})


def normalise_pwm(pwm: np.ndarray | float) -> np.ndarray:
    """Normalised PWM x = (pwm - 1500) / 500 [-]."""
    return (np.asarray(pwm, dtype=np.float64) - PWM_CENTER) / PWM_HALF_RANGE


@dataclass(frozen=True)
class PolynomialFit:
    """``y = sum_k coefficients[k] * x^(4-k)``, x the normalised PWM; valid on ``pwm_range`` [µs]."""

    coefficients: tuple[float, ...]
    pwm_range: tuple[float, float]
    rmse: float
    max_error: float
    unit: str
    samples: int

    def __call__(self, pwm: np.ndarray | float, *, extrapolate: bool = False) -> np.ndarray:
        """Evaluate at ``pwm`` [µs]; refuses PWM outside the validity range unless ``extrapolate``."""
        pwm = np.asarray(pwm, dtype=np.float64)
        lo, hi = self.pwm_range
        if not extrapolate and (np.any(pwm < lo - 1e-9) or np.any(pwm > hi + 1e-9)):
            raise CalibrationError(
                f"PWM outside the fit's validity range [{lo:.0f}, {hi:.0f}] µs "
                f"(got {pwm.min():.0f}..{pwm.max():.0f}); pass extrapolate=True to accept it"
            )
        return np.polyval(self.coefficients, normalise_pwm(pwm))


def fit_polynomial(pwm: np.ndarray, y: np.ndarray, unit: str, degree: int = 4) -> PolynomialFit:
    """Least-squares degree-4 fit in normalised PWM, with RMSE and max error on the fitted points."""
    if len(pwm) <= degree:
        raise CalibrationError(f"need more than {degree} points for a degree-{degree} fit, got {len(pwm)}")
    coefficients = np.polyfit(normalise_pwm(pwm), y, degree)
    residual = np.polyval(coefficients, normalise_pwm(pwm)) - y
    return PolynomialFit(
        coefficients=tuple(float(c) for c in coefficients),
        pwm_range=(float(np.min(pwm)), float(np.max(pwm))),
        rmse=float(np.sqrt(np.mean(residual**2))),
        max_error=float(np.max(np.abs(residual))),
        unit=unit,
        samples=len(pwm),
    )


def raw_pwm_coefficients(coefficients: tuple[float, ...]) -> tuple[float, ...]:
    """Convert normalised-x coefficients to the paper's raw-µs form ``sum c_k pwm^(4-k)`` (float64)."""
    poly = np.poly1d([0.0])
    x = np.poly1d([1.0 / PWM_HALF_RANGE, -PWM_CENTER / PWM_HALF_RANGE])
    for k, c in enumerate(coefficients):
        poly = poly + c * x ** (len(coefficients) - 1 - k)
    return tuple(float(c) for c in poly.coeffs)


@dataclass(frozen=True)
class RotorCalibration:
    """Fitted thrust [N] and electrical power [W] curves of one motor/propeller/battery combination."""

    run: str
    thrust: PolynomialFit
    power: PolynomialFit
    voltage: float  # [V], no-load supply voltage of the sweep
    dropped_points: int  # points excluded for supply sag (see fit_rotor)

    def hover_pwm(self, thrust_per_rotor: float) -> float:
        """PWM [µs] at which one rotor gives ``thrust_per_rotor`` [N]; raises if out of the fit's range."""
        lo, hi = self.thrust.pwm_range
        grid = np.linspace(lo, hi, 4001)
        thrust = self.thrust(grid)
        if thrust_per_rotor > thrust.max() or thrust_per_rotor < thrust.min():
            raise CalibrationError(
                f"{self.run}: {thrust_per_rotor:.2f} N per rotor is outside the fitted thrust range "
                f"[{thrust.min():.2f}, {thrust.max():.2f}] N"
            )
        return float(grid[np.argmax(thrust >= thrust_per_rotor)])


SAG_LIMIT = 0.05
"""Largest supply sag [-] (fraction of the no-load voltage) a point may have and still belong to the
PWM-only fit. Points past it measure the supply-voltage effect, not the rotor; the sysid loop models that."""


def fit_rotor(run: BenchRun, sag_limit: float = SAG_LIMIT) -> RotorCalibration:
    """Fit thrust and power of one sweep, leaving out points whose supply sagged more than ``sag_limit``."""
    keep = run.voltage >= (1.0 - sag_limit) * run.no_load_voltage
    # A sagged point ends the usable sweep: later points sag at least as much on a draining pack.
    if not keep.all():
        keep[np.argmin(keep) :] = False
    pwm = run.pwm[keep]
    return RotorCalibration(
        run=run.name,
        thrust=fit_polynomial(pwm, run.thrust[keep], "N"),
        power=fit_polynomial(pwm, run.power[keep], "W"),
        voltage=run.no_load_voltage,
        dropped_points=int((~keep).sum()),
    )


@dataclass(frozen=True)
class RotorChoice:
    """The bench run chosen for the robot and the figures the choice was judged by."""

    calibration: RotorCalibration
    hover_pwm: float  # [µs]
    hover_power_total: float  # [W], both rotors
    thrust_to_weight: float  # [-], both rotors at the top of the validity range
    candidates: int


def select_rotor(
    bench_dir: str | Path,
    robot_mass: float,
    *,
    gravity: float = 9.81,
    min_thrust_to_weight: float = 2.0,
    pwm_span: tuple[float, float] = (1000.0, 2000.0),
    max_span_gap: float = 0.0,
) -> RotorChoice:
    """Pick the sweep that suits a two-rotor robot of ``robot_mass`` [kg].

    Rules, in order: the fit must cover ``pwm_span`` to within ``max_span_gap`` µs at both ends (the
    simulator evaluates the whole ESC range) with thrust increasing; both rotors must lift at least
    ``min_thrust_to_weight`` times the weight; among those, the lowest hover power wins (the paper's
    subject is energy).
    """
    files = sorted(Path(bench_dir).glob("*.csv"))
    if not files:
        raise CalibrationError(f"{bench_dir}: no bench CSV files (set {DATA_ENV})")
    thrust_per_rotor = robot_mass * gravity / 2.0
    best: RotorChoice | None = None
    for path in files:
        cal = fit_rotor(read_bench_csv(path))
        lo, hi = cal.thrust.pwm_range
        if lo - pwm_span[0] > max_span_gap or pwm_span[1] - hi > max_span_gap:
            continue
        grid = np.linspace(lo, hi, 501)
        if np.any(np.diff(cal.thrust(grid)) <= 0.0):
            continue
        max_thrust = float(cal.thrust(hi))
        if 2.0 * max_thrust < min_thrust_to_weight * robot_mass * gravity:
            continue
        pwm = cal.hover_pwm(thrust_per_rotor)
        power = 2.0 * float(cal.power(pwm))
        choice = RotorChoice(cal, pwm, power, 2.0 * max_thrust / (robot_mass * gravity), len(files))
        if best is None or power < best.hover_power_total:
            best = choice
    if best is None:
        raise CalibrationError(f"no bench run in {bench_dir} meets the rules for a {robot_mass} kg robot")
    return best


REFERENCE_TABLES = Path("reference") / "doublebee"
"""The paper's own propulsion and wheel tables, below :func:`data_dir` (their README gives origin and licence)."""


def _read_table(path: Path, columns: tuple[str, ...]) -> np.ndarray:
    """Rows of a small CSV table as floats, shape (n, len(columns)); ``~`` (approximate) marks and words after a
    number (``0 (stall)``) are dropped; raise naming the file, the line and the column on anything else."""
    if not path.is_file():
        raise CalibrationError(f"{path}: table not found (set {DATA_ENV} to the data folder)")
    with path.open(encoding="utf-8-sig", newline="") as handle:
        rows = list(csv.reader(handle))
    if not rows or tuple(c.strip() for c in rows[0]) != columns:
        raise CalibrationError(f"{path}: header {rows[0] if rows else None} is not {list(columns)}")
    out = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(columns):
            raise CalibrationError(f"{path}:{line}: {len(row)} fields, expected {len(columns)}")
        try:
            out.append([float(cell.strip().lstrip("~").split(" ")[0]) for cell in row])
        except ValueError as exc:
            raise CalibrationError(f"{path}:{line}: non-numeric value ({exc})") from exc
    if len(out) < 2:
        raise CalibrationError(f"{path}: needs at least two data rows, got {len(out)}")
    table = np.asarray(out, dtype=np.float64)
    return table[np.argsort(table[:, 0])]


def fit_propulsion_table(path: str | Path, reference_voltage: float) -> RotorCalibration:
    """Fit thrust per propeller [N] and electrical power [W] of ``PWM2TE.csv`` (the paper's own table: ESC signal
    [µs], ``Thrust (N)``, ``Power (W)``) in the degree-4 form of SPEC §1, as :func:`fit_rotor` fits a bench sweep.

    The table records no supply voltage; ``reference_voltage`` [V] is the pack the fit is said to hold at (the
    voltage effect stays off until the sysid loop identifies it). Every row is kept: the table has no sag column.
    """
    path = Path(path)
    table = _read_table(path, ("PWM", "Thrust (N)", "Power (W)"))
    pwm, thrust, power = table.T
    if np.any(np.diff(thrust) <= 0.0) or np.any(np.diff(power) <= 0.0):
        raise CalibrationError(f"{path}: thrust and power must increase with PWM")
    return RotorCalibration(
        run=str(path.name),
        thrust=fit_polynomial(pwm, thrust, "N"),
        power=fit_polynomial(pwm, power, "W"),
        voltage=float(reference_voltage),
        dropped_points=0,
    )


@dataclass(frozen=True)
class WheelPowerModel:
    """Wheel electrical power P_rpm(n) = sum_k c_k n^(2-k) [W], n = |wheel speed| in rpm."""

    coefficients: tuple[float, float, float]

    def __call__(self, rpm: np.ndarray | float) -> np.ndarray:
        return np.polyval(self.coefficients, np.abs(np.asarray(rpm, dtype=np.float64)))


def wheel_power_model(
    idle_power: float, no_load_power: float, no_load_rpm: float, quadratic_share: float = 0.5
) -> WheelPowerModel:
    """Speed-only wheel power, the form the paper's P_rpm has: ``idle + a·n + b·n²``.

    No wheel-motor data is published, so the curve comes from a motor's datasheet figures: ``idle_power``
    [W] (driver and encoder at standstill) and ``no_load_power`` [W] at ``no_load_rpm`` [1/min]. The
    rise above idle is split between a linear (Coulomb friction, iron loss) and a quadratic (viscous,
    windage) part by ``quadratic_share``. Like the paper's model it ignores load torque: the power drawn
    to push the robot up a step is not in it (a residual the sysid loop can find).
    """
    if not (no_load_power > idle_power >= 0.0 and no_load_rpm > 0.0 and 0.0 <= quadratic_share <= 1.0):
        raise CalibrationError("wheel power model needs no_load_power > idle_power >= 0, rpm > 0, share in [0, 1]")
    rise = no_load_power - idle_power
    quadratic = quadratic_share * rise / no_load_rpm**2
    linear = (1.0 - quadratic_share) * rise / no_load_rpm
    return WheelPowerModel((quadratic, linear, idle_power))


def fit_wheel_power_table(path: str | Path) -> tuple[WheelPowerModel, float, float]:
    """SPEC §1's ``P_rpm`` fitted to ``RPM2POWER.csv`` (wheel speed [1/min], electrical power [W]) in its quadratic
    form; returns the model, the fit's largest error [W] and the table's top speed [1/min], where the asset holds
    the power (``dbee:wheel:powerSpeedLimit``: no extrapolation beyond the data)."""
    path = Path(path)
    table = _read_table(path, ("Wheel speed (RPM)", "electrical power (W)"))
    rpm, power = table.T
    coefficients = np.polyfit(rpm, power, 2)
    error = float(np.max(np.abs(np.polyval(coefficients, rpm) - power)))
    return WheelPowerModel(tuple(float(c) for c in coefficients)), error, float(rpm.max())


def rpm_from_rad_per_s(omega: float) -> float:
    """Speed [1/min] from angular speed [rad/s]: 60/(2π)·|ω|, the conversion of SPEC §1."""
    return 60.0 / (2.0 * math.pi) * abs(omega)
