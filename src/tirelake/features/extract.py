"""The hot path: from one run's raw arrays to one resampled window per contact-patch passage.

Nothing here loops over revolutions in Python. The shape of the computation:

1. revolutions from the index and counts (``revolutions.build_revolution_grid``);
2. the run's patch phase from synchronous averages of ax and az (``patch.patch_phase``); from
   it, the sensor's self-calibration on the out-of-patch samples (``calibration``): the three
   axes are turned into the liner's frame, and the phase is measured again on them; hence the
   sample of every passage of the patch centre (one ``searchsorted`` over the counts);
3. one fixed-length segment per passage, long enough for the B/D search and the window plus the
   low-pass's margin on both sides, gathered for each axis into a (passages, length) array —
   only about a third of the recording at 30 km/h is ever filtered;
4. the 400 Hz zero-phase low-pass of each axis's segments as one batch of FFTs
   (``filters.lowpass_segments``; equal to the whole-signal ``sosfiltfilt`` inside the margin);
5. the patch's two witnesses on each row (``patch.find_patch``): the radial dip's steepest edges,
   B and D as the circumferential extremes near them; C the mean of the two centres, and a
   revolution (or a whole run) whose witnesses disagree is doubtful;
6. a line through the encoder counts around each passage (``encoder.fit_lines``) turns C into an
   angle and the window's angles (C ± 17.5° every 0.5°) into fractional samples; the three axes
   are read there by linear interpolation, all windows at once.

The loops numpy cannot do without a dozen passes per row (line fits, the witnesses, the windows'
interpolation, the synchronous average) are compiled with numba (``features.kernels``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from tirelake.errors import TirelakeError
from tirelake.features.calibration import SensorCalibration, estimate_calibration
from tirelake.features.encoder import fit_lines
from tirelake.features.filters import kernel_reach, lowpass_segments, segment_length
from tirelake.features.inputs import RunSignals
from tirelake.features.kernels import read_windows
from tirelake.features.medians import nan_median, upper_median
from tirelake.features.params import FeatureParams
from tirelake.features.patch import (
    DISAGREE,
    NO_PHASE,
    OFF_CENTRE,
    RUN_DOUBTFUL,
    WEAK,
    PatchPhase,
    find_patch,
    passage_counts,
    patch_phase,
    problem_names,
    weak_rows,
)
from tirelake.features.quality import sample_quality
from tirelake.features.revolutions import ENCODER_GLITCH, RevolutionGrid, build_revolution_grid
from tirelake.features.views import stretches
from tirelake.lake.schemas import Q_NAN


class FeatureError(TirelakeError):
    """A run whose revolutions cannot be computed at all (e.g. the encoder never turns)."""


@dataclass(frozen=True)
class SegmentPlan:
    """The fixed geometry of one run's segments (all in samples)."""

    length: int  # N, FFT-friendly
    half: int  # column of the passage's coarse centre
    margin: int  # columns at both ends where the filter is not trusted
    search: int  # B and D are looked for within half ± search
    valid: int  # half-width around the coarse centre that the window may use
    reach: int  # a bad sample this close to the window still counts
    samples_per_deg: float  # at the run's slowest revolution


@dataclass
class Patches:
    """One row per passage of the patch centre, in time order; NaN where the patch was not found."""

    revolution: np.ndarray  # int64, −1 … K − 1
    complete: np.ndarray  # bool: bounded by two index boundaries and inside the recording
    at_edge: np.ndarray  # bool: the segment reaches past the recording (filtered with clipped edges)
    irregular: np.ndarray  # uint8 bits of revolutions.*
    problem: np.ndarray  # uint8 bits of patch.*: 0 = found
    doubt: np.ndarray  # uint8 bits of patch.PATCH_DOUBTS: found, but not to be trusted
    witness_gap_deg: np.ndarray  # the B–D midpoint minus the radial dip's midpoint (degrees)
    sample_bits: np.ndarray  # uint8 bits of lake.schemas.Q_* over the window and the filter's reach
    b_sample: np.ndarray  # float64, fractional DAQ samples
    c_sample: np.ndarray
    d_sample: np.ndarray
    a_sample: np.ndarray  # first and last window point (A and E)
    e_sample: np.ndarray
    b_deg: np.ndarray  # encoder angles after the revolution's index
    c_deg: np.ndarray
    d_deg: np.ndarray
    b_value: np.ndarray  # low-passed circumferential acceleration at B and D (g)
    d_value: np.ndarray
    omega_rad_s: np.ndarray
    windows: np.ndarray  # (3, passages, n_points) float32: ax, ay, az
    grid: RevolutionGrid | None = None
    phase: PatchPhase | None = None
    plan: SegmentPlan | None = None
    run_problem: str = ""  # why the run's patch as a whole is not trusted (empty: it is)
    calibration: SensorCalibration | None = None  # the sensor's installation (None: no phase to measure it)
    corrected: bool = False  # the windows are read from the calibrated axes

    @property
    def size(self) -> int:
        return int(self.revolution.shape[0])

    @property
    def found(self) -> np.ndarray:
        return self.problem == 0


