"""Identify the effect(s) the declared model is missing: forward selection over a library of candidates.

Data: a :class:`Dataset`, one measured output (n,) with the declared model's prediction (n,) for the same rows,
regressor columns, segment labels (contiguous, time-ordered runs or flights) and group labels (the units of the
held-out split: motors, flights). Selection, one effect at a time (greedy forward selection, the sparse
regression of this library):

1. every applicable candidate (its output matches, its columns exist) is fitted on all rows together with the
   effects already accepted: linear effects by least squares (clipped to their physical bounds), one-parameter
   effects by output error (a grid over the bounds, then golden-section search), several effects by
   coordinate descent;
2. it must pass an information criterion, BIC = n ln(RSS/n) + k ln n (Gaussian i.i.d. residuals assumed), by
   at least ``min_bic_drop`` (10: "very strong" evidence on the Kass–Raftery scale), AND a held-out check:
   refitted without each group in turn, it must cut the error on the left-out groups by ``min_heldout_gain``;
3. its estimate must lie inside the physical bounds (not pinned to one: a candidate that wants an unphysical
   value is the wrong effect), and its bootstrap interval (segments resampled with replacement) must exclude
   the parameter's null value.

The best passing candidate (lowest held-out error) is accepted and the search repeats. The held-out residual
of the final model is screened; regressors that still carry structure are returned in ``unexplained``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from dbee.sysid.effects import Effect
from dbee.sysid.screening import Screening, default_folds, screen

MIN_BIC_DROP = 10.0
MIN_HELDOUT_GAIN = 0.05
"""Relative drop of held-out RMSE [-] a candidate must give: 5 %, so that an effect fitted to noise (which moves
the held-out error by well under 1 % on the data sets here) is never proposed."""
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Dataset:
    """One output of the model on n rows. Arrays have shape (n,); ``columns`` are regressors in SI units."""

    output: str
    unit: str
    measured: np.ndarray
    declared: np.ndarray
    columns: Mapping[str, np.ndarray]  # name -> (n,) or (n, ...) (e.g. a command history per row)
    segments: np.ndarray
    groups: np.ndarray | None = None
    starts: np.ndarray | None = None  # computed from segments when not given

    def __post_init__(self) -> None:
        n = len(self.measured)
        for label, array in (("measured", self.measured), ("declared", self.declared)):
            if np.shape(array) != (n,) or not np.all(np.isfinite(array)):
                raise ValueError(f"Dataset {self.output!r}: {label} must be finite with shape ({n},)")
        for label, array in (("segments", self.segments), ("groups", self.groups)):
            if array is not None and np.shape(array) != (n,):
                raise ValueError(f"Dataset {self.output!r}: {label} must have shape ({n},), got {np.shape(array)}")
        for name, array in self.columns.items():  # (n,) regressors; (n, ...) for per-row histories
            if np.ndim(array) < 1 or np.shape(array)[0] != n:
                shape = np.shape(array)
                raise ValueError(f"Dataset {self.output!r}: column {name!r} has shape {shape}, not ({n}, ...)")
        if n < 1:
            raise ValueError(f"Dataset {self.output!r}: no rows")
        segments = np.asarray(self.segments)
        if self.starts is not None and (np.shape(self.starts) != (n,) or not self.starts[0]):
            raise ValueError(f"Dataset {self.output!r}: starts must be bool of shape ({n},) with starts[0] True")
        if self.starts is None:
            starts = np.ones(n, dtype=bool)
            starts[1:] = segments[1:] != segments[:-1]
            object.__setattr__(self, "starts", starts)
        if self.groups is not None:
            groups = np.asarray(self.groups)
            if np.any((groups[1:] != groups[:-1]) & ~self.starts[1:]):
                raise ValueError(f"Dataset {self.output!r}: a segment spans two groups; give each run one group")

    @property
    def n(self) -> int:
        return len(self.measured)

    def take(self, rows: np.ndarray) -> Dataset:
        """The rows ``rows`` (indices, any order); a new segment starts wherever rows are not consecutive."""
        rows = np.asarray(rows, dtype=np.int64)
        starts = self.starts[rows].copy()
        starts[0] = True
        starts[1:] |= rows[1:] != rows[:-1] + 1
        return Dataset(
            self.output, self.unit, self.measured[rows], self.declared[rows],
            {k: np.asarray(v)[rows] for k, v in self.columns.items()}, np.asarray(self.segments)[rows],
            None if self.groups is None else np.asarray(self.groups)[rows], starts,
        )  # fmt: skip


def rmse(error: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(error)))) if len(error) else float("nan")


def minimise_scalar(f: Callable[[float], float], lo: float, hi: float, grid: int = 24, tol: float = 1e-7) -> float:
    """Minimiser of f on [lo, hi]: the best of ``grid`` + 1 points, refined by golden section on its bracket."""
    xs = np.linspace(lo, hi, grid + 1)
    values = [f(float(x)) for x in xs]
    i = int(np.argmin(values))
    a, b = float(xs[max(i - 1, 0)]), float(xs[min(i + 1, grid)])
    c, d = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol * (hi - lo):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - GOLDEN * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + GOLDEN * (b - a)
            fd = f(d)
    best = min([(values[i], float(xs[i])), (fc, c), (fd, d)])
    return best[1]


def predict(effects: Sequence[Effect], params: Sequence[np.ndarray], data: Dataset) -> np.ndarray:
    """Declared prediction with ``effects`` applied: one-parameter effects in order, then the linear terms."""
    y = np.asarray(data.declared, dtype=np.float64)
    for effect, theta in zip(effects, params, strict=True):
        if not effect.linear:
            y = effect.simulate(theta, data.columns, y, data.starts)
    nonlinear = y
    for effect, theta in zip(effects, params, strict=True):
        if effect.linear:
            y = y + effect.basis(data.columns, nonlinear) @ np.asarray(theta, dtype=np.float64)
    return y


def fit(effects: Sequence[Effect], data: Dataset, sweeps: int = 3) -> list[np.ndarray]:
    """Parameters of ``effects`` minimising the squared output error on ``data`` (coordinate descent)."""
    params = [np.array([p.null for p in e.parameters], dtype=np.float64) for e in effects]
    if not effects:
        return params
    linear = [i for i, e in enumerate(effects) if e.linear]
    for _ in range(sweeps if len(effects) > 1 else 1):
        for i, effect in enumerate(effects):
            if effect.linear:
                continue
            if len(effect.parameters) != 1:
                raise ValueError(f"{effect.key}: a non-linear effect must have exactly one parameter")
            bound = effect.parameters[0]

            def cost(value: float, i: int = i) -> float:
                trial = [p if j != i else np.array([value]) for j, p in enumerate(params)]
                return float(np.sum((data.measured - predict(effects, trial, data)) ** 2))

            params[i] = np.array([minimise_scalar(cost, bound.lower, bound.upper)])
        if linear:
            nonlinear = predict([effects[i] for i in range(len(effects)) if i not in linear],
                                [params[i] for i in range(len(effects)) if i not in linear], data)  # fmt: skip
            blocks = [effects[i].basis(data.columns, nonlinear) for i in linear]
            theta, *_ = np.linalg.lstsq(np.hstack(blocks), data.measured - nonlinear, rcond=None)
            offset = 0
            for i, block in zip(linear, blocks, strict=True):
                lo = np.array([p.lower for p in effects[i].parameters])
                hi = np.array([p.upper for p in effects[i].parameters])
                params[i] = np.clip(theta[offset : offset + block.shape[1]], lo, hi)
                offset += block.shape[1]
    return params


def bic(data: Dataset, prediction: np.ndarray, parameter_count: int) -> float:
    rss = max(float(np.sum((data.measured - prediction) ** 2)), 1e-300)
    return data.n * math.log(rss / data.n) + parameter_count * math.log(data.n)


def heldout_prediction(effects: Sequence[Effect], data: Dataset, folds: np.ndarray) -> np.ndarray:
    """Each fold's rows predicted by the effects refitted on the other folds (the declared model if none)."""
    if not effects:
        return np.asarray(data.declared, dtype=np.float64).copy()
    out = np.empty(data.n)
    for fold in np.unique(folds):
        test = np.flatnonzero(folds == fold)
        train = data.take(np.flatnonzero(folds != fold))
        held = data.take(test)
        out[test] = predict(effects, fit(effects, train), held)
    return out


