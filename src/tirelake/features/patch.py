"""The contact patch: where it lies against the encoder, then entry B and exit D per passage.

Two stages, neither assuming where the patch sits relative to the index pulse (the sensor may be
glued anywhere around the circumference, so a patch can straddle the index):

1. **The run's patch phase.** The sensor is glued to the tire, so the patch passes it at (nearly)
   the same encoder angle every revolution; wind-up and slip move it by a degree or two. Averaging
   the circumferential signal over a few revolutions spread through the run, bin by encoder angle
   (a synchronous average: noise, dropouts and spikes average out, the patch does not), gives a
   mean revolution whose two extremes of opposite sign bracket the patch. Which comes first in
   the rolling direction is the sensor's polarity: the simulator's liner is stretched in the
   patch (maximum at B, minimum at D), a sensor mounted the other way round gives the reverse.
2. **Each passage.** At every crossing of that phase the low-passed circumferential signal is
   searched for its two extremes (``find_extremes``), refined to a fraction of a sample by a
   parabola through the extreme sample and its neighbours. B is the first in time, D the second,
   C their midpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tirelake.features.kernels import angle_bins, bin_means, row_extremes
from tirelake.features.medians import upper_median
from tirelake.features.params import FeatureParams

PHASE_BINS = 360  # one-degree bins of the synchronous average
_NEIGHBOURS = np.array([-1, 0, 1], dtype=np.int64)
_CHUNKS = 6  # stretches of the run the average is taken over
_TURNS_PER_CHUNK = 2

# Why a passage's patch was not found (bits of ``Extremes.problem``).
AT_SEARCH_EDGE = 1  # an extreme sits on the edge of the search range: not a peak
WRONG_ORDER = 2  # the extremes come in the opposite order to the run's polarity
SPAN = 4  # B–D outside [min_patch_deg, max_patch_deg]
WEAK = 8  # an extreme weaker than min_peak_fraction of the run's typical one, or not of its sign
OFF_CENTRE = 16  # C too far from the run's patch phase
NO_PHASE = 32  # the run's patch phase could not be found at all
PATCH_PROBLEMS = {
    AT_SEARCH_EDGE: "extreme at the search edge",
    WRONG_ORDER: "extremes in the wrong order",
    SPAN: "implausible B-D span",
    WEAK: "no clear extremes of opposite sign",
    OFF_CENTRE: "centre off the run's patch phase",
    NO_PHASE: "no patch in the synchronous average",
}


@dataclass(frozen=True)
class PatchPhase:
    """Where the run's patch lies against the encoder counts (modulo the counts per revolution)."""

    found: bool
    centre_counts: float  # counts modulo cpr of the patch centre C
    polarity: int  # +1: the maximum comes first (at B); -1: the minimum does
    span_deg: float  # B–D of the average revolution
    reason: str = ""


