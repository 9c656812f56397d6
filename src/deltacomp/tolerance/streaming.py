"""Streaming statistics for large Monte Carlo runs: mergeable moments, a log-binned histogram
with bounded relative quantile error, binomial confidence intervals and a terminal progress bar.

Everything here is *mergeable*: statistics of two disjoint sets of samples combine into the
statistics of their union, so a run can be split into chunks, computed anywhere (threads,
processes, a Dask cluster) and merged. Integer statistics (histogram counts) merge exactly in
any order; floating-point moments are merged by :func:`merge_moments` in a fixed order by the
caller, which makes the result bitwise reproducible.

Log-binned histogram (:class:`LogHistogram`)
--------------------------------------------
A non-negative float64 ``x`` has an IEEE-754 bit pattern that, read as an integer, increases
with ``x``. Keeping the exponent and the first ``m`` mantissa bits (``bits >> (52 - m)``) puts
``x`` in a bin of width ``2**(e - m)`` inside the octave ``[2**e, 2**(e + 1))``: every bin's
width is at most ``2**-m`` times its lower edge. A sample percentile (the "inverted CDF"
definition: the smallest sample value ``v`` with at least ``ceil(p n)`` samples ``<= v``) lies
in a known bin, so the reported value (interpolated within that bin and clipped to the exact
maximum) is within ``2**-m`` *relative* of the exact sample percentile. Values below
``2**lo_exp`` share an underflow bin (absolute error below ``2**lo_exp``), values from
``2**hi_exp`` an overflow bin (interpolated up to the exact maximum, no bound). With the
defaults (``m = 10``, ``2**-20`` to ``2**10`` mm) that is 0.098 % relative or 1e-6 mm absolute,
for errors up to 1024 mm.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import TextIO

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "merge_moments",
    "block_moments",
    "combine_moments",
    "LogHistogram",
    "clopper_pearson",
    "Progress",
]


# --------------------------------------------------------------------------- moments
def block_moments(
    x: NDArray[np.float64], ok: NDArray[np.bool_] | None = None, axis: int = 0
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Count, mean and sum of squared deviations (``M2``) of ``x`` along ``axis``.

    Parameters
    ----------
    x : ndarray, (..., n, ...)
        Samples; entries where ``ok`` is False are ignored (they may be NaN).
    ok : ndarray of bool, broadcastable to ``x``, optional
        Mask of valid samples.
    axis : int
        Sample axis.

    Returns
    -------
    n, mean, m2 : ndarray
        Shapes of ``x`` without ``axis``; ``mean`` and ``m2`` are 0 where ``n == 0``.
    """
    if ok is None:
        n = np.full(np.delete(x.shape, axis), x.shape[axis], dtype=np.int64)
        mean = x.mean(axis=axis)
        d = x - np.expand_dims(mean, axis)
        return n, mean, (d * d).sum(axis=axis)
    okb = np.broadcast_to(ok, x.shape)
    n = okb.sum(axis=axis, dtype=np.int64)
    xs = np.where(okb, x, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, xs.sum(axis=axis) / np.maximum(n, 1), 0.0)
    d = np.where(okb, x - np.expand_dims(mean, axis), 0.0)
    return n, mean, (d * d).sum(axis=axis)


def merge_moments(a, b):
    """Merge two ``(n, mean, m2)`` triples (Chan et al.'s pairwise update), elementwise.

    The result depends on the order of the arguments only through rounding; merge in a fixed
    order for bitwise-reproducible results.
    """
    na, ma, sa = a
    nb, mb, sb = b
    n = na + nb
    with np.errstate(invalid="ignore", divide="ignore"):
        wb = np.where(n > 0, nb / np.maximum(n, 1), 0.0)
        delta = mb - ma
        mean = ma + delta * wb
        m2 = sa + sb + delta * delta * na * wb
    mean = np.where(nb == 0, ma, np.where(na == 0, mb, mean))
    m2 = np.where(nb == 0, sa, np.where(na == 0, sb, m2))
    return n, mean, m2


def combine_moments(n, mean, m2, axis: int = 0):
    """Merge moments along ``axis`` in index order (e.g. the per-point moments of a run into the
    overall moments)."""
    n = np.moveaxis(np.asarray(n), axis, 0)
    mean = np.moveaxis(np.asarray(mean), axis, 0)
    m2 = np.moveaxis(np.asarray(m2), axis, 0)
    acc = (n[0], mean[0], m2[0])
    for k in range(1, n.shape[0]):
        acc = merge_moments(acc, (n[k], mean[k], m2[k]))
    return acc


