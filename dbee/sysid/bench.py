"""The real case: the supply-voltage effect that a PWM-only rotor model does not declare, on thrust-stand data.

The declared model is dbee's: per motor/propeller, degree-4 polynomials thrust(pwm) [N] and power(pwm) [W]
fitted by :func:`dbee.calibration.fit_rotor` on the sweeps of one pack (``fit_pack``, default "11" = 3S).
The sweeps of the other pack (``test_pack``, default "7" = 2S) of the same motor/propeller are then predicted
by those polynomials, and screening + identification look for what the residual is made of. Held-out: groups
are motors, so every motor's error "after" comes from effect parameters fitted on the other motors only.

Rows of a test sweep outside the PWM range its polynomial was fitted on are left out (the polynomials are
not valid there; the fit range ends where the fit sweep's supply sagged, see ``fit_rotor``), and reported.

An export is recognised by its columns (:data:`EXPORT_COLUMNS`, whatever else it holds: RCbenchmark's Torque,
Servo, Accel or Mechanical Power columns are ignored), not by its name. Which motor, propeller and pack it
measured comes, in this order, from flags (:func:`bench_files`'s ``motor``, ``prop``, ``pack``), from a sidecar
``<export stem>.json`` beside it (``{"motor": "c", "prop": "4", "pack": "11"}``), or from the data folder's
file-name convention ``<motor letter><prop digit>_<pack>.csv`` (e.g. ``c4_11.csv``).
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbee.calibration import CalibrationError, RotorCalibration, fit_rotor, read_bench_csv
from dbee.sysid.effects import CommandDelay, Effect, RotorLag, SupplyVoltage
from dbee.sysid.identify import Dataset, Identification, identify
from dbee.sysid.logs import BENCH_CSV_COLUMNS, LogError, read_bench_csv_table

PACKS = {"11": "3S (11.1 V nominal)", "7": "2S (7.4 V nominal)"}
FILE_NAME = re.compile(r"^(?P<motor>[a-z])(?P<prop>\d+)_(?P<pack>\d+)$")
EXPORT_COLUMNS = ("Time (s)", *BENCH_CSV_COLUMNS.values())
"""Columns a thrust-stand export must have: the stand's clock and what the declared model is fitted on."""
SIDECAR_KEYS = ("motor", "prop", "pack")
SCREENED = ("voltage", "pwm", "current")
"""Regressors the bench residual is screened against: supply voltage [V], ESC PWM [µs], current [A]."""


class BenchError(ValueError):
    """Bench files that cannot be analysed; the message names the file or pack and the fix."""


@dataclass(frozen=True)
class BenchFile:
    """One thrust-stand export and what it measured: motor, propeller, pack (see the module docstring)."""

    path: Path
    motor: str
    prop: str
    pack: str

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def combo(self) -> str:
        # the data folder's short ids read as before ("c4"); free-form names stay apart ("EMAX 2205/5x4")
        short = len(self.motor) == 1 and self.prop.isdigit()
        return f"{self.motor}{self.prop}" if short else f"{self.motor}/{self.prop}"


def missing_columns(path: str | Path) -> list[str]:
    """The :data:`EXPORT_COLUMNS` the CSV at ``path`` lacks (reads its header line only)."""
    try:
        with Path(path).open(encoding="utf-8-sig", newline="") as handle:
            header = next(csv.reader(handle), [])
    except (OSError, UnicodeDecodeError) as exc:
        raise BenchError(f"{path}: cannot read it as a CSV ({exc})") from exc
    return [c for c in EXPORT_COLUMNS if c not in header]