def bootstrap_intervals(
    effects: Sequence[Effect], data: Dataset, replicates: int, rng: np.random.Generator, level: float = 0.95
) -> list[np.ndarray]:
    """Percentile intervals (p, 2) per effect from refits on segments drawn with replacement.

    Segments are the resampled unit because rows within one run are correlated; with a single segment, ten
    contiguous row blocks stand in for segments.
    """
    labels = np.cumsum(data.starts) - 1
    if labels[-1] == 0:
        labels = np.minimum(np.arange(data.n) * 10 // data.n, 9)
    pieces = [np.flatnonzero(labels == k) for k in np.unique(labels)]
    draws = []
    for _ in range(replicates):
        chosen = rng.integers(0, len(pieces), len(pieces))
        draws.append(fit(effects, data.take(np.concatenate([pieces[k] for k in chosen]))))
    tail = 100.0 * (1.0 - level) / 2.0
    return [np.percentile(np.array([d[i] for d in draws]), [tail, 100.0 - tail], axis=0).T for i in range(len(effects))]


@dataclass(frozen=True)
class FittedEffect:
    """An accepted effect: parameters with bootstrap intervals and held-out RMSE before/after adding it."""

    name: str
    output: str
    parameters: dict[str, float]
    units: dict[str, str]
    intervals: dict[str, tuple[float, float]]
    error_before: float  # held-out RMSE [output unit] before the effect was added
    error_after: float  # held-out RMSE with it
    per_group: dict[str, tuple[float, float]]  # group -> (before, after) held-out RMSE
    bic_drop: float

    def to_dict(self, unit: str) -> dict:
        return {
            "name": self.name, "output": self.output, "parameters": self.parameters, "units": self.units,
            "intervals": {k: list(v) for k, v in self.intervals.items()}, "error_unit": unit,
            "error_before": self.error_before, "error_after": self.error_after,
            "per_group": {g: {"before": b, "after": a} for g, (b, a) in self.per_group.items()},
            "bic_drop": self.bic_drop,
        }  # fmt: skip


@dataclass(frozen=True)
class Candidate:
    """One candidate tried at one selection step, and why it was or was not accepted."""

    step: int
    key: str
    parameters: dict[str, float]
    bic_drop: float
    heldout_before: float
    heldout_after: float
    verdict: str


@dataclass(frozen=True)
class Identification:
    """Result of :func:`identify`: accepted ``effects``, ``unexplained`` regressors, the trail of candidates."""

    output: str
    unit: str
    effects: list[FittedEffect]
    unexplained: list[dict]
    candidates: list[Candidate]
    skipped: dict[str, list[str]]  # candidate key -> missing columns
    screening_before: Screening
    screening_after: Screening
    heldout_before: np.ndarray  # (n,) declared prediction
    heldout_after: np.ndarray  # (n,) final model, each group predicted by a fit without it
    per_group: dict[str, tuple[float, float]] = field(default_factory=dict)


def _per_group(data: Dataset, folds: np.ndarray, before: np.ndarray, after: np.ndarray) -> dict:
    names = np.asarray(data.groups) if data.groups is not None else folds
    return {
        str(g): (rmse((data.measured - before)[names == g]), rmse((data.measured - after)[names == g]))
        for g in np.unique(names)
    }


def identify(
    data: Dataset,
    library: Sequence[Effect],
    *,
    regressors: Sequence[str] | None = None,
    inputs: Sequence[str] = (),
    bootstrap: int = 200,
    seed: int = 0,
    min_bic_drop: float = MIN_BIC_DROP,
    min_heldout_gain: float = MIN_HELDOUT_GAIN,
    screen_options: Mapping | None = None,
) -> Identification:
    """Select effects from ``library`` that explain ``data``'s residual (see the module docstring).

    ``regressors`` (default: every (n,) column) are screened before and after; ``inputs`` are cross-correlated.
    """
    rng = np.random.default_rng(seed)
    folds = default_folds(data.n, data.starts, data.groups)
    names = [k for k, v in data.columns.items() if np.ndim(v) == 1] if regressors is None else list(regressors)
    options = {"starts": data.starts, "folds": folds, "inputs": inputs, "seed": seed, **(screen_options or {})}
    regressor_columns = {k: np.asarray(data.columns[k], dtype=np.float64) for k in names}
    screening_before = screen(data.measured - data.declared, regressor_columns, **options)
    skipped = {e.key: e.missing(data.columns) for e in library if e.output == data.output and e.missing(data.columns)}
    pool = [e for e in library if e.output == data.output and not e.missing(data.columns)]
    accepted: list[Effect] = []
    results: list[FittedEffect] = []
    trail: list[Candidate] = []
    current = heldout_prediction(accepted, data, folds)
    current_bic = bic(data, data.declared, 0)
    step = 0
    while pool:
        step += 1
        before = rmse(data.measured - current)
        rows = []
        for effect in pool:
            chain = [*accepted, effect]
            params = fit(chain, data)
            drop = current_bic - bic(data, predict(chain, params, data), sum(len(e.parameters) for e in chain))
            held = heldout_prediction(chain, data, folds)
            after = rmse(data.measured - held)
            named = {p.name: float(v) for p, v in zip(effect.parameters, params[-1], strict=True)}
            verdict = ""
            if drop < min_bic_drop:
                verdict = f"BIC drop {drop:.1f} < {min_bic_drop:g}"
            elif after > (1.0 - min_heldout_gain) * before:
                verdict = f"held-out RMSE {before:.4g} -> {after:.4g}: gain < {100 * min_heldout_gain:g} %"
            else:
                for p, v in zip(effect.parameters, params[-1], strict=True):
                    span = p.upper - p.lower
                    far = p.upper if abs(p.null - p.lower) <= abs(p.null - p.upper) else p.lower
                    if abs(v - far) <= 1e-4 * span:
                        verdict = f"{p.name} = {v:.4g} {p.unit} pinned at its physical bound {far:g}"
            rows.append((effect, chain, params, drop, held, after, named, verdict))
        verdicts = {id(r[0]): r[7] for r in rows}
        chosen = None
        for effect, chain, _params, drop, held, after, named, _ in sorted(
            (r for r in rows if not r[7]), key=lambda r: r[5]
        ):
            if chosen is not None:
                verdicts[id(effect)] = f"passed; {chosen[0].key} has the lower held-out error"
                continue
            intervals = bootstrap_intervals(chain, data, bootstrap, rng)
            spans = {p.name: (float(a), float(b)) for p, (a, b) in zip(effect.parameters, intervals[-1], strict=True)}
            null_inside = [p.name for p in effect.parameters if spans[p.name][0] <= p.null <= spans[p.name][1]]
            if null_inside:
                verdicts[id(effect)] = f"bootstrap interval of {null_inside} contains the null value"
                continue
            chosen = (effect, chain, held, drop)
            verdicts[id(effect)] = "accepted"
            results.append(
                FittedEffect(
                    effect.name,
                    effect.output,
                    named,
                    {p.name: p.unit for p in effect.parameters},
                    spans,
                    before,
                    after,
                    _per_group(data, folds, current, held),
                    drop,
                )  # fmt: skip
            )
        for effect, _, _, drop, _, after, named, _ in rows:
            trail.append(Candidate(step, effect.key, named, drop, before, after, verdicts[id(effect)]))
        if chosen is None:
            break
        accepted, current = chosen[1], chosen[2]
        current_bic -= chosen[3]
        pool = [e for e in pool if e is not chosen[0]]
    if len(results) > 1:  # effects accepted earlier were fitted without the later ones: refit them jointly
        params = fit(accepted, data)
        intervals = bootstrap_intervals(accepted, data, bootstrap, rng)
        for i, (effect, theta, span) in enumerate(zip(accepted, params, intervals, strict=True)):
            results[i] = replace(
                results[i],
                parameters={p.name: float(v) for p, v in zip(effect.parameters, theta, strict=True)},
                intervals={p.name: (float(a), float(b)) for p, (a, b) in zip(effect.parameters, span, strict=True)},
            )
    residual = data.measured - current
    screening_after = screen(residual, regressor_columns, **options)
    unexplained = [
        {"regressor": s.name, "heldout_r2": s.heldout_r2, "p_value": s.p_value, "eta2": s.eta2}
        for s in screening_after.scores
        if s.structured
    ]
    return Identification(
        output=data.output,
        unit=data.unit,
        effects=results,
        unexplained=unexplained,
        candidates=trail,
        skipped=skipped,
        screening_before=screening_before,
        screening_after=screening_after,
        heldout_before=np.asarray(data.declared, dtype=np.float64).copy(),
        heldout_after=current,
        per_group=_per_group(data, folds, data.declared, current),
    )