def patch_phase(
    ax: np.ndarray,
    encoder: np.ndarray,
    counts_per_rev: int,
    rate: float,
    range_g: float,
    params: FeatureParams,
    quality: np.ndarray | None = None,
) -> PatchPhase:
    """The run's patch phase from a synchronous average of ``ax`` over a few spread-out revolutions.

    Samples the ingest flagged (``quality`` bits), zeros, the rails, and then any sample far from
    its bin's first average (a slip-ring spike of hundreds of g would otherwise outweigh the patch
    at low speed) are left out.
    """
    n = int(ax.shape[0])
    cpr = int(counts_per_rev)
    turn = cpr / max(rate, 1e-9)  # samples per revolution
    chunk = int(min(n, math.ceil(_TURNS_PER_CHUNK * turn)))
    stride = max(1, int(turn / (1.5 * PHASE_BINS)))  # about 1.5 samples per bin and turn
    firsts = (np.arange(_CHUNKS) * (max(n - chunk, 0) // max(_CHUNKS - 1, 1))).astype(np.int64)
    picks = (firsts[:, None] + np.arange(0, chunk, stride)[None, :]).ravel()
    flags = np.zeros(0, np.uint8) if quality is None else np.asarray(quality, dtype=np.uint8)
    values, bins, ok = angle_bins(ax, encoder, flags, picks, cpr, PHASE_BINS, float(range_g))
    counts, mean = bin_means(values, bins, ok, PHASE_BINS)
    if np.count_nonzero(counts) < PHASE_BINS // 2:
        return PatchPhase(False, 0.0, 1, 0.0, "too few valid samples for the synchronous average")
    # second pass without the outliers of the first (robust to spikes the checks above let through)
    residual = np.abs(values - mean[bins])
    typical = upper_median(residual[ok])
    floor = 0.25 * float(mean.max() - mean.min())  # a clean signal has almost no spread within a bin
    ok &= residual <= max(8.0 * typical, floor)
    counts, mean = bin_means(values, bins, ok, PHASE_BINS)
    empty = counts == 0
    if empty.any():  # circular interpolation over bins no sample fell in
        filled = np.flatnonzero(~empty)
        mean[empty] = np.interp(np.flatnonzero(empty), filled, mean[filled], period=PHASE_BINS)
    mean -= upper_median(mean)
    hi, lo = int(np.argmax(mean)), int(np.argmin(mean))
    forward = (lo - hi) % PHASE_BINS  # bins from the maximum on to the minimum
    polarity, first, span_bins = (
        (1, hi, forward) if forward <= PHASE_BINS // 2 else (-1, lo, PHASE_BINS - forward)
    )
    span_deg = span_bins * 360.0 / PHASE_BINS
    spread = 1.4826 * upper_median(np.abs(mean))
    centre = ((first + 0.5 + span_bins / 2.0) % PHASE_BINS) * cpr / PHASE_BINS
    if not params.min_patch_deg <= span_deg <= params.max_patch_deg:
        return PatchPhase(False, centre, polarity, span_deg, f"its extremes lie {span_deg:.0f}° apart")
    if not (mean[hi] > 0 > mean[lo]) or mean[hi] - mean[lo] < 2.0 * spread:
        return PatchPhase(
            False, centre, polarity, span_deg, "its extremes do not stand out of the revolution"
        )
    return PatchPhase(True, centre, polarity, span_deg)


def passage_counts(
    phase: PatchPhase, first_count: float, last_count: float, counts_per_rev: int
) -> np.ndarray:
    """The counts at which the patch centre passes, over the recording's count range."""
    cpr = int(counts_per_rev)
    m0 = math.ceil((first_count - phase.centre_counts) / cpr)
    m1 = math.floor((last_count - phase.centre_counts) / cpr)
    return phase.centre_counts + cpr * np.arange(m0, m1 + 1, dtype=np.float64)


@dataclass(frozen=True)
class Extremes:
    """Entry B and exit D of each passage, as fractional columns of its segment."""

    b_col: np.ndarray
    d_col: np.ndarray
    b_value: np.ndarray  # the low-passed circumferential acceleration at B and D (g)
    d_value: np.ndarray
    problem: np.ndarray  # uint8 bits of the module's problem constants; 0 = found


def _parabola(y0: np.ndarray, y1: np.ndarray, y2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertex offset (−0.5 … 0.5) and height of the parabola through three equally spaced values."""
    curvature = y0 - 2.0 * y1 + y2
    safe = np.where(curvature != 0.0, curvature, 1.0)
    delta = np.where(curvature != 0.0, 0.5 * (y0 - y2) / safe, 0.0)
    delta = np.minimum(np.maximum(delta, -0.5), 0.5)
    return delta, y1 - 0.25 * (y0 - y2) * delta


def find_extremes(
    filtered_ax: np.ndarray,
    centre_col: int,
    search_cols: int,
    polarity: int,
    samples_per_deg: np.ndarray,
    params: FeatureParams,
) -> Extremes:
    """The two extremes of each row within ``centre_col ± search_cols``, B the first, D the second.

    ``samples_per_deg`` (one per row) turns the B–D distance into degrees for the span check.
    Rows are flagged rather than dropped; the run's typical extreme (the median over the rows)
    is the yardstick of ``min_peak_fraction``.
    """
    lo, hi = centre_col - search_cols, centre_col + search_cols + 1
    region = filtered_ax[:, lo:hi]
    rows, length = filtered_ax.shape
    i_max, i_min = row_extremes(filtered_ax, lo, hi)
    problem = np.zeros(rows, dtype=np.uint8)
    last = hi - lo - 1
    problem[(i_max == 0) | (i_max == last) | (i_min == 0) | (i_min == last)] |= AT_SEARCH_EDGE
    i_b, i_d = (i_max, i_min) if polarity > 0 else (i_min, i_max)
    problem[i_b >= i_d] |= WRONG_ORDER
    cols_b, cols_d = lo + i_b, lo + i_d
    flat = filtered_ax.reshape(-1)
    base = np.arange(rows, dtype=np.int64)[:, None] * length + _NEIGHBOURS
    # each extreme and its two neighbours, B's rows then D's, as three contiguous columns
    y = flat[(np.concatenate([base + cols_b[:, None], base + cols_d[:, None]])).T]
    delta, value = _parabola(y[0], y[1], y[2])
    db, dd, vb, vd = delta[:rows], delta[rows:], value[:rows], value[rows:]
    b_col, d_col = cols_b + db, cols_d + dd
    span_deg = (d_col - b_col) / samples_per_deg
    problem[(span_deg < params.min_patch_deg) | (span_deg > params.max_patch_deg)] |= SPAN
    base = 0.5 * (region[:, 0] + region[:, -1])
    height_b, height_d = polarity * (vb - base), polarity * (base - vd)  # both positive for a patch
    typical_b = upper_median(height_b)
    typical_d = upper_median(height_d)
    weak = (height_b <= params.min_peak_fraction * max(typical_b, 0.0)) | (
        height_d <= params.min_peak_fraction * max(typical_d, 0.0)
    )
    problem[weak | (height_b <= 0) | (height_d <= 0)] |= WEAK
    return Extremes(b_col, d_col, vb, vd, problem)


def problem_names(bits: int) -> list[str]:
    return [name for bit, name in PATCH_PROBLEMS.items() if bits & bit]


__all__ = [
    "PATCH_PROBLEMS",
    "PHASE_BINS",
    "Extremes",
    "PatchPhase",
    "find_extremes",
    "passage_counts",
    "patch_phase",
    "problem_names",
]