def _sidecar(path: Path) -> dict[str, str]:
    sidecar = path.with_suffix(".json")
    if not sidecar.is_file():
        return {}
    try:
        data = json.loads(sidecar.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BenchError(f"{sidecar}: not readable JSON ({exc}); write {_SIDECAR_EXAMPLE}") from exc
    if not isinstance(data, dict) or set(data) - set(SIDECAR_KEYS):
        extra = sorted(set(data) - set(SIDECAR_KEYS)) if isinstance(data, dict) else type(data).__name__
        raise BenchError(f"{sidecar}: unknown key(s) {extra}; a sidecar holds only {_SIDECAR_EXAMPLE}")
    bad = [k for k, v in data.items() if not isinstance(v, (str, int)) or not str(v).strip()]
    if bad:
        raise BenchError(f"{sidecar}: {bad[0]} must be a non-empty string or integer, e.g. {_SIDECAR_EXAMPLE}")
    return {k: str(v).strip() for k, v in data.items()}


_SIDECAR_EXAMPLE = '{"motor": "c", "prop": "4", "pack": "11"}'


def parse_name(path: str | Path, motor: str | None = None, prop: str | None = None, pack: str | None = None,
               ) -> BenchFile:  # fmt: skip
    """The :class:`BenchFile` of the export at ``path``: checked by its columns, its motor, propeller and pack
    from the arguments, else its sidecar, else its file name (see the module docstring)."""
    path = Path(path)
    missing = missing_columns(path)
    if missing:
        raise BenchError(f"{path}: not a thrust-stand export: no column(s) {missing} (an RCbenchmark export has them)")
    match = FILE_NAME.match(path.stem)
    named = {k: match[k] for k in SIDECAR_KEYS} if match else {}
    given = {k: v for k, v in (("motor", motor), ("prop", prop), ("pack", pack)) if v is not None}
    found = {**named, **_sidecar(path), **given}
    absent = [k for k in SIDECAR_KEYS if k not in found]
    if absent:
        raise BenchError(
            f"{path}: {', '.join(absent)} not known: give them as --{' --'.join(absent)}, in "
            f"{path.with_suffix('.json').name} beside it ({_SIDECAR_EXAMPLE}), or name the file "
            "<motor letter><prop digit>_<pack>.csv, e.g. c4_11.csv"
        )
    return BenchFile(path, found["motor"], found["prop"], found["pack"])


def bench_files(path: str | Path, motor: str | None = None, prop: str | None = None, pack: str | None = None,
                ) -> tuple[list[BenchFile], list[str]]:  # fmt: skip
    """The exports of a directory (each CSV with :data:`EXPORT_COLUMNS`), or one export (``motor``, ``prop``,
    ``pack`` override what its sidecar or name say) plus its siblings of the same motor/propeller at other
    packs; and what was left out, and why (a directory's other CSVs, siblings nothing identifies)."""
    path = Path(path)
    excluded: list[str] = []
    if path.is_dir():
        if (motor, prop, pack) != (None, None, None):
            raise BenchError(f"{path}: motor/prop/pack name one export; give the file, or sidecars in the folder")
        files = []
        for csv_path in sorted(path.glob("*.csv")):
            gaps = missing_columns(csv_path)
            if gaps:
                excluded.append(f"{csv_path.name}: not a thrust-stand export (no column(s) {gaps})")
            else:
                files.append(parse_name(csv_path))
        if not files:
            raise BenchError(f"{path}: no thrust-stand .csv export in this directory ({'; '.join(excluded[:3])})")
        return files, excluded
    if not path.is_file():
        raise BenchError(f"{path}: not found; give a thrust-stand .csv or a directory of them")
    one = parse_name(path, motor, prop, pack)
    siblings = [one]
    for other in sorted(path.parent.glob("*.csv")):
        if other.resolve() == path.resolve() or missing_columns(other):
            continue
        try:
            found = parse_name(other)
        except BenchError:
            excluded.append(f"{other.name}: beside {path.name}, but nothing says its motor, prop and pack")
            continue
        if found.combo == one.combo:
            siblings.append(found)
    return sorted(siblings, key=lambda f: (f.pack != one.pack, f.pack)), excluded


def bench_library() -> list[Effect]:
    """Candidates on bench data: supply voltage, rotor lag and command delay, for thrust and power.

    The stand holds each PWM step for ~2 s, so lag and delay (bounded by what a rotor can have) should not be
    found: they are in the library so that selection has to reject them.
    """
    return [
        SupplyVoltage("thrust"), SupplyVoltage("power"),
        RotorLag("thrust", power_law=2.0), RotorLag("power", power_law=3.0),
        CommandDelay("thrust"), CommandDelay("power"),
    ]  # fmt: skip


@dataclass(frozen=True)
class BenchData:
    """Test-pack rows with their declared predictions, as one Dataset per output."""

    thrust: Dataset
    power: Dataset
    fit_pack: str
    test_pack: str
    calibrations: dict[str, RotorCalibration]  # motor+prop -> the fit-pack calibration
    in_sample: dict[str, np.ndarray]  # fit-pack rows used by the fits: voltage [V], thrust/power residual
    excluded: list[str]


def build_bench_data(
    files: list[BenchFile],
    fit_pack: str = "11",
    test_pack: str = "7",
    reference: str = "no_load",
    excluded: list[str] | None = None,
) -> BenchData:
    """Fit the declared polynomials on ``fit_pack`` sweeps; predict the ``test_pack`` sweeps of the same combos.
    ``excluded``: what was already left out (:func:`bench_files`), reported with the rest."""
    by_key = {(f.combo, f.pack): f for f in files}
    packs = sorted({f.pack for f in files})
    for label, pack in (("fit_pack", fit_pack), ("test_pack", test_pack)):
        if pack not in packs:
            raise BenchError(f"{label}={pack!r}: no sweeps at that pack; the files have packs {packs}")
    excluded = list(excluded or [])
    rows: dict[str, list[np.ndarray]] = {}
    calibrations: dict[str, RotorCalibration] = {}
    in_sample: dict[str, list[np.ndarray]] = {"voltage": [], "thrust": [], "power": []}

    def add(name: str, value) -> None:
        rows.setdefault(name, []).append(np.asarray(value, dtype=np.float64))

    for test in (f for f in files if f.pack == test_pack):
        fitted = by_key.get((test.combo, fit_pack))
        if fitted is None:
            excluded.append(f"{test.name}: no {fit_pack} sweep of {test.combo} to fit the declared model on")
            continue
        try:
            run = read_bench_csv(fitted.path)
            cal = fit_rotor(run)
            table = read_bench_csv_table(test.path)
        except (CalibrationError, LogError) as exc:
            excluded.append(f"{test.name}: {exc}")
            continue
        calibrations[test.combo] = cal
        used = (run.pwm >= cal.thrust.pwm_range[0]) & (run.pwm <= cal.thrust.pwm_range[1])
        in_sample["voltage"].append(run.voltage[used])
        in_sample["thrust"].append(run.thrust[used] - cal.thrust(run.pwm[used]))
        in_sample["power"].append(run.power[used] - cal.power(run.pwm[used]))
        pwm = table["BENCH.pwm"]
        lo, hi = cal.thrust.pwm_range
        keep = (pwm >= lo) & (pwm <= hi)
        if (~keep).any():
            excluded.append(
                f"{test.name}: {int((~keep).sum())} row(s) at PWM {sorted(pwm[~keep].tolist())} µs outside the "
                f"declared fit's range [{lo:.0f}, {hi:.0f}] µs"
            )
        if keep.sum() < 2:
            continue
        count = int(keep.sum())
        add("pwm", pwm[keep])
        add("time", table.time[keep])
        add("voltage", table["BENCH.voltage"][keep])
        add("current", table["BENCH.current"][keep])
        if reference == "sweep":
            add("reference_voltage", np.interp(pwm[keep], run.pwm[used], run.voltage[used]))
        else:
            add("reference_voltage", np.full(count, cal.voltage))
        add("thrust", table["BENCH.thrust"][keep])
        add("power", table["BENCH.power"][keep])
        add("declared_thrust", cal.thrust(pwm[keep]))
        add("declared_power", cal.power(pwm[keep]))
        rows.setdefault("segment", []).append(np.full(count, test.name))
        rows.setdefault("motor", []).append(np.full(count, test.motor))
    if not rows:
        raise BenchError(f"no {test_pack} sweep has a {fit_pack} sweep to pair with: " + "; ".join(excluded[:5]))
    joined = {k: np.concatenate(v) for k, v in rows.items()}
    columns = {k: joined[k] for k in ("pwm", "time", "voltage", "current", "reference_voltage")}

    def dataset(output: str, unit: str) -> Dataset:
        return Dataset(
            output, unit, joined[output], joined[f"declared_{output}"], columns, joined["segment"], joined["motor"]
        )

    return BenchData(
        thrust=dataset("thrust", "N"),
        power=dataset("power", "W"),
        fit_pack=fit_pack,
        test_pack=test_pack,
        calibrations=calibrations,
        in_sample={k: np.concatenate(v) for k, v in in_sample.items()},
        excluded=excluded,
    )


@dataclass(frozen=True)
class BenchAnalysis:
    """The bench data set and the identification of each output on it."""

    data: BenchData
    results: dict[str, Identification]  # "thrust", "power"
    source: Path

    @property
    def heldout(self) -> str:
        """How the held-out errors were made (the split identify() used for these groups and segments)."""
        motors = sorted(set(self.data.thrust.groups.tolist()))
        sweeps = len(set(self.data.thrust.segments.tolist()))
        if len(motors) >= 2:
            return (f"leave one motor out ({len(motors)} motors): every motor's 'after' error uses effect parameters "
                    "fitted on the other motors only")  # fmt: skip
        if sweeps >= 2:
            return f"one motor only ({motors[0]}): leave one sweep out ({sweeps} sweeps), no motor held out"
        return f"one sweep only: five contiguous blocks of its {self.data.thrust.n} rows, each left out in turn"

    @property
    def effects(self) -> list:
        return [e for ident in self.results.values() for e in ident.effects]


def analyse_bench(
    path: str | Path,
    *,
    fit_pack: str = "11",
    test_pack: str = "7",
    reference: str = "no_load",
    bootstrap: int = 200,
    seed: int = 0,
    motor: str | None = None,
    prop: str | None = None,
    pack: str | None = None,
) -> BenchAnalysis:
    """Fit the declared model on ``fit_pack``, identify what it misses on ``test_pack`` (thrust and power);
    ``motor``, ``prop``, ``pack``: what a single export ``path`` measured (see :func:`bench_files`)."""
    files, excluded = bench_files(path, motor, prop, pack)
    data = build_bench_data(files, fit_pack, test_pack, reference, excluded)
    library = bench_library()
    results = {
        name: identify(dataset, library, regressors=SCREENED, inputs=("pwm",), bootstrap=bootstrap, seed=seed)
        for name, dataset in (("thrust", data.thrust), ("power", data.power))
    }
    return BenchAnalysis(data, results, Path(path))