def _empty(
    n_points: int,
    grid: RevolutionGrid | None,
    phase: PatchPhase | None,
    calibration: SensorCalibration | None = None,
    corrected: bool = False,
) -> Patches:
    f = np.zeros(0)
    return Patches(
        np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0, bool),
        np.zeros(0, np.uint8), np.zeros(0, np.uint8), np.zeros(0, np.uint8), f,
        np.zeros(0, np.uint8), f, f, f, f, f, f, f, f, f, f, f, np.zeros((3, 0, n_points), np.float32),
        grid, phase, None, _phase_problem(phase), calibration, corrected,
    )  # fmt: skip


def _phase_problem(phase: PatchPhase | None) -> str:
    """The run-level sentence of a phase that was not found or is doubtful (empty: trusted)."""
    if phase is None:
        return ""
    if not phase.found:
        return f"no contact patch could be located in this run: {phase.reason}"
    return phase.doubt


def _run_problem(
    phase: PatchPhase,
    complete: np.ndarray,
    problem: np.ndarray,
    disagree: np.ndarray,
    gap_deg: np.ndarray,
    params: FeatureParams,
) -> str:
    """Why the run's patch as a whole cannot be trusted, in a sentence (empty: it can).

    A run is doubtful when its phase is (``PatchPhase.doubt``), when more than
    ``max_disagree_share`` of its found revolutions have witnesses that disagree, or when the
    patch was found in fewer than half of its complete revolutions: a detector that fails that
    often on a run is not to be believed on the rest of it.
    """
    if (sentence := _phase_problem(phase)) or not complete.any():
        return sentence
    found = complete & (problem == 0)
    n, k = int(np.count_nonzero(complete)), int(np.count_nonzero(found))
    if k < 0.5 * n:
        bits, counts = np.unique(problem[complete & (problem != 0)], return_counts=True)
        worst = ", ".join(problem_names(int(bits[np.argmax(counts)])))
        return f"the contact patch was found in only {k} of {n} revolutions (most often: {worst})"
    off = found & disagree
    if np.count_nonzero(off) > params.max_disagree_share * k:
        return (
            f"in {np.count_nonzero(off)} of {k} revolutions the patch centre from the x-axis peaks "
            f"(B-D midpoint) and from the radial dip disagree by more than {params.agree_deg:g}° "
            f"(median {nan_median(gap_deg[found]):+.1f}°): the patch position is not trustworthy"
        )
    return ""


