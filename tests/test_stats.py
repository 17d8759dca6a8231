"""IQM and the stratified bootstrap (slungenv.stats) against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from slungenv.stats import iqm, iqm_with_ci, stratified_bootstrap_ci


def test_iqm_is_the_25_percent_trimmed_mean():
    x = [9.0, 1.0, 5.0, 3.0, 100.0, 4.0, 2.0, -50.0]  # 8 scores: cut 2 at each end
    assert iqm(x) == pytest.approx(np.mean([2.0, 3.0, 4.0, 5.0]))
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 5, 10, 37):
        m = rng.standard_normal((n, 3))
        assert iqm(m) == pytest.approx(sps.trim_mean(m.ravel(), 0.25), rel=1e-12)
    with pytest.raises(ValueError, match="finite"):
        iqm([1.0, float("nan")])
    with pytest.raises(ValueError, match="non-empty"):
        iqm([])


def test_bootstrap_interval_covers_at_its_level():
    """Normal scores (IQM = mean = 0 in the limit): over 300 seeded experiments of 20 runs, the
    95 % interval of the IQM covers the IQM of the distribution about 95 % of the time (the
    percentile bootstrap runs a little narrow at small n: the band allows 88-99 %)."""
    rng = np.random.default_rng(2)
    hits = 0
    for k in range(300):
        x = rng.standard_normal(20)
        lo, hi = stratified_bootstrap_ci(x, reps=1000, rng=k)
        hits += lo <= 0.0 <= hi
    assert 0.88 <= hits / 300 <= 0.99


def test_stratification_keeps_each_task_s_runs():
    """Two tasks on very different scales: every resample keeps n runs of each, so an aggregate
    that is the mean of task 1 only never sees task 2's values."""
    a = np.column_stack([np.arange(10.0), 1000 + np.arange(10.0)])
    lo, hi = stratified_bootstrap_ci(a, statistic=lambda r: float(r[:, 0].mean()), reps=500)
    assert 0 <= lo <= hi <= 9
    lo2, hi2 = stratified_bootstrap_ci(a, statistic=lambda r: float(r[:, 1].mean()), reps=500)
    assert 1000 <= lo2 <= hi2 <= 1009
    # the default statistic (IQM of the pooled scores) against a loop over the same draws
    gen = np.random.default_rng(5)
    idx = gen.integers(0, 10, size=(50, 10, 2))
    ref = [iqm(a[idx[r], np.arange(2)[None, :]]) for r in range(50)]
    lo3, hi3 = stratified_bootstrap_ci(a, reps=50, rng=5)
    assert lo3 == pytest.approx(np.quantile(ref, 0.025)) and hi3 == pytest.approx(
        np.quantile(ref, 0.975)
    )


def test_seeded_and_degenerate_cases():
    x = [1.0, 2.0, 4.0, 8.0]
    assert stratified_bootstrap_ci(x, rng=3) == stratified_bootstrap_ci(x, rng=3)
    assert stratified_bootstrap_ci([5.0]) == (5.0, 5.0)  # one run: nothing to resample
    d = iqm_with_ci([3.0, None, 1.0, 2.0])
    assert d["n"] == 3 and d["iqm"] == pytest.approx(2.0) and d["ci"][0] <= 2.0 <= d["ci"][1]
    assert iqm_with_ci([None, None]) == {"iqm": None, "ci": None, "n": 0}
    with pytest.raises(ValueError, match="reps"):
        stratified_bootstrap_ci(x, reps=0)
    with pytest.raises(ValueError, match="confidence"):
        stratified_bootstrap_ci(x, confidence=1.5)


def test_paired_comparison_counts_and_tests_against_hand_values():
    from scipy import stats as st

    from slungenv.stats import paired_comparison

    base = np.array([10.0, 9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0])
    new = base - np.array([1.0, 2.0, 0.5, 3.0, 0.0, -1.0, 1.5, 2.5])
    r = paired_comparison(new, base)
    assert (r["lower"], r["higher"], r["tied"], r["n"]) == (6, 1, 1, 8)
    assert r["mean"] == pytest.approx(new.mean()) and r["baseline_mean"] == pytest.approx(6.5)
    assert r["change"] == pytest.approx(new.mean() / 6.5 - 1)
    # exact sign test, by hand: 6 of 7 non-zero differences one way, two-sided
    p_sign = 2 * sum(math.comb(7, k) for k in (6, 7)) / 2**7
    assert r["sign_p"] == pytest.approx(p_sign)
    assert r["wilcoxon_p"] == pytest.approx(st.wilcoxon(new, base).pvalue)
    # Without ties or zeros the signed-rank p is exact: enumerate all 2^8 sign patterns.
    dd = np.array([-1.0, -2.0, -0.5, -3.0, -0.25, 0.75, -1.5, -2.5])
    ranks = np.argsort(np.argsort(np.abs(dd))) + 1.0
    w_plus = ranks[dd > 0].sum()
    import itertools

    signs = itertools.product((0, 1), repeat=8)
    sums = [sum(rk for rk, s in zip(ranks, sg, strict=True) if s) for sg in signs]
    tail = min(np.mean([v <= w_plus for v in sums]), np.mean([v >= w_plus for v in sums]))
    got = paired_comparison(base + dd, base)
    assert got["wilcoxon_p"] == pytest.approx(min(1.0, 2 * tail), rel=1e-9)
    d = new - base
    half = st.t.ppf(0.975, 7) * d.std(ddof=1) / math.sqrt(8)
    assert r["mean_diff_ci"] == pytest.approx([d.mean() - half, d.mean() + half])
    # no difference at all: nothing to test
    same = paired_comparison(base, base)
    assert same["wilcoxon_p"] == 1.0 and same["sign_p"] == 1.0 and same["tied"] == 8
    with pytest.raises(ValueError, match="equal-length"):
        paired_comparison([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        paired_comparison([1.0, float("nan")], [1.0, 2.0])
