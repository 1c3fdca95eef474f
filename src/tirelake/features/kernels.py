"""The few loops of the hot path that numpy cannot do without many passes, compiled with numba.

Why compiled code here and nowhere else: a run has one or two hundred revolutions, and the work
per revolution is a handful of short rows (a line through 64 encoder counts, its largest
residual). As numpy that is a dozen whole-array passes with a broadcast inner loop per row, each
costing tens of µs of call and loop overhead for a few kB of data: the line fits alone were a
tenth of a run's featurize time. Written as one loop over the rows they cost a few µs.

Every kernel here computes exactly what its numpy caller documents (the tests compare them with
the straightforward numpy or scalar version), releases the GIL (``nogil``) so that threads
featurizing runs side by side can overlap in it, and is compiled once per machine (``cache=True``:
the machine code is kept beside this file, or in ``NUMBA_CACHE_DIR``; about 3 s the first time).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")  # x / 0 is inf or NaN, as in numpy
def line_fits(
    encoder: np.ndarray,
    lo: np.ndarray,
    centres: np.ndarray,
    m: int,
    stride: int,
    lag0: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares line through ``encoder[lo + stride·j] + 0.5`` (j = 0 … m − 1) of every row.

    Row i's points sit at lags ``lo[i] − centres[i] + stride·j`` from its centre (``lag0`` is the
    first lag of an unshifted row). Returns the smoothed count at the centre, the slope (counts per
    sample), the largest distance of a point from the line, and whether a count is lower than the
    one before it.
    """
    rows = lo.shape[0]
    offset = np.empty(rows)
    rate = np.empty(rows)
    worst_residual = np.empty(rows)
    backwards = np.zeros(rows, dtype=np.bool_)
    half_span = 0.5 * stride * (m - 1)  # the lags' mean is lag0 + half_span; dx_j = stride·j − half_span
    lag_mean = lag0 + half_span
    sxx = 0.0
    for j in range(m):
        dx = stride * j - half_span
        sxx += dx * dx
    for i in range(rows):
        first = lo[i]
        reference = encoder[first]
        s0 = 0.0
        s1 = 0.0
        previous = reference
        for j in range(m):
            count = encoder[first + stride * j]
            if count < previous:
                backwards[i] = True
            previous = count
            v = float(count - reference)
            s0 += v
            s1 += v * (stride * j - half_span)
        mean = s0 / m
        slope = s1 / sxx
        worst = 0.0
        for j in range(m):
            v = float(encoder[first + stride * j] - reference)
            r = abs(v - mean - slope * (stride * j - half_span))
            worst = max(worst, r)
        shift = float(first - centres[i] - lag0)
        offset[i] = reference + mean - slope * (lag_mean + shift) + 0.5
        rate[i] = slope
        worst_residual[i] = worst
    return offset, rate, worst_residual, backwards


@njit(cache=True, nogil=True)
def read_windows(
    ax: np.ndarray, ay: np.ndarray, az: np.ndarray, cols: np.ndarray, rows: np.ndarray, out: np.ndarray
) -> None:
    """Linear interpolation of each axis's segments (passages × columns, float32) at the fractional
    columns ``cols`` (passages × points), for the passages ``rows``, into ``out`` (3 × passages ×
    points, float32). In float32 as ``lo + (hi − lo) · frac``, the numpy expression's rounding."""
    for axis in range(3):
        segments = ax if axis == 0 else ay if axis == 1 else az
        for r in range(rows.shape[0]):
            i = rows[r]
            for k in range(cols.shape[1]):
                c = cols[i, k]
                i0 = int(c)  # cols are positive: truncation is floor
                frac = np.float32(c - i0)
                lo = segments[i, i0]
                out[axis, i, k] = (segments[i, i0 + 1] - lo) * frac + lo


@njit(cache=True, nogil=True)
def angle_bins(
    ax: np.ndarray,
    encoder: np.ndarray,
    quality: np.ndarray,
    picks: np.ndarray,
    counts_per_rev: int,
    bins: int,
    range_g: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first pass of ``patch.patch_phase``'s average: ``ax[picks]`` (float64), the encoder-angle
    bin of each, and whether it counts: finite, not zero, inside 0.9 × the range and unflagged
    (``quality`` empty: no bits)."""
    p = picks.shape[0]
    values = np.empty(p)
    where = np.empty(p, dtype=np.int64)
    ok = np.empty(p, dtype=np.bool_)
    per_count = 1.0 / counts_per_rev
    limit = 0.9 * range_g
    for k in range(p):
        i = picks[k]
        v = np.float64(ax[i])
        turns = encoder[i] * per_count
        values[k] = v
        where[k] = min(int((turns - np.floor(turns)) * bins), bins - 1)
        ok[k] = abs(v) < limit and v != 0.0 and (quality.shape[0] == 0 or quality[i] == 0)
    return values, where, ok


@njit(cache=True, nogil=True)
def bin_means(
    values: np.ndarray, where: np.ndarray, ok: np.ndarray, bins: int
) -> tuple[np.ndarray, np.ndarray]:
    """Samples and mean (0 where empty) per bin of the ``ok`` values, summed in their order as
    ``np.bincount`` does."""
    counts = np.zeros(bins)
    sums = np.zeros(bins)
    for k in range(values.shape[0]):
        if ok[k]:
            counts[where[k]] += 1.0
            sums[where[k]] += values[k]
    for b in range(bins):
        sums[b] /= max(counts[b], 1.0)
    return counts, sums


@njit(cache=True, nogil=True)
def row_extremes(x: np.ndarray, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.argmax`` and ``np.argmin`` of ``x[:, lo:hi]`` along its rows, in one pass (first
    occurrence wins; a NaN is both the maximum and the minimum, as in numpy)."""
    rows = x.shape[0]
    i_max = np.zeros(rows, dtype=np.int64)
    i_min = np.zeros(rows, dtype=np.int64)
    for i in range(rows):
        top = bottom = x[i, lo]
        k_top = k_bottom = 0
        if not np.isnan(top):
            for k in range(1, hi - lo):
                v = x[i, lo + k]
                if np.isnan(v):
                    k_top = k_bottom = k
                    break
                if v > top:
                    top, k_top = v, k
                elif v < bottom:
                    bottom, k_bottom = v, k
        i_max[i], i_min[i] = k_top, k_bottom
    return i_max, i_min


__all__ = ["angle_bins", "bin_means", "line_fits", "read_windows", "row_extremes"]
