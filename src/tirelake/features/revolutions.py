"""Revolutions from the encoder's index pulse and counts, with the irregular ones marked.

A revolution runs from one index pulse to the next. Where each starts is taken from the counts,
not from the pulse's sample alone: the index fires at a fixed count of the encoder disk, so every
pulse's count, smoothed by a local line fit (``encoder.fit_lines``) and read half a sample before
the pulse (the index fired somewhere in the preceding sample interval), gives one estimate of that
count modulo the counts per revolution. Their median over the run is far more precise than any one
pulse (a sample at 90 km/h is 0.47°, most of the ±0.5° budget for the patch centre), and every
pulse is then snapped to it. A pulse that does not fit the run's index count is not an index.

What is irregular, per complete revolution (bits of ``RevolutionGrid.irregular``):

* ``missing_index``: a boundary had no pulse (two revolutions' worth of counts between two pulses);
  it is inferred from the counts, and both revolutions next to it are marked;
* ``extra_index``: a pulse inside the revolution that is not at the index count (or a duplicate);
* ``encoder_counts``: the counts between its two pulses are not the counts per revolution;
* ``encoder_glitch``: the counts ran backwards or jumped near a pulse or in the patch window;
* ``speed_jump``: its speed is off the median of its neighbours by more than ``speed_jump``.

Numbering: revolution 0 starts at the first boundary; the samples before it are revolution −1 and
the samples after the last boundary the last revolution, both incomplete. Inferred boundaries
are counted, so a missing pulse never gives two patches the same revolution number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tirelake.features.encoder import fit_lines
from tirelake.features.medians import upper_median
from tirelake.features.params import FeatureParams
from tirelake.features.views import stretches

MISSING_INDEX = 1
EXTRA_INDEX = 2
ENCODER_COUNTS = 4
ENCODER_GLITCH = 8
SPEED_JUMP = 16
IRREGULAR_REASONS: dict[int, str] = {
    MISSING_INDEX: "missing_index",
    EXTRA_INDEX: "extra_index",
    ENCODER_COUNTS: "encoder_counts",
    ENCODER_GLITCH: "encoder_glitch",
    SPEED_JUMP: "speed_jump",
}
_MIN_PIECE = 3  # a run of fewer consistent pulses than this is not a stretch of the index


@dataclass(frozen=True)
class RevolutionGrid:
    """Where each revolution starts, in smoothed counts and in (fractional) samples."""

    counts_per_rev: int
    boundary_counts: np.ndarray  # (K,) float64, increasing
    boundary_samples: np.ndarray  # (K,) float64
    inferred: np.ndarray  # (K,) bool: boundary without an index pulse
    irregular: np.ndarray  # (K - 1,) uint8 bit set per complete revolution
    rate: float  # counts per sample, median over the run
    index_pulses: int  # rising edges seen on the index channel

    @property
    def n_boundaries(self) -> int:
        return int(self.boundary_counts.shape[0])

    def revolution_of(self, counts: np.ndarray) -> np.ndarray:
        """Revolution number (−1 … K − 1) of smoothed counts."""
        return np.searchsorted(self.boundary_counts, counts, side="right").astype(np.int64) - 1

    def start_counts(self, revolution: np.ndarray) -> np.ndarray:
        """The smoothed count where each revolution starts (revolution −1: one turn before the first)."""
        if self.n_boundaries == 0:
            return np.full(np.shape(revolution), np.nan)
        padded = np.concatenate([[self.boundary_counts[0] - self.counts_per_rev], self.boundary_counts])
        return padded[np.asarray(revolution) + 1]

    def complete(self, revolution: np.ndarray) -> np.ndarray:
        """True for revolutions bounded by two boundaries (0 … K − 2)."""
        revolution = np.asarray(revolution)
        return (revolution >= 0) & (revolution < self.n_boundaries - 1)

    def rates(self) -> np.ndarray:
        """Counts per sample of each complete revolution."""
        c, s = self.boundary_counts, self.boundary_samples
        return (c[1:] - c[:-1]) / np.maximum(s[1:] - s[:-1], 1e-9)  # np.diff costs 8 µs a call

    def irregular_bits(self, revolution: np.ndarray) -> np.ndarray:
        """The irregular bits of each revolution (0 for the incomplete first and last)."""
        revolution = np.asarray(revolution)
        ok = self.complete(revolution)
        out = np.zeros(revolution.shape, dtype=np.uint8)
        out[ok] = self.irregular[revolution[ok]]
        return out


def index_pulses(index: np.ndarray) -> np.ndarray:
    """Samples where the index channel rises (a pulse held high for several samples counts once)."""
    index = np.asarray(index)
    # A bool view reads the 0/1 bytes ten times faster than comparing uint8 values.
    on = np.flatnonzero(index.view(np.bool_) if index.dtype.itemsize == 1 else index)
    if on.size == 0:
        return on.astype(np.int64)
    rising = np.empty(on.size, dtype=bool)
    rising[0] = True
    np.greater(on[1:] - on[:-1], 1, out=rising[1:])
    return on[rising].astype(np.int64)


def _centre(values: np.ndarray, tolerance: float) -> float:
    """Mean of the values within ``tolerance`` of their median: robust to stray pulses, and unbiased
    where the median is not (a steady speed samples only a few phases of the index's sample interval)."""
    middle = upper_median(values)
    near = values[np.abs(values - middle) <= tolerance]
    return float(near.sum() / near.size) if near.size else middle  # np.mean's checks cost 10 µs


def _pieces(wrapped: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Split the pulses into stretches of one index count; return each pulse's reference and validity.

    A stretch ends where the count jumps (an encoder that lost counts for good starts a new one);
    stretches shorter than ``_MIN_PIECE`` pulses are stray pulses, not the index.
    """
    jumps = np.abs(wrapped[1:] - wrapped[:-1]) > tolerance
    if not jumps.any():  # the usual case: one stretch, the whole run
        reference = np.empty_like(wrapped)
        reference.fill(_centre(wrapped, tolerance))  # np.full costs 5 µs more
        valid = np.empty(wrapped.shape, dtype=bool)
        valid.fill(wrapped.size >= _MIN_PIECE)
        return reference, valid
    cut = np.concatenate([[0], np.cumsum(jumps)])
    reference = np.empty_like(wrapped)
    valid = np.zeros(wrapped.shape, dtype=bool)
    for piece in np.unique(cut):  # one stretch per run, unless the encoder jumped
        members = cut == piece
        reference[members] = _centre(wrapped[members], tolerance)
        valid[members] = np.count_nonzero(members) >= _MIN_PIECE
    if not valid.any() and wrapped.size:  # too few pulses for stretches: trust the median
        reference[:] = upper_median(wrapped)
        valid = np.abs(wrapped - reference) <= tolerance
    return reference, valid


def _rollingupper_median(values: np.ndarray, width: int) -> np.ndarray:
    if values.size == 0:
        return values
    half = width // 2
    padded = np.concatenate([np.full(half, values[0]), values, np.full(half, values[-1])])
    return np.partition(stretches(padded, width), half, axis=1)[:, half]


def build_revolution_grid(
    encoder: np.ndarray, index: np.ndarray, counts_per_rev: int, params: FeatureParams
) -> RevolutionGrid:
    """The run's revolutions from increasing encoder counts and the index channel."""
    cpr = int(counts_per_rev)
    n = int(encoder.shape[0])
    pulses = index_pulses(index)
    mean_rate = (float(encoder[-1]) - float(encoder[0])) / max(n - 1, 1)
    half = max(16, math.ceil(5.0 * cpr / 360.0 / max(mean_rate, 1e-9)))
    half = min(half, max(1, n // 4))
    tolerance = params.index_tolerance_counts + 2.0 * mean_rate
    fits = fit_lines(encoder, pulses, half, tolerance_counts=tolerance)
    rate = upper_median(fits.rate) if pulses.size else mean_rate
    theta = fits.offset - 0.5 * fits.rate  # the count half a sample before each pulse

    residue = np.mod(theta, cpr)
    wrapped = np.mod(residue - (residue[0] if residue.size else 0.0) + cpr / 2.0, cpr) - cpr / 2.0
    reference, valid = _pieces(wrapped, tolerance)
    reference = reference + (residue[0] if residue.size else 0.0)
    snapped = reference + cpr * np.rint((theta - reference) / cpr)
    valid &= ~fits.glitch & (np.abs(theta - snapped) <= tolerance)
    samples = pulses - 0.5 + (snapped - theta) / np.where(fits.rate > 0, fits.rate, np.nan)
    valid &= np.isfinite(samples)

    counts_b, samples_b = snapped[valid], samples[valid]
    stray: list[float] = [] if valid.all() else [float(p) for p in pulses[~valid]]
    if counts_b.size > 1 and (counts_b[1:] - counts_b[:-1] < 0.5 * cpr).any():  # duplicates: keep the first
        keep = [0]
        for k in range(1, counts_b.size):  # only reached when the index misbehaves
            if counts_b[k] - counts_b[keep[-1]] >= 0.5 * cpr:
                keep.append(k)
            else:
                stray.append(float(samples_b[k]))
        counts_b, samples_b = counts_b[keep], samples_b[keep]

    if counts_b.size < 2:
        return _grid_without_index(encoder, cpr, counts_b, rate, pulses.size)

    counts_all, samples_all, inferred, gap_error = _fill_gaps(counts_b, samples_b, cpr)
    k = counts_all.size
    irregular = np.zeros(k - 1, dtype=np.uint8)
    irregular[inferred[:-1] | inferred[1:]] |= MISSING_INDEX
    irregular[np.abs(gap_error) > tolerance] |= ENCODER_COUNTS
    if stray:
        where = np.searchsorted(samples_all, np.asarray(stray, dtype=np.float64)) - 1
        inside = (where >= 0) & (where < k - 1)
        irregular[where[inside]] |= EXTRA_INDEX
    glitched = pulses[fits.glitch]
    if glitched.size:
        where = np.searchsorted(samples_all, glitched.astype(np.float64))
        for side in (where - 1, where):  # the revolutions on both sides of the pulse
            inside = (side >= 0) & (side < k - 1)
            irregular[side[inside]] |= ENCODER_GLITCH
    rates = (counts_all[1:] - counts_all[:-1]) / (samples_all[1:] - samples_all[:-1])
    width = min(params.speed_neighbours, rates.size if rates.size % 2 else rates.size - 1)
    if width >= 3:
        typical = _rollingupper_median(rates, width)
        irregular[np.abs(rates / typical - 1.0) > params.speed_jump] |= SPEED_JUMP
    return RevolutionGrid(cpr, counts_all, samples_all, inferred, irregular, rate, int(pulses.size))


def _fill_gaps(
    counts: np.ndarray, samples: np.ndarray, cpr: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Insert the boundaries of missing pulses; return, per revolution, how far its gap's counts are off.

    A gap of T turns between two pulses gets T − 1 inferred boundaries, ``cpr`` counts apart, at
    samples spaced evenly in between (the speed is constant over a few revolutions).
    """
    gaps = counts[1:] - counts[:-1]
    turns = np.maximum(np.rint(gaps / cpr), 1).astype(np.int64)
    error_per_gap = gaps - turns * cpr
    if (turns == 1).all():
        return counts, samples, np.zeros(counts.size, dtype=bool), error_per_gap
    gap = np.repeat(np.arange(turns.size), turns)  # the gap each revolution lies in
    step = np.arange(gap.size) - np.repeat(np.cumsum(turns) - turns, turns)  # 0 … T − 1 within it
    starts_counts = counts[gap] + step * cpr
    starts_samples = samples[gap] + step / turns[gap] * (samples[gap + 1] - samples[gap])
    out_counts = np.concatenate([starts_counts, counts[-1:]])
    out_samples = np.concatenate([starts_samples, samples[-1:]])
    inferred = np.concatenate([step > 0, [False]])
    return out_counts, out_samples, inferred, error_per_gap[gap]


def _grid_without_index(
    encoder: np.ndarray, cpr: int, known: np.ndarray, rate: float, n_pulses: int
) -> RevolutionGrid:
    """No usable index: boundaries every ``cpr`` counts from the counts alone, all marked missing."""
    residue = float(np.mod(known[0], cpr)) if known.size else 0.0
    first, last = float(encoder[0]), float(encoder[-1])
    m0, m1 = math.ceil((first - residue) / cpr), math.floor((last - residue) / cpr)
    counts = residue + cpr * np.arange(m0, m1 + 1, dtype=np.float64)
    samples = np.searchsorted(encoder, counts).astype(np.float64)
    k = counts.size
    inferred = np.ones(k, dtype=bool)
    irregular = np.full(max(k - 1, 0), MISSING_INDEX, dtype=np.uint8)
    return RevolutionGrid(cpr, counts, samples, inferred, irregular, rate, n_pulses)


def irregular_names(bits: int) -> list[str]:
    """The names of the irregularities set in one revolution's bits."""
    return [name for bit, name in IRREGULAR_REASONS.items() if bits & bit]


__all__ = [
    "ENCODER_COUNTS",
    "ENCODER_GLITCH",
    "EXTRA_INDEX",
    "IRREGULAR_REASONS",
    "MISSING_INDEX",
    "SPEED_JUMP",
    "RevolutionGrid",
    "build_revolution_grid",
    "index_pulses",
    "irregular_names",
]
