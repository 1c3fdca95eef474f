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


# Why a row's patch was not found (the same bits as ``patch``'s constants; kept here so the
# kernel needs no import from its caller).
_AT_SEARCH_EDGE = 1
_WRONG_ORDER = 2
_SPAN = 4
_WEAK = 8
_NO_RADIAL_DIP = 64


@njit(cache=True, nogil=True)
def _vertex(y0: float, y1: float, y2: float) -> tuple[float, float]:
    """Vertex offset (−0.5 … 0.5) and height of the parabola through three equally spaced values."""
    curvature = y0 - 2.0 * y1 + y2
    if curvature == 0.0:
        return 0.0, y1
    delta = min(max(0.5 * (y0 - y2) / curvature, -0.5), 0.5)
    return delta, y1 - 0.25 * (y0 - y2) * delta


@njit(cache=True, nogil=True)
def _steepest(z: np.ndarray, i: int, first: int, final: int, sign: float) -> float:
    """The fractional column of the steepest fall (``sign`` −1) or rise (+1) of row ``i`` of ``z``
    between columns ``first`` and ``final`` (central differences, refined by a parabola)."""
    best, at = -np.inf, first
    for k in range(first, final + 1):
        v = sign * (z[i, k + 1] - z[i, k - 1])
        if v > best:
            best, at = v, k
    y0 = sign * (z[i, at] - z[i, at - 2])
    y2 = sign * (z[i, at + 2] - z[i, at])
    delta, _ = _vertex(y0, best, y2)
    return at + delta


