"""Aggregate statistics across training runs: the field's reference (rliable; Agarwal et al.,
"Deep RL at the edge of the statistical precipice", NeurIPS 2021).

* :func:`iqm`: the interquartile mean of a ``(runs, tasks)`` score matrix, the mean of the middle
  50 % of all its scores (rliable's ``aggregate_iqm``: ``scipy.stats.trim_mean(x, 0.25)`` on the
  flattened scores). Robust to a few diverging seeds, yet using half the data, unlike the median.
* :func:`stratified_bootstrap_ci`: a percentile confidence interval of any such aggregate by the
  stratified bootstrap: each resample draws the runs of each task with replacement, task by task
  (so every task keeps its number of runs), as rliable's ``get_interval_estimates`` does.

* :func:`paired_comparison`: one policy against another on the same episodes: the change of the
  mean, the per-episode wins, and the two-sided Wilcoxon signed-rank test of the paired
  differences (scipy), with the exact sign test beside it.

Written out instead of depending on ``rliable`` (which brings ``arch``, pandas and seaborn for
two functions); ``tests/test_stats.py`` checks both against independent computations (scipy's
trimmed mean, hand counts, the coverage of the interval on data of known IQM).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np


def _matrix(scores: Any) -> np.ndarray:
    a = np.asarray(scores, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"scores must be a non-empty (runs, tasks) array, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("scores must be finite (leave a missing run out, do not average a NaN)")
    return a


def iqm(scores: Any) -> float:
    """Interquartile mean of all scores (a vector of runs, or a ``(runs, tasks)`` matrix):
    the mean after cutting ``floor(n / 4)`` scores at each end, ``n`` the number of scores."""
    x = np.sort(_matrix(scores).ravel())
    k = int(0.25 * x.size)
    return float(x[k : x.size - k].mean())


def _iqm_rows(samples: np.ndarray) -> np.ndarray:
    """IQM of each row of ``(reps, n)`` samples (vectorised :func:`iqm`)."""
    s = np.sort(samples, axis=1)
    k = int(0.25 * s.shape[1])
    return s[:, k : s.shape[1] - k].mean(axis=1)


def stratified_bootstrap_ci(
    scores: Any,
    statistic: Callable[[np.ndarray], float] | None = None,
    reps: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator | int = 0,
) -> tuple[float, float]:
    """Percentile interval of ``statistic`` (default :func:`iqm`) of a ``(runs, tasks)`` score
    matrix (or a vector of runs) under the stratified bootstrap (module docstring).

    ``rng`` is a Generator or a seed: the same seed, the same interval. With one run per task
    the interval is the point itself (nothing to resample)."""
    a = _matrix(scores)
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be an integer >= 1, got {reps!r}")
    if not (isinstance(confidence, float) and 0 < confidence < 1):
        raise ValueError(f"confidence must be a float in (0, 1), got {confidence!r}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    n, m = a.shape
    idx = gen.integers(0, n, size=(reps, n, m))  # runs drawn per task (stratum)
    res = a[idx, np.arange(m)[None, None, :]]  # (reps, n, m)
    if statistic is None:
        vals = _iqm_rows(res.reshape(reps, n * m))
    else:
        vals = np.array([statistic(res[r]) for r in range(reps)], dtype=float)
    lo, hi = np.quantile(vals, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(lo), float(hi)


def iqm_with_ci(
    scores: Any, reps: int = 2000, confidence: float = 0.95, rng: np.random.Generator | int = 0
) -> dict[str, Any]:
    """``{"iqm", "ci": [lo, hi], "n"}`` of a score vector or matrix (None entries left out of a
    vector; ``iqm`` None when nothing is left)."""
    a = np.asarray(scores, dtype=object)
    if a.ndim == 1:
        vals = [float(v) for v in a if v is not None and math.isfinite(float(v))]
        if not vals:
            return {"iqm": None, "ci": None, "n": 0}
        a = np.asarray(vals, dtype=float)
    lo, hi = stratified_bootstrap_ci(a, reps=reps, confidence=confidence, rng=rng)
    return {"iqm": iqm(a), "ci": [lo, hi], "n": int(np.asarray(a, dtype=float).size)}


def paired_comparison(a: Any, b: Any) -> dict[str, Any]:
    """Policy ``a`` against baseline ``b`` on the same episodes (one value each, e.g. payload
    RMSE, lower better): ``n``, both means, ``change`` = ``mean(a) / mean(b) - 1``, the mean
    paired difference with its Student-t 95 % interval, the episodes ``a`` is lower /
    higher / tied on, and the two-sided p-values of the Wilcoxon signed-rank test (zero
    differences dropped, as scipy's default) and of the exact sign test."""
    from scipy import stats as st

    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.ndim != 1 or x.shape != y.shape or x.size < 2:
        raise ValueError(f"need two equal-length vectors of >= 2 values, got {x.shape}, {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("paired values must be finite")
    d = x - y
    n = int(d.size)
    lower, higher = int(np.sum(d < 0)), int(np.sum(d > 0))
    half = float(st.t.ppf(0.975, n - 1) * d.std(ddof=1) / math.sqrt(n))
    nz = lower + higher
    wil = float(st.wilcoxon(x, y).pvalue) if nz else 1.0
    sign = float(st.binomtest(lower, nz, 0.5).pvalue) if nz else 1.0
    return {
        "n": n,
        "mean": float(x.mean()),
        "baseline_mean": float(y.mean()),
        "change": float(x.mean() / y.mean() - 1.0) if y.mean() != 0 else None,
        "mean_diff": float(d.mean()),
        "mean_diff_ci": [float(d.mean()) - half, float(d.mean()) + half],
        "lower": lower,
        "higher": higher,
        "tied": n - nz,
        "wilcoxon_p": wil,
        "sign_p": sign,
    }


__all__ = ["iqm", "iqm_with_ci", "paired_comparison", "stratified_bootstrap_ci"]
