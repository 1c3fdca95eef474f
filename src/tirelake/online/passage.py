"""One contact-patch passage, measured the batch pipeline's way from a bounded stretch of the stream.

``features.extract.locate_patches`` does, for all passages of a run at once: one fixed-length
segment around each passage, the zero-phase 400 Hz low-pass of the segment (FFT × |H|², exact
inside the filter's margin), the patch's two witnesses (the radial dip's edges, B and D near them:
``patch.find_patch``), an encoder line through the counts around the passage, C and the window's
angles turned into fractional samples on that line, the three axes read there by linear
interpolation. Here the same functions (``lowpass_segments``, ``find_patch``, ``fit_lines``,
``sample_quality``) run on one passage as soon as its segment has arrived.

What the batch pipeline takes from the whole run, the stream takes from its past:

* the segment geometry (``OnlinePlan``) is sized for the current speed rather than for the run's
  slowest revolution, and re-sized when the wheel slows down or speeds up;
* the yardsticks of two checks are rolling medians over the last passages (``RollingMedian``)
  instead of run medians: an extreme weaker than ``min_peak_fraction`` of the typical one, and a
  centre more than ``recentre_deg`` off the typical offset from the patch phase;
* whether the run's patch as a whole is doubtful (too many passages whose witnesses disagree, too
  few found) is judged over the last passages (``RollingWitnesses``), not the whole run.

A passage is measured in two steps (``PassageStart``): the encoder line and the filter's product
over all but the segment's last few columns a few samples before it is complete, the rest at the
sample that completes it; that sample's latency is then the last columns and the measurement only.

In ``causal`` mode the axes were low-passed forwards on arrival (``CausalLowpass``); the segment
is then read from the filtered channels, and no margin of look-ahead is needed.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from scipy.signal import sosfilt, sosfilt_zi

from tirelake.features.calibration import SensorCalibration
from tirelake.features.filters import kernel_reach, lowpass_segments, lowpass_sos, segment_length
from tirelake.features.params import FeatureParams
from tirelake.features.patch import (
    DISAGREE,
    OFF_CENTRE,
    RUN_DOUBTFUL,
    WEAK,
    PatchPhase,
    find_patch,
    weak_rows,
)
from tirelake.features.quality import SPIKE_JUMP, SPIKE_LEVEL, sample_quality
from tirelake.features.revolutions import ENCODER_GLITCH
from tirelake.online.buffer import AXES_BLOCK, FILTERED_BLOCK, SampleBuffer
from tirelake.online.config import StreamConfig
from tirelake.online.linefit import LineGeometry, line_at
from tirelake.online.revolutions import IndexTracker
from tirelake.online.suspects import SuspectSamples

AXES = ("ax", "ay", "az")
SPEED_MARGIN = 0.97
LATE_COLUMNS = 8  # segment columns whose filter product waits for the sample completing the segment


@dataclass(frozen=True, eq=False)
class OnlinePlan:
    """Segment geometry for one speed (in samples), as ``features.extract.plan_segments`` sizes it."""

    rate: float  # counts per sample the plan was sized for
    length: int
    half: int  # column of the passage's coarse centre
    margin: int  # columns at both ends where the zero-phase filter is not trusted (0: causal)
    search: int
    valid: int
    reach: int  # a bad sample this close to the window still counts
    reach_window: int  # a passage whose window may reach before the stream start is skipped
    stride: int  # thinning of the encoder line fit
    samples_per_deg: float
    offsets_counts: np.ndarray  # the window's angles from C, in counts (A first)
    shift: int = 0  # causal mode: the segment follows the filter's delay (samples)
    filter_matrix: np.ndarray | None = None  # zero-phase: segment (3, length) @ this = columns first_col…
    first_col: int = 0

    @property
    def right(self) -> int:
        """Samples needed after the coarse centre: the look-ahead of one estimate."""
        return self.length - self.half + self.shift

    @property
    def early(self) -> int:
        """Samples after the coarse centre at which ``begin_passage`` runs.

        Zero-phase: ``LATE_COLUMNS`` before the segment is complete (the encoder line is long
        complete by then), so the sample completing it only adds the product of those few
        columns: a 4 kB slice of the filter matrix instead of 50 kB, read from a cold cache once
        per revolution. Causal: as soon as the encoder line is complete.
        """
        if self.filter_matrix is None:
            return self.valid + 1
        return max(self.valid + 1, self.right - LATE_COLUMNS)

    @cached_property
    def split(self) -> int:
        """Segment columns in at ``early``: the filter's product over them is taken then."""
        return min(self.half - self.shift + self.early, self.length)

    @cached_property
    def filter_head(self) -> np.ndarray | None:
        return None if self.filter_matrix is None else self.filter_matrix[: self.split]

    @cached_property
    def filter_tail(self) -> np.ndarray | None:
        return None if self.filter_matrix is None else self.filter_matrix[self.split :]

    @cached_property
    def line(self) -> LineGeometry:
        return LineGeometry.of(self.valid, self.stride)

    # The window's points as columns of the filtered block read as one row (three axes end to
    # end): the offsets in counts (divided by the passage's rate) and where each axis's row starts.
    @cached_property
    def filtered_width(self) -> int:
        return self.length if self.filter_matrix is None else int(self.filter_matrix.shape[1])

    @cached_property
    def window_offsets(self) -> np.ndarray:
        return np.tile(self.offsets_counts, 3)

    @cached_property
    def window_rows(self) -> np.ndarray:
        return np.repeat(np.arange(3.0) * self.filtered_width, self.offsets_counts.size)

    @cached_property
    def filtered_columns(self) -> np.ndarray:
        return np.arange(3 * self.filtered_width, dtype=np.float64)

    @cached_property
    def offset_first(self) -> float:
        return float(self.offsets_counts[0])

    @cached_property
    def offset_last(self) -> float:
        return float(self.offsets_counts[-1])