def plan_segments(signals: RunSignals, grid: RevolutionGrid, params: FeatureParams) -> SegmentPlan:
    """Segment geometry from the run's slowest revolution, the window and the filter's margin."""
    rates = grid.rates()
    rates = rates[np.isfinite(rates) & (rates > 0)]
    # the 2nd-percentile revolution: one odd revolution must not stretch every segment
    slowest = (
        min(float(np.partition(rates, rates.size // 50)[rates.size // 50]), grid.rate)
        if rates.size
        else grid.rate
    )
    samples_per_deg = signals.counts_per_rev / 360.0 / (0.97 * slowest)
    fs, cut, order = signals.sample_rate_hz, params.cutoff_hz, params.filter_order
    margin = kernel_reach(float(fs), float(cut), int(order), float(params.filter_tolerance))
    reach = kernel_reach(float(fs), float(cut), int(order), float(params.flag_reach))
    search = math.ceil(params.search_deg * samples_per_deg)
    valid = (
        math.ceil(max(params.search_deg, params.half_window_deg + params.recentre_deg) * samples_per_deg) + 2
    )
    length = segment_length(2 * (valid + margin) + 1)
    return SegmentPlan(length, length // 2, margin, search, valid, reach, samples_per_deg)


def _gather(
    x: np.ndarray, starts: np.ndarray, length: int, edge: np.ndarray, outside: float | None = None
) -> np.ndarray:
    """Rows ``x[start : start + length]``. The ``edge`` rows reach past the recording: there they
    repeat its first or last value, or hold ``outside`` when given.

    One row copy each from a strided view, straight into the new array: assigning into a
    preallocated one would copy every row twice.
    """
    n = x.shape[0]
    if n < length:  # a recording shorter than one segment: every row reaches past it
        out, edge = np.empty((starts.shape[0], length), dtype=x.dtype), np.arange(starts.shape[0])
    else:
        out = stretches(x, length)[np.minimum(np.maximum(starts, 0), n - length)]
    if edge.size:
        cols = starts[edge, None] + np.arange(length)[None, :]
        values = x[np.clip(cols, 0, n - 1)]
        if outside is not None:
            values[(cols < 0) | (cols >= n)] = outside
        out[edge] = values
    return out


@dataclass(frozen=True)
class _BadSamples:
    """The samples of a run with quality bits set that fall inside some segment (usually a handful)."""

    row: np.ndarray  # the segment (passage) each lies in
    col: np.ndarray  # its column in that segment
    bits: np.ndarray  # its quality bits

    @classmethod
    def from_segments(cls, segments_quality: np.ndarray) -> _BadSamples:
        """From the quality bits gathered like the segments (rows × columns, uint8)."""
        where = np.flatnonzero(segments_quality.view(np.bool_))  # a bool view: ten times faster
        row, col = np.divmod(where, segments_quality.shape[1])
        return cls(row, col, segments_quality.reshape(-1)[where])

    def span_bits(self, rows: int, first: np.ndarray, last: np.ndarray) -> np.ndarray:
        """OR of the bits of the bad samples within ``first … last`` (columns) of each row."""
        out = np.zeros(rows, dtype=np.uint8)
        near = (self.col >= first[self.row]) & (self.col <= last[self.row])
        np.bitwise_or.at(out, self.row[near], self.bits[near])
        return out


def _revolutions_and_phase(
    signals: RunSignals, params: FeatureParams
) -> tuple[np.ndarray, RevolutionGrid, PatchPhase]:
    """The encoder counting up, the revolution grid and the run's patch phase (on the axes as read)."""
    n = signals.n_samples
    cpr = int(signals.counts_per_rev)
    if n < 16 or signals.encoder.shape[0] != n:
        raise FeatureError(f"the recording holds {n} samples and {signals.encoder.shape[0]} encoder counts")
    encoder = np.asarray(signals.encoder)
    if int(encoder[-1]) < int(encoder[0]):  # the encoder counts down on this rig: count the other way
        encoder = -encoder.astype(np.int64)
    turned = (int(encoder[-1]) - int(encoder[0])) / cpr
    if turned < 2:
        raise FeatureError(f"the encoder turns {turned:.1f} revolutions: no whole revolution to featurize")
    grid = build_revolution_grid(encoder, signals.index, cpr, params)
    phase = patch_phase(
        signals.ax, signals.az, encoder, cpr, grid.rate, signals.range_g, params, signals.quality,
        signals.sample_rate_hz, signals.liner_radius_m,
    )  # fmt: skip
    return encoder, grid, phase


def calibrate_run(signals: RunSignals, params: FeatureParams | None = None) -> SensorCalibration | None:
    """The run's sensor calibration alone, as ``locate_patches`` makes it (None: no patch phase).

    Raises ``FeatureError`` as ``locate_patches`` does for a recording without whole revolutions.
    """
    params = params or FeatureParams()
    encoder, grid, phase = _revolutions_and_phase(signals, params)
    return self_calibrate(signals, encoder, grid, phase, params)[0]


def locate_patches(
    signals: RunSignals, params: FeatureParams | None = None, workers: int | None = None
) -> Patches:
    """Every contact-patch passage of a run: B, C, D, the three resampled windows, and why not.

    ``workers`` is handed to the FFT (scipy.fft): None uses one thread.
    """
    params = params or FeatureParams()
    n = signals.n_samples
    cpr = int(signals.counts_per_rev)
    n_points = params.n_points
    encoder, grid, phase = _revolutions_and_phase(signals, params)
    calibration, signals = self_calibrate(signals, encoder, grid, phase, params)
    corrected = calibration is not None and params.self_calibrate and calibration.trusted
    if corrected:  # the patch again, on the axes in the liner's frame
        phase = patch_phase(
            signals.ax, signals.az, encoder, cpr, grid.rate, signals.range_g, params, signals.quality,
            signals.sample_rate_hz, signals.liner_radius_m,
        )  # fmt: skip
    plan = plan_segments(signals, grid, params)
    targets = passage_counts(phase, float(encoder[0]), float(encoder[-1]), cpr)
    # whole counts: searchsorted would otherwise convert the whole encoder channel to float
    centres = np.searchsorted(encoder, np.ceil(targets).astype(encoder.dtype)).astype(np.int64)
    reach_window = math.ceil((params.half_window_deg + params.recentre_deg) * plan.samples_per_deg)
    keep = (centres - reach_window >= 0) & (centres + reach_window <= n - 1)
    centres, targets = centres[keep], targets[keep]
    p = centres.size
    if p == 0:
        return _empty(n_points, grid, phase, calibration, corrected)
    length = plan.length
    starts = centres - plan.half
    at_edge = (starts < 0) | (starts + length > n)
    # Encoder lines around each passage: the angle of C and of every window point.
    stride = max(1, (2 * plan.valid + 1) // 64)
    lines = fit_lines(encoder, centres, plan.valid, stride, params.index_tolerance_counts + 2.0 * grid.rate)
    rate = np.where(lines.rate > 0, lines.rate, np.nan)
    samples_per_deg = cpr / 360.0 / rate

    filtered = None
    if phase.found:
        edge = np.flatnonzero(at_edge)
        raw = [
            _gather(np.asarray(x, dtype=np.float32), starts, length, edge)
            for x in (signals.ax, signals.ay, signals.az)
        ]
        if signals.quality is not None:  # the ingest's bits; nothing outside the recording is bad
            quality = np.asarray(signals.quality, dtype=np.uint8)
            bad = _BadSamples.from_segments(_gather(quality, starts, length, edge, outside=0))
        else:
            bad = _BadSamples.from_segments(sample_quality(raw[0], raw[1], raw[2], signals.range_g))
        nan_rows = np.unique(bad.row[(bad.bits & Q_NAN) != 0])
        if nan_rows.size:  # one NaN would spread over its whole segment through the FFT
            for segments in raw:
                segments[nan_rows] = np.nan_to_num(segments[nan_rows], nan=0.0)
        filtered = [
            lowpass_segments(segments, signals.sample_rate_hz, params.cutoff_hz, params.filter_order, workers)
            for segments in raw
        ]
        trusted = (plan.margin, length - 1 - plan.margin)
        ext = find_patch(
            filtered[0], filtered[2], plan.half, plan.search, trusted, phase, samples_per_deg, rate, params
        )
        problem = ext.problem
        clean = problem == 0
        typical_b, typical_d = upper_median(ext.height_b[clean]), upper_median(ext.height_d[clean])
        problem[clean & weak_rows(ext.height_b, ext.height_d, typical_b, typical_d, params)] |= WEAK
        b_sample, d_sample = starts + ext.b_col, starts + ext.d_col
        b_value, d_value = ext.b_value, ext.d_value
        gap_deg, disagree, c_col = ext.gap_deg, ext.disagree, ext.c_col
    else:
        problem = np.full(p, NO_PHASE, dtype=np.uint8)
        b_sample, d_sample = np.full(p, np.nan), np.full(p, np.nan)
        b_value, d_value = np.full(p, np.nan), np.full(p, np.nan)
        gap_deg, disagree, c_col = np.full(p, np.nan), np.zeros(p, dtype=bool), np.full(p, np.nan)
        bad = _BadSamples(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.uint8))
    c_sample = starts + c_col  # the mean of the two witnesses' centres (``patch.Extremes.c_col``)
    # C against the run's own median offset from the coarse phase (the synchronous average may
    # sit a degree or two off when the run mixes loads); NaN is off too
    offset_deg = (c_sample - centres) / samples_per_deg
    usable = offset_deg[problem == 0]
    typical = nan_median(usable) if usable.size else 0.0
    off = ~(np.abs(offset_deg - typical) <= params.recentre_deg)
    problem[off] |= OFF_CENTRE

    theta_b = lines.offset + lines.rate * (b_sample - centres)
    theta_d = lines.offset + lines.rate * (d_sample - centres)
    theta_c = np.where(problem == 0, lines.offset + lines.rate * (c_sample - centres), targets)
    revolution = grid.revolution_of(theta_c)
    if revolution.size > 1 and (revolution[1:] <= revolution[:-1]).any():
        # C sits on the index and wobbles across it: number the passages by their nominal counts.
        revolution = grid.revolution_of(targets)
    start_counts = grid.start_counts(revolution)
    to_deg = 360.0 / cpr

    offsets = params.offsets_deg() / to_deg  # counts from C
    positions = centres[:, None] + (theta_c - lines.offset)[:, None] / rate[:, None] + offsets / rate[:, None]
    cols = positions - starts[:, None]
    within = (cols[:, 0] >= plan.margin) & (cols[:, -1] <= length - 1 - plan.margin)
    problem[~within] |= OFF_CENTRE
    found = problem == 0
    windows = np.full((3, p, n_points), np.nan, dtype=np.float32)
    if filtered is not None and found.any():
        read_windows(filtered[0], filtered[1], filtered[2], cols, np.flatnonzero(found), windows)

    if bad.row.size:
        first = np.floor(np.nan_to_num(cols[:, 0], nan=0.0)).astype(np.int64) - plan.reach
        last = np.ceil(np.nan_to_num(cols[:, -1], nan=length - 1.0)).astype(np.int64) + plan.reach
        sample_bits = bad.span_bits(p, first, last)
    else:
        sample_bits = np.zeros(p, dtype=np.uint8)

    irregular = grid.irregular_bits(revolution)
    irregular[lines.glitch] |= ENCODER_GLITCH
    whole = grid.complete(revolution)
    doubt = np.where(found & disagree, DISAGREE, 0).astype(np.uint8)
    run_problem = _run_problem(phase, whole & ~at_edge, problem, disagree, gap_deg, params)
    if not run_problem and params.self_calibrate and calibration is not None and not calibration.trusted:
        run_problem = f"the sensor's self-calibration failed (axes left uncorrected): {calibration.problem}"
    if run_problem:
        doubt[found] |= RUN_DOUBTFUL
    omega = lines.rate * (signals.sample_rate_hz * 2.0 * math.pi / cpr)
    if whole.any():
        omega[whole] = grid.rates()[revolution[whole]] * (signals.sample_rate_hz * 2.0 * math.pi / cpr)
    nan = np.where(found, 1.0, np.nan)
    return Patches(
        revolution=revolution,
        complete=whole & ~at_edge,
        at_edge=at_edge,
        irregular=irregular,
        problem=problem,
        doubt=doubt,
        witness_gap_deg=gap_deg * nan,
        sample_bits=sample_bits,
        b_sample=b_sample * nan,
        c_sample=c_sample * nan,
        d_sample=d_sample * nan,
        a_sample=positions[:, 0] * nan,
        e_sample=positions[:, -1] * nan,
        b_deg=(theta_b - start_counts) * to_deg * nan,
        c_deg=(theta_c - start_counts) * to_deg * nan,
        d_deg=(theta_d - start_counts) * to_deg * nan,
        b_value=b_value * nan,
        d_value=d_value * nan,
        omega_rad_s=omega,
        windows=windows,
        grid=grid,
        phase=phase,
        plan=plan,
        run_problem=run_problem,
        calibration=calibration,
        corrected=corrected,
    )


def self_calibrate(
    signals: RunSignals, encoder: np.ndarray, grid: RevolutionGrid, phase: PatchPhase, params: FeatureParams
) -> tuple[SensorCalibration | None, RunSignals]:
    """The run's sensor calibration, and its signals in the liner's frame (unchanged when not applied).

    None without a patch phase: "out of patch" needs to know where the patch is.
    """
    if not phase.found:
        return None, signals
    cpr = int(signals.counts_per_rev)
    rates = grid.rates()
    revolution = grid.revolution_of(encoder)
    if rates.size:
        inside = (revolution >= 0) & (revolution < rates.size)
        rate = np.where(inside, rates[np.clip(revolution, 0, rates.size - 1)], grid.rate)
    else:
        rate = np.full(encoder.shape[0], grid.rate)
    omega = rate * (signals.sample_rate_hz * 2.0 * math.pi / cpr)
    # the samples' quality bits belong to what the sensor read (a rail, a dropout's zeros): taken
    # before the correction, which moves those values
    quality = signals.quality
    if quality is None:
        quality = sample_quality(signals.ax, signals.ay, signals.az, signals.range_g)
    bad = np.asarray(quality) != 0
    calibration = estimate_calibration(
        signals.ax, signals.ay, signals.az, encoder, cpr, phase.centre_counts, omega,
        signals.liner_radius_m, bad, phase.polarity, params.calibration(),
    )  # fmt: skip
    if not (params.self_calibrate and calibration.trusted):
        return calibration, signals
    ax, ay, az = calibration.correct(signals.ax, signals.ay, signals.az)
    return calibration, dataclasses.replace(signals, ax=ax, ay=ay, az=az, quality=quality)


__all__ = [
    "FeatureError",
    "Patches",
    "SegmentPlan",
    "calibrate_run",
    "locate_patches",
    "plan_segments",
    "self_calibrate",
]