@njit(cache=True, nogil=True)
def patch_witnesses(
    ax: np.ndarray,
    az: np.ndarray,
    lo: int,
    hi: int,
    first_col: int,
    last_col: int,
    leak: float,
    radial_sign: float,
    half_level: float,
    rate: np.ndarray,
    polarity: int,
    samples_per_deg: np.ndarray,
    tolerance_deg: float,
    span_deg: tuple[float, float],
    agree_deg: float,
    out: np.ndarray,
    problem: np.ndarray,
    disagree: np.ndarray,
) -> None:
    """Both witnesses of each row's contact patch, from the low-passed segments (rows × columns).

    Radial: the deepest sample of ``z = radial_sign · az`` within ``lo … hi − 1`` lies inside the
    patch; walking out from it to where ``z`` climbs back above half the out-of-patch level ω²r
    (``half_level`` · ``rate[i]``², ``rate`` the row's counts per sample) finds the dip. Each edge
    is then where the radial signal changes fastest, between that crossing and the shoulder
    beyond it (the edge lobe's peak, where ``z`` stops rising outwards, looked for up to the
    trusted columns ``first_col … last_col``): the middle of the curvature step, which is where
    the circumferential signal peaks (for a belt that does not stretch, ax ≈ −h·d(az)/ds). A row
    whose deepest sample is not below the threshold, whose dip reaches the search range's edge,
    or whose radial signal still steepens at the trusted columns' end, has no radial dip.

    Circumferential: ``ax − leak · az`` (the radial signal's leak into x removed) has its entry
    extreme B within ``tolerance_deg`` of the radial entry edge and its exit extreme D of the
    opposite sign within as much of the exit edge (``polarity`` +1: the maximum at B); each
    is refined by a parabola. An extreme on the edge of its tolerance window is not a peak there.

    Checks of one row alone: B–D and the dip's width within ``span_deg`` (min, max), B above and
    D below the signal midway between them (for ``polarity`` +1), and the two centres (B–D
    midpoint, dip midpoint) within ``agree_deg``; ``samples_per_deg[i]`` turns degrees into the
    row's columns (NaN: no encoder line, nothing found).

    ``out[i]``: radial entry and exit columns, B and D columns, the corrected ax at B and at D,
    B's height above and D's depth below the signal midway, the B–D midpoint minus the dip's
    midpoint in degrees, and C, the mean of the two midpoints (a column). ``problem[i]``: the
    bits above (0: both witnesses found); ``disagree[i]``: the centres lie more than
    ``agree_deg`` apart.
    """
    rows = ax.shape[0]
    last = ax.shape[1] - 3  # a parabola through central differences needs two neighbours
    for i in range(rows):
        bits = 0
        out[i, :] = np.nan
        disagree[i] = True
        t = half_level * rate[i] * rate[i]
        spd = samples_per_deg[i]
        if not spd > 0.0:
            problem[i] = _NO_RADIAL_DIP
            continue
        deepest = lo
        depth = radial_sign * az[i, lo]
        for k in range(lo + 1, hi):
            v = radial_sign * az[i, k]
            if v < depth:
                depth, deepest = v, k
        if not depth < t:
            problem[i] = _NO_RADIAL_DIP
            continue
        left = deepest
        while left > lo and radial_sign * az[i, left - 1] < t:
            left -= 1
        right = deepest
        while right < hi - 1 and radial_sign * az[i, right + 1] < t:
            right += 1
        if left == lo or right == hi - 1:  # the dip is not bounded within the search range
            problem[i] = _NO_RADIAL_DIP
            continue
        # the shoulders may lie past the search range (a long patch's broad edge), not past the
        # columns the filter can be trusted in
        inner, outer = max(first_col, 2), min(last_col, last)
        shoulder_in = left - 1
        while shoulder_in > inner and radial_sign * (az[i, shoulder_in - 1] - az[i, shoulder_in]) > 0:
            shoulder_in -= 1
        shoulder_out = right + 1
        while shoulder_out < outer and radial_sign * (az[i, shoulder_out + 1] - az[i, shoulder_out]) > 0:
            shoulder_out += 1
        entry = _steepest(az, i, shoulder_in, left, -radial_sign)
        exit_ = _steepest(az, i, right, shoulder_out, radial_sign)
        if entry < inner + 0.5 or exit_ > outer - 0.5:  # still steepening at the trusted columns' end
            problem[i] = _NO_RADIAL_DIP
            continue
        out[i, 0], out[i, 1] = entry, exit_
        cols = np.empty(2, dtype=np.int64)
        tolerance = tolerance_deg * spd
        for side in range(2):
            edge = entry if side == 0 else exit_
            first = max(int(np.ceil(edge - tolerance)), 1)
            final = min(int(np.floor(edge + tolerance)), last)
            sign = float(polarity) if side == 0 else -float(polarity)  # +1: the maximum
            best, at = -np.inf, first
            for k in range(first, final + 1):
                v = sign * (ax[i, k] - leak * az[i, k])
                if v > best:
                    best, at = v, k
            if at in (first, final):
                bits |= _AT_SEARCH_EDGE
            cols[side] = at
        values = np.empty(2)
        for side in range(2):
            k = cols[side]
            y0 = ax[i, k - 1] - leak * az[i, k - 1]
            y1 = ax[i, k] - leak * az[i, k]
            y2 = ax[i, k + 1] - leak * az[i, k + 1]
            delta, height = _vertex(y0, y1, y2)
            out[i, 2 + side] = k + delta
            values[side] = height
        out[i, 4], out[i, 5] = values[0], values[1]
        b, d = out[i, 2], out[i, 3]
        middle = int(np.floor(0.5 * (b + d) + 0.5))
        mid = ax[i, middle] - leak * az[i, middle]
        out[i, 6] = polarity * (values[0] - mid)
        out[i, 7] = polarity * (mid - values[1])
        gap = (0.5 * (b + d) - 0.5 * (entry + exit_)) / spd
        out[i, 8] = gap
        out[i, 9] = 0.25 * (b + d + entry + exit_)
        if b >= d:
            bits |= _WRONG_ORDER
        low, high = span_deg
        span, width = (d - b) / spd, (exit_ - entry) / spd
        if not (low <= span <= high and low <= width <= high):
            bits |= _SPAN
        if not (out[i, 6] > 0.0 and out[i, 7] > 0.0):
            bits |= _WEAK
        disagree[i] = not abs(gap) <= agree_deg
        problem[i] = bits


__all__ = ["angle_bins", "bin_means", "line_fits", "patch_witnesses", "read_windows"]