# --------------------------------------------------------------------------- histogram
@dataclass(frozen=True)
class LogHistogram:
    """Bins of a log-binned histogram of non-negative values (see the module docstring).

    Parameters
    ----------
    mantissa_bits : int
        ``m``: bins per octave ``2**m``; relative bin width at most ``2**-m``.
    lo_exp, hi_exp : int
        Regular bins cover ``[2**lo_exp, 2**hi_exp)``; bin 0 is the underflow bin, the last
        bin the overflow bin.
    """

    mantissa_bits: int = 10
    lo_exp: int = -20
    hi_exp: int = 10

    def __post_init__(self) -> None:
        if not (0 <= self.mantissa_bits <= 20):
            raise ValueError(f"mantissa_bits: expected 0..20, got {self.mantissa_bits}")
        if not (-1000 < self.lo_exp < self.hi_exp < 1000):
            raise ValueError(f"need -1000 < lo_exp < hi_exp < 1000, got {self.lo_exp}, {self.hi_exp}")

    @property
    def shift(self) -> int:
        return 52 - self.mantissa_bits

    @property
    def n_bins(self) -> int:
        """Number of bins, the underflow and overflow bins included."""
        return (self.hi_exp - self.lo_exp) * (1 << self.mantissa_bits) + 2

    @property
    def relative_accuracy(self) -> float:
        """Upper bound of (bin width) / (lower edge) of the regular bins: ``2**-m``."""
        return 2.0 ** -self.mantissa_bits

    def _base(self) -> int:
        return int(np.array(2.0**self.lo_exp).view(np.int64)) >> self.shift

    def index(self, x: NDArray[np.float64], *, absolute: bool = False) -> NDArray[np.int64]:
        """Bin index of each value of ``x`` (>= 0, finite; with ``absolute``, of ``|x|``), same
        shape."""
        bits = np.ascontiguousarray(x, dtype=np.float64).view(np.int64)
        if absolute:
            idx = np.bitwise_and(bits, np.int64(0x7FFFFFFFFFFFFFFF))  # clear the sign bit
            idx >>= self.shift
        else:
            idx = bits >> self.shift
        idx -= self._base() - 1
        return np.clip(idx, 0, self.n_bins - 1, out=idx)

    def edges(self) -> NDArray[np.float64]:
        """``n_bins + 1`` edges: 0, ``2**lo_exp``, ..., ``2**hi_exp``, inf."""
        k = np.arange(self.n_bins - 1, dtype=np.int64) + self._base()
        inner = (k << self.shift).view(np.float64)
        return np.concatenate([[0.0], inner, [np.inf]])

    def counts(self, x: NDArray[np.float64], ok: NDArray[np.bool_] | None = None, *,
               absolute: bool = False) -> NDArray[np.int64]:
        """Counts of ``x (n, *shape)`` (with ``absolute``: of ``|x|``) along axis 0 for each
        trailing index: ``(*shape, n_bins)``.

        Entries where ``ok`` (broadcastable to ``x``) is False are not counted.
        """
        x = np.asarray(x, dtype=np.float64)
        inner = int(np.prod(x.shape[1:], dtype=np.int64))
        nb = self.n_bins
        flat = self.index(x, absolute=absolute).reshape(x.shape[0], inner)
        flat += (np.arange(inner, dtype=np.int64) * nb)[None, :]
        if ok is not None:
            keep = np.broadcast_to(ok, x.shape).reshape(x.shape[0], inner)
            flat = flat[keep]
        out = np.bincount(flat.ravel(), minlength=inner * nb)
        return out.astype(np.int64, copy=False).reshape(x.shape[1:] + (nb,))

    def quantiles(
        self, counts: NDArray[np.int64], q: ArrayLike, maximum: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Sample quantiles ``q`` (fractions in (0, 1]) from ``counts (..., n_bins)``.

        Returns ``(..., len(q))``; NaN where the count is 0. The value is interpolated linearly
        within the bin that holds the ``ceil(q n)``-th smallest sample and clipped to
        ``maximum`` (the exact sample maximum, if given), so it is within
        :attr:`relative_accuracy` of the exact sample quantile.
        """
        counts = np.asarray(counts, dtype=np.int64)
        qs = np.atleast_1d(np.asarray(q, dtype=float))
        edges = self.edges()
        cum = np.cumsum(counts, axis=-1)
        n = cum[..., -1]
        out = np.full(counts.shape[:-1] + (qs.size,), np.nan)
        mx = None if maximum is None else np.broadcast_to(np.asarray(maximum, float), n.shape)
        for j, qq in enumerate(qs):
            if not (0.0 < qq <= 1.0):
                raise ValueError(f"quantile {qq} is not in (0, 1]")
            rank = np.ceil(qq * n - 1e-9 * n).astype(np.int64)  # 1-based rank, robust to q*n rounding
            rank = np.clip(rank, 1, None)
            # first bin whose cumulative count reaches the rank (cum is non-decreasing)
            b = np.minimum((cum < rank[..., None]).sum(axis=-1), self.n_bins - 1)
            before = np.take_along_axis(cum, b[..., None], -1)[..., 0] - np.take_along_axis(
                counts, b[..., None], -1)[..., 0]
            inbin = np.take_along_axis(counts, b[..., None], -1)[..., 0]
            lo = edges[b]
            hi = edges[b + 1]
            if mx is not None:
                hi = np.where(np.isfinite(hi), np.minimum(hi, np.maximum(mx, lo)), np.maximum(mx, lo))
            else:
                hi = np.where(np.isfinite(hi), hi, lo)
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = (rank - before - 0.5) / inbin
            v = lo + np.clip(frac, 0.0, 1.0) * (hi - lo)
            if mx is not None:
                v = np.where(rank >= n, mx, np.minimum(v, mx))  # the largest sample is known exactly
            out[..., j] = np.where(n > 0, v, np.nan)
        return out


# --------------------------------------------------------------------------- binomial CI
def clopper_pearson(k: ArrayLike, n: ArrayLike, confidence: float = 0.95):
    """Exact (Clopper-Pearson) confidence interval of a binomial proportion ``k / n``.

    Returns ``(lower, upper)`` arrays; NaN where ``n == 0``. The interval covers the true
    proportion with probability at least ``confidence``.
    """
    from scipy.special import betaincinv

    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    a = 1.0 - confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(k > 0, betaincinv(np.maximum(k, 1e-300), n - k + 1, a / 2), 0.0)
        hi = np.where(k < n, betaincinv(k + 1, np.maximum(n - k, 1e-300), 1 - a / 2), 1.0)
    bad = ~(n > 0)
    return np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)


# --------------------------------------------------------------------------- progress bar
def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    h, r = divmod(s, 3600)
    m, s = divmod(r, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:d}:{s:02d}"


class Progress:
    """A one-line progress bar with an ETA on a terminal (stderr by default).

    Nothing is drawn when ``enabled`` is False or the stream is not a terminal, and nothing in
    the first ``delay_s`` seconds (short runs stay quiet). Redraws at most ``10`` times a second.

    Parameters
    ----------
    total : int
        Units of work (e.g. sampled robots).
    label : str
        Shown before the bar.
    """

    def __init__(self, total: int, label: str = "", *, stream: TextIO | None = None,
                 enabled: bool = True, delay_s: float = 1.0, width: int = 28):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(enabled) and bool(isatty and isatty())
        self.delay_s = delay_s
        self.width = width
        self.done = 0
        self.t0 = time.monotonic()
        self._last = 0.0
        self._drawn = False

    def update(self, n: int) -> None:
        """``n`` more units done."""
        self.done = min(self.done + int(n), self.total)
        if not self.enabled:
            return
        now = time.monotonic()
        el = now - self.t0
        if el < self.delay_s or (now - self._last < 0.1 and self.done < self.total):
            return
        self._last = now
        frac = self.done / self.total
        eta = el * (1 - frac) / frac if frac > 0 else float("inf")
        fill = int(round(frac * self.width))
        bar = "#" * fill + "-" * (self.width - fill)
        self.stream.write(
            f"\r{self.label} [{bar}] {100 * frac:5.1f}% {self.done}/{self.total} "
            f"elapsed {_fmt_s(el)} ETA {_fmt_s(eta)}  "
        )
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
