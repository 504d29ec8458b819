"""Residual screening: is what the model leaves white, or structured, and in which regressor?

All functions take a residual r = measured - predicted of shape (n,) and, where rows of several segments
(runs, flights) are stacked, ``starts`` (bool (n,), True on each segment's first row): lagged statistics pair
rows of one segment only. Numbers are unitless (correlations, fractions of variance) unless stated.

- whiteness: Ljung–Box Q over lags 1..h with its chi-square(h) tail probability by the Wilson–Hilferty
  cube-root approximation (no scipy: accurate to ~1e-3 in p for h >= 3).
- cross-correlation of the residual with inputs at lags -L..L (an effect of a command shows at a lag).
- the residual binned against each named regressor, and a score per regressor: the share of residual
  variance the binned means explain (eta², the correlation ratio), with two checks that make "structured" a
  measured statement: a permutation p-value (rows shuffled; liberal when rows are autocorrelated) and the
  held-out share (bin means learnt on the other folds, e.g. other runs or motors, scored on this one).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

ALPHA = 0.01
"""Permutation p-value below which a regressor's binned structure counts as significant."""
MIN_HELDOUT_R2 = 0.05
"""Smallest held-out share of residual variance [-] a regressor must explain to be called structured: below
5 % the binned means carry too little of the residual to point at an effect worth modelling."""


def chi2_sf(q: float, dof: int) -> float:
    """P(chi²_dof > q) by Wilson–Hilferty: (X/k)^(1/3) is about normal, mean 1 - 2/(9k), variance 2/(9k)."""
    if dof < 1:
        raise ValueError(f"chi2_sf: dof must be >= 1, got {dof}")
    if q <= 0.0:
        return 1.0
    var = 2.0 / (9.0 * dof)
    z = ((q / dof) ** (1.0 / 3.0) - (1.0 - var)) / math.sqrt(var)
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def _starts(n: int, starts: np.ndarray | None) -> np.ndarray:
    if starts is None:
        out = np.zeros(n, dtype=bool)
        out[:1] = True
        return out
    starts = np.asarray(starts, dtype=bool)
    if starts.shape != (n,):
        raise ValueError(f"starts must have shape ({n},) like the residual, got {starts.shape}")
    return starts


def _pairs(starts: np.ndarray, lag: int) -> np.ndarray:
    """Mask over rows t >= lag: True where rows t and t-lag lie in one segment."""
    segment = np.cumsum(starts)
    return segment[lag:] == segment[:-lag] if lag else np.ones(len(starts), dtype=bool)


@dataclass(frozen=True)
class Whiteness:
    """Ljung–Box test: Q, degrees of freedom, p-value and the autocorrelation at lags 1..h."""

    q: float
    dof: int
    p_value: float
    autocorrelation: tuple[float, ...]


