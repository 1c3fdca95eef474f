"""A smooth encoder angle from quantised, jittery counts: straight lines fitted locally in time.

The spindle encoder's counts are floor(cpr · angle / 360°) read at 10 kHz: a staircase of
0.18° steps (2048 counts) whose edges the DAQ sees up to a sample early or late. Read as they are,
they would put every resampled point up to a count and a sample off, and at 90 km/h a sample is
0.47°. Over a short span (a few tens of degrees, a few hundredths of a second) the wheel turns at
a constant rate, so a least-squares line through ``count + 0.5`` (the middle of each count's
interval) against the sample number recovers the angle to a few hundredths of a count.

The fits are done for many spans at once (one row per span, one compiled loop over them:
``kernels.line_fits``): the same code serves the index pulses (where each revolution starts) and
the contact patches (where the window is resampled). A row whose counts run backwards or jump is
reported as a glitch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tirelake.features.kernels import line_fits


@dataclass(frozen=True)
class LineFits:
    """One straight line ``counts(sample) = offset + rate · (sample − centre)`` per span."""

    centre: np.ndarray  # int64: the sample each line is referred to
    offset: np.ndarray  # float64: the smoothed count at ``centre`` (count + 0.5 convention)
    rate: np.ndarray  # float64: counts per sample
    glitch: np.ndarray  # bool: counts ran backwards, jumped, or strayed from the line

    def counts_at(self, sample: np.ndarray) -> np.ndarray:
        """The smoothed count at (fractional) samples, one column per row's own line."""
        return self.offset[:, None] + self.rate[:, None] * (sample - self.centre[:, None])

    def sample_at(self, counts: np.ndarray) -> np.ndarray:
        """The (fractional) sample where each row's line reaches ``counts`` (rows × columns)."""
        rate = np.where(self.rate > 0, self.rate, np.nan)
        return self.centre[:, None] + (counts - self.offset[:, None]) / rate[:, None]


def fit_lines(
    encoder: np.ndarray,
    centres: np.ndarray,
    half_width: int,
    stride: int = 1,
    tolerance_counts: float | None = None,
) -> LineFits:
    """Fit a line to the counts of ``[centre − half_width, centre + half_width]`` for each centre.

    ``stride`` thins the samples used (the fit needs tens of points, not hundreds). Spans reaching
    past the recording are shifted inside it (their line is then referred to the same centre).
    ``tolerance_counts``: a point further than this from its line, or a count running backwards,
    marks the row as a glitch (default: 2 counts plus two samples' worth of rotation).
    """
    centres = np.asarray(centres, dtype=np.int64)
    n = encoder.shape[0]
    half_width = max(1, int(half_width))
    stride = max(1, int(stride))
    if centres.size == 0:
        empty = np.zeros(0)
        return LineFits(centres, empty, empty, np.zeros(0, dtype=bool))
    lag0 = -half_width
    m = (2 * half_width) // stride + 1  # the lags lag0, lag0 + stride, … up to +half_width
    span = (m - 1) * stride
    # Spans reaching past the recording are shifted inside it: x then differs from the lags by a
    # constant per row, which leaves the slope unchanged and moves the intercept by rate · shift.
    lo = np.minimum(np.maximum(centres + lag0, 0), max(n - 1 - span, 0))  # np.clip costs 15 µs
    counts = np.ascontiguousarray(encoder)
    if span >= n:  # a span longer than the recording: its last count repeats
        counts = np.concatenate([counts, np.full(span, counts[-1], dtype=counts.dtype)])
    offset, rate, worst, backwards = line_fits(counts, lo, centres, m, stride, lag0)
    if tolerance_counts is None:
        tolerance_counts = 2.0 + 2.0 * float(np.median(np.abs(rate)))
    glitch = backwards | (worst > tolerance_counts)
    return LineFits(centres, offset, rate, glitch)


__all__ = ["LineFits", "fit_lines"]