def plan_for(rate: float, config: StreamConfig) -> OnlinePlan:
    """The plan for a wheel turning at ``rate`` counts per sample (tolerating 3 % slower, like batch)."""
    p = config.features
    fs, cut, order = float(config.sample_rate_hz), float(p.cutoff_hz), int(p.filter_order)
    samples_per_deg = config.counts_per_rev / 360.0 / (SPEED_MARGIN * rate)
    reach = kernel_reach(fs, cut, order, float(p.flag_reach))
    search = math.ceil(p.search_deg * samples_per_deg)
    valid = math.ceil(max(p.search_deg, p.half_window_deg + p.recentre_deg) * samples_per_deg) + 2
    reach_window = math.ceil((p.half_window_deg + p.recentre_deg) * samples_per_deg)
    stride = max(1, (2 * valid + 1) // 64)
    offsets = p.offsets_deg() * (config.counts_per_rev / 360.0)
    if config.filter == "causal":
        tail = causal_reach(fs, cut, order, float(p.flag_reach))
        length = 2 * valid + 1 + tail
        delay = round(causal_delay(fs, cut, order))
        return OnlinePlan(
            rate, length, valid + tail, 0, search, valid, tail, reach_window, stride, samples_per_deg,
            offsets, delay,
        )  # fmt: skip
    margin = kernel_reach(fs, cut, order, float(p.filter_tolerance))
    length = segment_length(2 * (valid + margin) + 1)
    matrix = segment_filter_matrix(fs, cut, order, length, margin)
    return OnlinePlan(
        rate, length, length // 2, margin, search, valid, reach, reach_window, stride, samples_per_deg,
        offsets, shift=0, filter_matrix=matrix, first_col=margin,
    )  # fmt: skip


@lru_cache(maxsize=16)
def segment_filter_matrix(fs: float, cutoff: float, order: int, length: int, margin: int) -> np.ndarray:
    """The batch pipeline's segment filter as a matrix: ``segment @ M`` = its trusted columns.

    ``lowpass_segments`` multiplies a segment's spectrum by |H|²: a circular convolution, i.e. a
    linear map. Its matrix's rows are the filtered unit impulses, computed by ``lowpass_segments``
    itself. Why a product instead of the FFT: for one segment of three axes (a few hundred samples)
    the FFT's Python dispatch costs more than the arithmetic, while one (3 × L) @ (L × L − 2·margin)
    product is a single BLAS call; only the columns inside the margin are ever read, so only those
    are computed. The result equals the FFT's to float32 rounding (tested: < 1e-3 g).
    """
    impulses = np.eye(length, dtype=np.float32)
    rows = lowpass_segments(impulses, fs, cutoff, order)  # row k: the filter's response to sample k
    return np.ascontiguousarray(rows[:, margin : length - margin + 1], dtype=np.float32)


def _causal_impulse(fs: float, cutoff: float, order: int) -> np.ndarray:
    sos = lowpass_sos(fs, cutoff, order)
    impulse = np.zeros(max(64, int(40.0 * fs / cutoff)))
    impulse[0] = 1.0
    return sosfilt(sos, impulse)


def causal_delay(fs: float, cutoff: float, order: int) -> float:
    """The causal filter's delay at low frequencies (its impulse response's centroid), in samples.

    The patch's peaks come out of the causal filter this much later; the segment follows them so
    that the search range and the window stay centred on the (delayed) patch.
    """
    h = _causal_impulse(fs, cutoff, order)
    return float(np.sum(np.arange(h.size) * h) / np.sum(h))


def causal_reach(fs: float, cutoff: float, order: int, tolerance: float) -> int:
    """Samples after which the causal filter's impulse response keeps under ``tolerance`` of its energy."""
    h = _causal_impulse(fs, cutoff, order)
    tail = np.sqrt(np.cumsum((h**2)[::-1])[::-1])
    return int(np.argmax(tail <= tolerance * tail[0]))


class CausalLowpass:
    """The same Butterworth, forwards only, its state carried from chunk to chunk.

    The recurrence runs sample after sample whatever the chunking, so the filtered stream is the
    same bit for bit. NaN is read as 0 (it would poison the filter's state for ever); the samples
    it spoils are flagged like the batch pipeline's. The state starts at the steady state of the
    first sample, so the stream's start does not ring.
    """

    def __init__(self, config: StreamConfig):
        p = config.features
        self.sos = lowpass_sos(float(config.sample_rate_hz), float(p.cutoff_hz), int(p.filter_order))
        self.state: np.ndarray | None = None

    def __call__(self, axes: np.ndarray) -> np.ndarray:
        """(3, n) float32 in, (3, n) float32 out."""
        clean = np.nan_to_num(axes.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        if self.state is None:
            zi = sosfilt_zi(self.sos)  # (sections, 2)
            self.state = zi[:, None, :] * clean[None, :, 0, None]
        out, self.state = sosfilt(self.sos, clean, axis=-1, zi=self.state)
        return out.astype(np.float32)


class RollingMedian:
    """The median of the last ``size`` values: the stream's stand-in for a run-wide median.

    Kept sorted as values come and go (``bisect``), so the median — with or without the value
    being judged — is read off in O(1) instead of sorting per passage.
    """

    def __init__(self, size: int):
        self.values: deque[float] = deque()
        self.size = size
        self._sorted: list[float] = []

    def median(self, current: float | None = None) -> float | None:
        ordered = self._sorted
        if current is None or not math.isfinite(current):
            n = len(ordered)
            if n == 0:
                return None
            return ordered[n // 2] if n % 2 else 0.5 * (ordered[n // 2 - 1] + ordered[n // 2])
        pos = bisect.bisect_left(ordered, current)
        n = len(ordered) + 1

        def at(i: int) -> float:  # the i-th smallest of ordered + [current]
            return ordered[i] if i < pos else (current if i == pos else ordered[i - 1])

        return at(n // 2) if n % 2 else 0.5 * (at(n // 2 - 1) + at(n // 2))

    def add(self, value: float) -> None:
        if not math.isfinite(value):
            return
        value = float(value)
        self.values.append(value)
        bisect.insort(self._sorted, value)
        if len(self.values) > self.size:
            old = self.values.popleft()
            del self._sorted[bisect.bisect_left(self._sorted, old)]


class RollingWitnesses:
    """The last passages' verdicts: the stream's stand-in for the batch pipeline's run-wide shares.

    The batch pipeline doubts a whole run whose patch was found in fewer than half of its
    revolutions, or whose witnesses disagree on more than ``max_disagree_share`` of the found
    ones (``features.extract``); the stream judges the same shares over its last passages, the
    current one included, once at least ``MIN_JUDGED`` of them were found. Counts are kept as the
    verdicts come and go: a judgement costs a few comparisons, not a pass over the window.
    """

    MIN_JUDGED = 5

    def __init__(self, size: int):
        self.size = size
        self.verdicts: deque[tuple[bool, bool]] = deque()
        self.found = 0
        self.disagreeing = 0  # found and disagreeing

    def doubtful(self, found: bool, disagree: bool, max_share: float) -> bool:
        n_found = self.found + found
        if n_found < self.MIN_JUDGED:
            return False
        n_disagree = self.disagreeing + (found and disagree)
        return n_found < 0.5 * (len(self.verdicts) + 1) or n_disagree > max_share * n_found

    def add(self, found: bool, disagree: bool) -> None:
        self.verdicts.append((found, disagree))
        self.found += found
        self.disagreeing += found and disagree
        if len(self.verdicts) > self.size:
            old_found, old_disagree = self.verdicts.popleft()
            self.found -= old_found
            self.disagreeing -= old_found and old_disagree


@dataclass
class RunningTypicals:
    """The rolling yardsticks: extreme heights at B and D, C's offset from the phase, speed, and
    the witnesses' recent verdicts."""

    height_b: RollingMedian
    height_d: RollingMedian
    offset_deg: RollingMedian
    rate: RollingMedian
    witnesses: RollingWitnesses

    @classmethod
    def empty(cls, size: int, speed_neighbours: int) -> RunningTypicals:
        """``speed_neighbours`` (params.yaml's, 5) passages judge a speed jump, as in the batch pipeline."""
        return cls(
            RollingMedian(size), RollingMedian(size), RollingMedian(size), RollingMedian(speed_neighbours),
            RollingWitnesses(size),
        )  # fmt: skip


@dataclass
class Passage:
    """One passage: what ``features.extract.Patches`` holds for a row, plus the windows."""

    centre: int  # coarse centre (absolute sample where the counts cross the patch phase)
    revolution: int
    at_edge: bool
    irregular: int  # revolutions.* bits
    problem: int  # patch.* bits (0 = found)
    doubt: int  # patch.PATCH_DOUBTS bits (0 = trusted)
    witness_gap_deg: float  # the B–D midpoint minus the radial dip's midpoint
    sample_bits: int  # lake.schemas.Q_* bits over the window and the filter's reach
    b_sample: float
    c_sample: float
    d_sample: float
    a_sample: float
    e_sample: float
    b_deg: float
    c_deg: float
    d_deg: float
    b_value: float
    d_value: float
    rate: float  # counts per sample of the encoder line at the passage
    omega_rad_s: float
    windows: np.ndarray  # (3, n_points) float32, NaN where the patch was not found
    height_b: float = math.nan
    height_d: float = math.nan
    offset_deg: float = math.nan
    disagree: bool = False

    @property
    def found(self) -> bool:
        return self.problem == 0


def _segment_quality(raw: np.ndarray, range_g: float) -> np.ndarray | None:
    """``sample_quality`` of a (3, length) segment, or None when no bit can be set (the usual case).

    Every bit needs something a few reductions see: a NaN (the maxima are NaN), a sample near the
    rail, all axes beyond the spike level (a long spike), an exact zero on ax (a dropout zeroes all
    axes), or a step of more than the spike jump between neighbours (a one-sample spike leaves both
    its neighbours by that much; at 90 km/h the radial swing across the patch exceeds the jump, but
    no sample-to-sample step does).
    """
    tops = np.abs(raw).max(axis=-1).tolist()  # NaN when the segment holds one
    rail = range_g * (1.0 - 0.001)
    if (
        all(t < rail for t in tops)  # False for NaN
        and min(tops) < SPIKE_LEVEL * range_g
        and bool(raw[0].all())
        and float(np.abs(np.diff(raw, axis=-1)).max()) <= SPIKE_JUMP * range_g
    ):
        return None
    quality = sample_quality(raw[0], raw[1], raw[2], range_g)
    return quality if quality.any() else None


@dataclass(frozen=True, eq=False)
class PassageStart:
    """What a passage needs from the samples before the last few of its segment: measured early.

    Why two steps: the look-ahead of a passage (the filter's margin after the window) is 100 samples
    at 10 kHz during which the estimator only waits. The encoder line and the segment filter's
    product over the columns already in need nothing later, so they run a few samples before the
    segment is complete (``OnlinePlan.early``); the sample that completes the segment only adds
    the last columns' product and measures. Both steps happen at definite samples, so the
    chunking still does not matter.
    """

    centre: int
    offset: float  # counts of the encoder line at the centre
    rate: float  # its counts per sample
    glitch: bool
    partial: np.ndarray | None  # (3, trusted columns): the filter's product over the early columns


def begin_passage(
    buf: SampleBuffer,
    centre: int,
    plan: OnlinePlan,
    config: StreamConfig,
    stream_end: int | None = None,
    suspects: SuspectSamples | None = None,
) -> PassageStart:
    """The encoder line at ``centre`` and the filter's product over the segment's early columns."""
    end = buf.end if stream_end is None else stream_end
    # The encoder line around the passage (shifted inside the stream at its ends, as batch does).
    lo = max(0, centre - plan.valid)
    hi = min(end, centre + plan.valid + 1)
    encoder = buf.view("encoder", lo, hi)
    tolerance = config.features.index_tolerance_counts + 2.0 * plan.rate
    offset, rate, glitch = line_at(encoder, centre - lo, plan.line, tolerance)
    partial = None
    if plan.filter_head is not None:
        start = centre + plan.shift - plan.half
        raw = buf.gather(AXES_BLOCK, start, plan.split)
        partial = _finite(raw, start, suspects) @ plan.filter_head
    return PassageStart(centre, offset, rate, glitch, partial)


def _finite(raw: np.ndarray, start: int, suspects: SuspectSamples | None) -> np.ndarray:
    """``raw`` with NaN and inf read as 0 (one would spread over the whole filtered segment).

    Only a stretch holding a marked sample can hold one, so the usual stretch is not examined.
    """
    if suspects is not None and not suspects.any_between(start, start + raw.shape[1]):
        return raw
    if np.isfinite(raw).all():
        return raw
    return np.nan_to_num(raw, nan=0.0, posinf=0.0, neginf=0.0)


def measure_passage(
    buf: SampleBuffer,
    centre: int,
    target: float,
    phase: PatchPhase,
    plan: OnlinePlan,
    config: StreamConfig,
    tracker: IndexTracker,
    typicals: RunningTypicals,
    stream_end: int | None = None,
    suspects: SuspectSamples | None = None,
    begun: PassageStart | None = None,
    sensor: SensorCalibration | None = None,
) -> Passage:
    """Measure the passage whose counts cross ``target`` at absolute sample ``centre``.

    ``begun``: the passage's ``begin_passage`` (run at ``plan.early``); None runs it here.

    ``sensor``: the installation's calibration: the low-passed segment is turned into the liner's
    frame before the patch is looked for (the buffer keeps what the sensor read, so the quality
    bits are those of the raw samples, as in batch).

    ``suspects``: the samples the arrival screen marked; a segment without one has no quality bit
    and skips ``sample_quality`` (None: always examine the segment).

    ``stream_end``: the number of samples the stream holds when it has ended (the segment may then
    reach past it, as at the end of a recording); None while it goes on (the segment is complete).
    """
    if begun is None or begun.centre != centre:
        begun = begin_passage(buf, centre, plan, config, stream_end, suspects)
    p: FeatureParams = config.features
    fs, cpr = float(config.sample_rate_hz), int(config.counts_per_rev)
    length, half = plan.length, plan.half
    start = centre + plan.shift - half
    end = buf.end if stream_end is None else stream_end
    at_edge = start < 0 or start + length > end
    offset, rate, glitch = begun.offset, begun.rate, begun.glitch  # offset: counts at the centre
    samples_per_deg = cpr / 360.0 / rate if rate > 0 else math.nan

    quality = None
    if suspects is None or suspects.any_between(start, start + length):
        quality = _segment_quality(buf.gather(AXES_BLOCK, start, length), config.range_g)
    if plan.filter_head is None:  # causal: the axes were filtered on arrival
        filtered = buf.gather(FILTERED_BLOCK, start, length)
    else:  # zero-phase: the segment filter, on the columns inside its margin only
        tail = buf.gather(AXES_BLOCK, start + plan.split, length - plan.split)
        filtered = _finite(tail, start + plan.split, suspects) @ plan.filter_tail
        filtered += begun.partial
    if sensor is not None:
        filtered = sensor.correct_block(filtered)
    first = plan.first_col  # segment column of filtered[:, 0]

    ext = find_patch(  # around the (delayed) centre: the batch pipeline's function, on one row
        filtered[0:1], filtered[2:3], half - first, plan.search, (0, filtered.shape[1] - 1), phase,
        np.array([samples_per_deg]), np.array([rate]), p,
    )  # fmt: skip
    problem = int(ext.problem[0])
    _, _, b_col, d_col, vb, vd, height_b, height_d, gap_deg, c_col = ext.table[0].tolist()
    typical_b = typicals.height_b.median(height_b)
    typical_d = typicals.height_d.median(height_d)
    # no yardstick yet (None): only a height ≤ 0 is weak, which the kernel has already flagged
    if weak_rows(height_b, height_d, typical_b or 0.0, typical_d or 0.0, p):
        problem |= WEAK
    b_sample, d_sample, c_sample = start + first + b_col, start + first + d_col, start + first + c_col
    offset_deg = (c_sample - centre) / samples_per_deg
    clean_offset = offset_deg if problem == 0 else math.nan  # what the typical offset is made of
    typical_offset = typicals.offset_deg.median(clean_offset)
    if not abs(offset_deg - (typical_offset or 0.0)) <= p.recentre_deg:
        problem |= OFF_CENTRE

    theta_b = offset + rate * (b_sample - centre)
    theta_d = offset + rate * (d_sample - centre)
    theta_c = offset + rate * (c_sample - centre) if problem == 0 else target
    revolution, start_counts, irregular = tracker.locate(theta_c)
    to_deg = 360.0 / cpr
    # the window's points as fractional columns of the filtered block, the three axes end to end
    if rate > 0:
        base = centre - start - first + (theta_c - offset) / rate
        a_col, e_col = plan.offset_first / rate + base + first, plan.offset_last / rate + base + first
    else:
        base, a_col, e_col = math.nan, math.nan, math.nan
    last_col = length - 1 - plan.margin - (1 if plan.margin == 0 else 0)
    if not (a_col >= plan.margin and e_col <= last_col):
        problem |= OFF_CENTRE
    if problem == 0:  # linear interpolation of all three axes in one call
        points = plan.window_offsets / rate  # the three axes' points, end to end
        points += base
        points += plan.window_rows
        windows = np.interp(points, plan.filtered_columns, filtered.reshape(-1))
        windows = windows.astype(np.float32).reshape(3, -1)
    else:
        windows = np.full((3, plan.offsets_counts.size), np.nan, dtype=np.float32)
    sample_bits = 0
    if quality is not None:
        c0 = a_col if math.isfinite(a_col) else 0.0
        c1 = e_col if math.isfinite(e_col) else length - 1.0
        span = quality[max(0, math.floor(c0) - plan.reach) : max(0, math.ceil(c1) + plan.reach + 1)]
        sample_bits = int(np.bitwise_or.reduce(span)) if span.size else 0
    if glitch:
        irregular |= ENCODER_GLITCH
    found = problem == 0
    disagree = found and bool(ext.disagree[0])
    doubt = DISAGREE if disagree else 0
    if found and (phase.doubt or typicals.witnesses.doubtful(found, disagree, p.max_disagree_share)):
        doubt |= RUN_DOUBTFUL
    nan = 1.0 if found else math.nan
    return Passage(
        centre=centre,
        revolution=revolution,
        at_edge=at_edge,
        irregular=irregular,
        problem=problem,
        doubt=doubt,
        witness_gap_deg=gap_deg * nan,
        sample_bits=sample_bits,
        b_sample=b_sample * nan,
        c_sample=c_sample * nan,
        d_sample=d_sample * nan,
        a_sample=(start + a_col) * nan,
        e_sample=(start + e_col) * nan,
        b_deg=(theta_b - start_counts) * to_deg * nan,
        c_deg=(theta_c - start_counts) * to_deg * nan,
        d_deg=(theta_d - start_counts) * to_deg * nan,
        b_value=vb * nan,
        d_value=vd * nan,
        rate=rate,
        omega_rad_s=rate * fs * 2.0 * math.pi / cpr,
        windows=windows,
        height_b=height_b,
        height_d=height_d,
        offset_deg=clean_offset,
        disagree=disagree,
    )


__all__ = [
    "AXES",
    "CausalLowpass",
    "OnlinePlan",
    "Passage",
    "PassageStart",
    "RollingMedian",
    "RollingWitnesses",
    "RunningTypicals",
    "begin_passage",
    "causal_reach",
    "measure_passage",
    "plan_for",
]
