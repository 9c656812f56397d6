"""Streaming statistics: mergeable moments, the log-binned histogram's percentile bound,
Clopper-Pearson intervals and the progress bar."""

from __future__ import annotations

import io

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deltacomp.streaming import LogHistogram, Progress, block_moments, clopper_pearson, combine_moments, merge_moments

from conftest import seeds


@given(seeds, st.integers(1, 400), st.integers(1, 400))
def test_merge_moments_matches_direct(seed, n1, n2):
    rng = np.random.default_rng(seed)
    x = rng.normal(3.0, 2.0, (n1 + n2, 4))
    a = block_moments(x[:n1])
    b = block_moments(x[n1:])
    n, mean, m2 = merge_moments(a, b)
    assert np.all(n == n1 + n2)
    np.testing.assert_allclose(mean, x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(m2 / (n1 + n2), x.var(0), rtol=1e-10)


def test_moments_with_mask_and_empty():
    x = np.array([[1.0, np.nan], [3.0, np.nan], [5.0, 7.0]])
    ok = ~np.isnan(x)
    n, mean, m2 = block_moments(x, ok)
    assert n.tolist() == [3, 1]
    np.testing.assert_allclose(mean, [3.0, 7.0])
    np.testing.assert_allclose(m2, [8.0, 0.0])
    # merging with an empty side returns the other side exactly
    empty = (np.zeros(2, np.int64), np.zeros(2), np.zeros(2))
    for got in (merge_moments(empty, (n, mean, m2)), merge_moments((n, mean, m2), empty)):
        assert np.array_equal(got[1], mean) and np.array_equal(got[2], m2)


def test_combine_moments_in_order():
    rng = np.random.default_rng(1)
    parts = [rng.normal(size=(k, 3)) for k in (5, 9, 1, 30)]
    stats = [block_moments(p) for p in parts]
    n, mean, m2 = combine_moments(np.stack([s[0] for s in stats]), np.stack([s[1] for s in stats]),
                                  np.stack([s[2] for s in stats]))
    allx = np.concatenate(parts)
    np.testing.assert_allclose(mean, allx.mean(0), rtol=1e-12)
    np.testing.assert_allclose(m2, ((allx - allx.mean(0)) ** 2).sum(0), rtol=1e-12)


@pytest.mark.parametrize("bits", [10, 6, 2])
@given(seed=seeds, n=st.integers(1, 3000), scale=st.sampled_from([1e-4, 0.02, 1.0, 30.0]))
def test_histogram_percentiles_within_bound(bits, seed, n, scale):
    rng = np.random.default_rng(seed)
    x = np.abs(rng.standard_t(3, size=(n, 2))) * scale
    h = LogHistogram(mantissa_bits=bits)
    c = h.counts(x)
    assert c.shape == (2, h.n_bins) and np.all(c.sum(-1) == n)
    q = [0.5, 0.95, 0.99, 1.0]
    got = h.quantiles(c, q, x.max(0))
    exact = np.quantile(x, q, axis=0, method="inverted_cdf").T
    # relative bound in the regular bins, absolute 2**lo_exp in the underflow bin
    bound = np.maximum(h.relative_accuracy * exact * (1 + 1e-12), 2.0**h.lo_exp)
    assert np.all(np.abs(got - exact) <= bound)
    np.testing.assert_array_equal(got[:, -1], x.max(0))


def test_histogram_mask_underflow_overflow():
    h = LogHistogram(mantissa_bits=4, lo_exp=-3, hi_exp=3)
    x = np.array([[0.0], [1e-9], [0.5], [100.0], [np.nan]])
    ok = np.array([[True], [True], [True], [True], [False]])
    c = h.counts(x, ok)[0]
    assert c.sum() == 4 and c[0] == 2 and c[-1] == 1
    e = h.edges()
    assert e[1] == 2.0**-3 and e[-2] == 2.0**3 and np.isinf(e[-1])
    # the overflow bin interpolates up to the exact maximum
    assert h.quantiles(c, [1.0], 100.0)[0] == 100.0
    assert h.quantiles(np.zeros(h.n_bins, np.int64), [0.5])[0] != h.quantiles(c, [0.5])[0]
    assert np.isnan(h.quantiles(np.zeros(h.n_bins, np.int64), [0.5])[0])
    with pytest.raises(ValueError):
        h.quantiles(c, [0.0])


def test_clopper_pearson():
    lo, hi = clopper_pearson(0, 100, 0.95)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 100))
    lo, hi = clopper_pearson(100, 100, 0.95)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / 100))
    # reference: scipy.stats.binomtest(37, 50).proportion_ci(0.95, "exact"), computed independently
    from scipy.stats import binomtest

    ref = binomtest(37, 50).proportion_ci(0.95, "exact")
    lo, hi = clopper_pearson(37, 50)
    assert lo == pytest.approx(ref.low, rel=1e-10) and hi == pytest.approx(ref.high, rel=1e-10)
    lo, hi = clopper_pearson(np.array([0]), np.array([0]))
    assert np.isnan(lo[0]) and np.isnan(hi[0])


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_quiet_unless_terminal():
    s = io.StringIO()
    p = Progress(10, "x", stream=s, delay_s=0.0)
    p.update(5)
    p.close()
    assert s.getvalue() == ""
    t = _Tty()
    with Progress(10, "mc", stream=t, delay_s=0.0) as p:
        p.update(10)
    out = t.getvalue()
    assert "mc [" in out and "100.0%" in out and "ETA" in out and out.endswith("\n")
    t = _Tty()
    with Progress(10, "mc", stream=t, enabled=False, delay_s=0.0) as p:
        p.update(10)
    assert t.getvalue() == ""