def ljung_box(residual: np.ndarray, lags: int = 10, starts: np.ndarray | None = None) -> Whiteness:
    """Q = n (n + 2) sum_k rho_k² / (n - k) with rho_k pooled over pairs within segments.

    The usual dof = h is kept (no reduction for fitted parameters: the declared model was fitted elsewhere).
    """
    r = np.asarray(residual, dtype=np.float64)
    n = len(r)
    starts = _starts(n, starts)
    # Lags beyond half a typical segment would pair only a segment's first rows with its last.
    typical = int(np.median(np.diff(np.flatnonzero(np.append(starts, True)))))
    lags = max(1, min(int(lags), typical // 2, n - 2))
    r = r - r.mean()
    total = float(np.sum(r**2))
    # Divided by the sum over all rows (the usual biased estimator), so |rho| <= 1 with short segments too.
    rho = [float(np.sum((r[k:] * r[:-k])[_pairs(starts, k)]) / total) if total > 0 else 0.0 for k in range(1, lags + 1)]
    q = n * (n + 2) * sum(c**2 / (n - k) for k, c in enumerate(rho, start=1))
    return Whiteness(float(q), lags, chi2_sf(q, lags), tuple(rho))


def cross_correlation(
    residual: np.ndarray, signal: np.ndarray, max_lag: int = 5, starts: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Correlation of r[t] with u[t - k] for k in -max_lag..max_lag, pairs within segments; returns (lags, ccf).

    A white residual unrelated to u gives |ccf| below about 1.96 / sqrt(n) (95 % band).
    """
    r = np.asarray(residual, dtype=np.float64)
    u = np.asarray(signal, dtype=np.float64)
    starts = _starts(len(r), starts)
    r, u = r - r.mean(), u - u.mean()
    scale = float(np.sqrt(np.sum(r**2) * np.sum(u**2)))
    lags = np.arange(-max_lag, max_lag + 1)
    out = np.zeros(len(lags))
    for i, k in enumerate(lags):
        a, b = (r[k:], u[: len(u) - k]) if k >= 0 else (r[:k], u[-k:])
        if scale > 0:
            out[i] = float(np.sum((a * b)[_pairs(starts, abs(int(k)))]) / scale)
    return lags, out


def bin_edges(values: np.ndarray, bins: int) -> np.ndarray:
    """Quantile bin edges (at most ``bins`` bins); a regressor with few distinct values gets a bin each."""
    values = np.asarray(values, dtype=np.float64)
    distinct = np.unique(values)
    if len(distinct) <= bins:
        mids = 0.5 * (distinct[1:] + distinct[:-1])
        return np.concatenate(([-np.inf], mids, [np.inf]))
    inner = np.unique(np.quantile(values, np.linspace(0.0, 1.0, bins + 1)[1:-1]))
    return np.concatenate(([-np.inf], inner, [np.inf]))


def _assign(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(edges, values, side="right") - 1, 0, len(edges) - 2)


def _eta2(r: np.ndarray, index: np.ndarray, bins: int) -> float:
    count = np.bincount(index, minlength=bins)
    sums = np.bincount(index, weights=r, minlength=bins)
    total = float(np.sum((r - r.mean()) ** 2))
    between = float(np.sum(sums[count > 0] ** 2 / count[count > 0]) - len(r) * r.mean() ** 2)
    return between / total if total > 0 else 0.0


@dataclass(frozen=True)
class RegressorScore:
    """How much of the residual one regressor's binned means explain, and whether it is significant."""

    name: str
    eta2: float  # in-sample share of residual variance explained by the bin means [-]
    p_value: float  # permutation p-value of eta2
    heldout_r2: float  # share explained on held-out folds [-]; <= 0: no predictive structure
    structured: bool
    centers: tuple[float, ...] = ()  # bin centres, regressor units
    means: tuple[float, ...] = ()  # residual mean per bin, output units
    counts: tuple[int, ...] = ()


def score_regressor(
    name: str,
    residual: np.ndarray,
    regressor: np.ndarray,
    folds: np.ndarray,
    *,
    bins: int = 8,
    permutations: int = 199,
    rng: np.random.Generator | None = None,
    alpha: float = ALPHA,
    min_heldout_r2: float = MIN_HELDOUT_R2,
) -> RegressorScore:
    """Score the residual (n,) against one regressor (n,); ``folds`` (n,) labels the held-out split."""
    r = np.asarray(residual, dtype=np.float64)
    x = np.asarray(regressor, dtype=np.float64)
    if x.shape != r.shape or not np.all(np.isfinite(x)):
        raise ValueError(f"regressor {name!r}: need finite values of shape {r.shape}, got {x.shape}")
    rng = rng or np.random.default_rng(0)
    edges = bin_edges(x, bins)
    count = len(edges) - 1
    index = _assign(x, edges)
    eta2 = _eta2(r, index, count)
    null = [_eta2(r[rng.permutation(len(r))], index, count) for _ in range(permutations)]
    p_value = (1 + sum(v >= eta2 - 1e-12 for v in null)) / (permutations + 1)
    prediction = np.empty_like(r)
    baseline = np.empty_like(r)
    for fold in np.unique(folds):
        test = folds == fold
        train = ~test
        fold_edges = bin_edges(x[train], bins)
        k = len(fold_edges) - 1
        train_index = _assign(x[train], fold_edges)
        n_bin = np.bincount(train_index, minlength=k)
        mean_bin = np.bincount(train_index, weights=r[train], minlength=k) / np.maximum(n_bin, 1)
        mean_bin[n_bin == 0] = r[train].mean()
        prediction[test] = mean_bin[_assign(x[test], fold_edges)]
        baseline[test] = r[train].mean()
    ss_base = float(np.sum((r - baseline) ** 2))
    heldout = 1.0 - float(np.sum((r - prediction) ** 2)) / ss_base if ss_base > 0 else 0.0
    n_bin = np.bincount(index, minlength=count)
    means = np.bincount(index, weights=r, minlength=count) / np.maximum(n_bin, 1)
    centers = np.bincount(index, weights=x, minlength=count) / np.maximum(n_bin, 1)
    used = n_bin > 0
    return RegressorScore(
        name=name,
        eta2=float(eta2),
        p_value=float(p_value),
        heldout_r2=float(heldout),
        structured=bool(p_value < alpha and heldout >= min_heldout_r2),
        centers=tuple(float(c) for c in centers[used]),
        means=tuple(float(m) for m in means[used]),
        counts=tuple(int(c) for c in n_bin[used]),
    )


def default_folds(n: int, starts: np.ndarray, groups: np.ndarray | None = None, blocks: int = 5) -> np.ndarray:
    """Held-out labels: ``groups`` if it has two or more values, else segments, else contiguous row blocks."""
    if groups is not None and len(np.unique(groups)) >= 2:
        return np.unique(np.asarray(groups), return_inverse=True)[1]
    segment = np.cumsum(starts) - 1
    if segment[-1] >= 1:
        return segment
    return np.minimum(np.arange(n) * blocks // max(n, 1), blocks - 1)


@dataclass(frozen=True)
class Screening:
    """What the residual looks like: bias, whiteness, cross-correlations and the regressor scores."""

    rmse: float
    mean: float
    whiteness: Whiteness
    scores: tuple[RegressorScore, ...]  # strongest (held-out share) first
    cross_correlations: dict[str, tuple[tuple[int, ...], tuple[float, ...]]] = field(default_factory=dict)
    band: float = 0.0  # 95 % band of a cross-correlation of white residuals, 1.96 / sqrt(n)

    @property
    def structured(self) -> list[str]:
        """Regressors whose binned structure is significant and holds on held-out folds, strongest first."""
        return [s.name for s in self.scores if s.structured]

    def to_dict(self) -> dict:
        return {
            "rmse": self.rmse,
            "mean": self.mean,
            "ljung_box": {"q": self.whiteness.q, "dof": self.whiteness.dof, "p_value": self.whiteness.p_value},
            "structured": self.structured,
            "scores": [
                {"regressor": s.name, "eta2": s.eta2, "p_value": s.p_value, "heldout_r2": s.heldout_r2}
                for s in self.scores
            ],
            "cross_correlation_band": self.band,
            "cross_correlations": {
                k: {"lags": list(v[0]), "ccf": list(v[1])} for k, v in self.cross_correlations.items()
            },
        }


def screen(
    residual: np.ndarray,
    regressors: Mapping[str, np.ndarray],
    *,
    inputs: Sequence[str] = (),
    starts: np.ndarray | None = None,
    folds: np.ndarray | None = None,
    bins: int = 8,
    lags: int = 10,
    max_lag: int = 5,
    permutations: int = 199,
    seed: int = 0,
    alpha: float = ALPHA,
    min_heldout_r2: float = MIN_HELDOUT_R2,
) -> Screening:
    """Screen ``residual`` (n,) against every named regressor (n,); cross-correlate with ``inputs``."""
    r = np.asarray(residual, dtype=np.float64)
    if r.ndim != 1 or len(r) < 4 or not np.all(np.isfinite(r)):
        raise ValueError(f"screen: residual must be finite, shape (n,) with n >= 4, got shape {r.shape}")
    starts = _starts(len(r), starts)
    folds = default_folds(len(r), starts) if folds is None else np.asarray(folds)
    rng = np.random.default_rng(seed)
    scores = [
        score_regressor(
            name, r, regressors[name], folds, bins=bins, permutations=permutations, rng=rng,
            alpha=alpha, min_heldout_r2=min_heldout_r2,
        )
        for name in regressors
    ]  # fmt: skip
    scores.sort(key=lambda s: -s.heldout_r2)
    missing = [name for name in inputs if name not in regressors]
    if missing:
        raise ValueError(f"screen: inputs {missing} are not among the regressors {list(regressors)}")
    ccf = {}
    for name in inputs:
        lag_values, values = cross_correlation(r, regressors[name], max_lag, starts)
        ccf[name] = (tuple(int(k) for k in lag_values), tuple(float(v) for v in values))
    return Screening(
        rmse=float(np.sqrt(np.mean(r**2))),
        mean=float(r.mean()),
        whiteness=ljung_box(r, lags, starts),
        scores=tuple(scores),
        cross_correlations=ccf,
        band=1.96 / math.sqrt(len(r)),
    )
