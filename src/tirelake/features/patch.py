"""The contact patch: where it lies against the encoder, then entry B and exit D per passage.

Two witnesses of where the patch is, required to agree, so that no single signal shape decides:

* **radial** (``az``): outside the patch the sensor reads the centripetal level ω²r; in the flat
  patch the liner moves with the road and the reading drops to about 0 (+1 g of gravity). The
  dip's edges, where the signal crosses half the out-of-patch level, bracket the patch whatever
  the liner: the shape of the edge peaks, extra extremes of the excess-curvature zones just
  outside the footprint, unequal edges, the gravity swing at low speed change where the dip's
  shoulders are, not where it is;
* **circumferential** (``ax``): the two opposite-sign extremes at the entry and exit edges
  (the paper's B and D), searched for near the radial edges only (``edge_tolerance_deg``), with
  the radial signal's leak into x (a tilted sensor's cross-axis term) removed first.

C is the midpoint of B and D (the paper's definition); the radial dip's midpoint is kept beside
it, and a revolution whose two centres lie more than ``agree_deg`` apart is *doubtful*: kept, but
not usable, with the reason. Neither stage assumes where the patch sits against the index pulse
(the sensor may be glued anywhere around the circumference, so a patch can straddle the index),
how long it is, how high its peaks are, or which way the sensor was mounted.

1. **The run's patch phase** (``patch_phase``). Averaging ``ax`` and ``az`` over a few
   revolutions spread through the run, bin by encoder angle (a synchronous average: noise,
   dropouts and spikes average out, the patch does not), gives a mean revolution: the radial dip
   says where the patch is, the x-signal's sign at its two edges the sensor's polarity, the two
   averages' means the radial leak into x. The out-of-patch level is checked against ω²r from
   the encoder's speed and the campaign's liner radius: another physical law, and a check that
   the axes are the ones ``campaign.yaml`` names.
2. **Each passage** (``find_patch``): the same two witnesses on the low-passed row
   (``kernels.patch_witnesses``), compared with the run's typical peaks and with each other.
   The batch pipeline and the streaming estimator both call it: one implementation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tirelake.features.kernels import angle_bins, bin_means, patch_witnesses
from tirelake.features.medians import upper_median
from tirelake.features.params import FeatureParams

PHASE_BINS = 360  # one-degree bins of the synchronous average
_CHUNKS = 6  # stretches of the run the average is taken over
_TURNS_PER_CHUNK = 2
MIN_RADIAL_G = 3.0  # below this out-of-patch level the dip does not stand out of the ±1 g gravity swing

# Why a passage's patch was not found (bits of ``Extremes.problem``).
AT_SEARCH_EDGE = 1  # an extreme sits on the edge of its search window: not a peak there
WRONG_ORDER = 2  # the extremes come in the opposite order to the run's polarity
SPAN = 4  # B–D (or the radial dip) outside [min_patch_deg, max_patch_deg]
WEAK = 8  # an extreme weaker than min_peak_fraction of the run's typical one, or not of its sign
OFF_CENTRE = 16  # C too far from the run's patch phase
NO_PHASE = 32  # the run's patch phase could not be found at all
NO_RADIAL_DIP = 64  # no dip of the radial signal below half its out-of-patch level, or not bounded
PATCH_PROBLEMS = {
    AT_SEARCH_EDGE: "extreme at the search edge",
    WRONG_ORDER: "extremes in the wrong order",
    SPAN: "implausible B-D span",
    WEAK: "no clear extremes of opposite sign",
    OFF_CENTRE: "centre off the run's patch phase",
    NO_PHASE: "no patch in the synchronous average",
    NO_RADIAL_DIP: "no radial dip at the patch",
}

# Why a found patch is not trusted (bits of ``Extremes.doubt``): the windows are kept, not used.
DISAGREE = 1  # the radial and circumferential centres lie more than agree_deg apart
RUN_DOUBTFUL = 2  # the run's patch as a whole is doubtful (``PatchPhase.doubt``, or too many DISAGREE)
PATCH_DOUBTS = {
    DISAGREE: "radial and circumferential witnesses disagree",
    RUN_DOUBTFUL: "the run's patch is doubtful",
}


@dataclass(frozen=True)
class PatchPhase:
    """Where the run's patch lies against the encoder counts (modulo the counts per revolution).

    ``doubt`` is empty when the phase can be trusted; otherwise a sentence saying why not (the
    revolutions are then measured, and all flagged doubtful).
    """

    found: bool
    centre_counts: float  # counts modulo cpr of the patch centre (the radial dip's midpoint)
    polarity: int  # +1: the x maximum comes first (at B); -1: the minimum does
    span_deg: float  # width of the average revolution's radial dip at half its depth
    reason: str = ""
    radial_sign: int = 1  # -1: the sensor's z axis points away from the wheel centre
    radial_level_g: float = math.nan  # out-of-patch radial level at ``rate`` counts per sample
    rate: float = math.nan  # counts per sample the level was measured at
    leak: float = 0.0  # the radial signal's share in ax (tilt, cross-axis): ax − leak·az is removed
    doubt: str = ""


def _lost(reason: str, **known: float) -> PatchPhase:
    return PatchPhase(False, known.get("centre", 0.0), 1, known.get("span", 0.0), reason)


def _longest_dip(below: np.ndarray) -> tuple[int, int, int]:
    """The longest circular run of True bins: (first bin, length, bins True in all)."""
    total = int(np.count_nonzero(below))
    if total in (0, below.size):
        return 0, total, total
    shift = int(np.argmin(below))  # a False bin: no run crosses the rolled array's ends
    rolled = np.roll(below, -shift).astype(np.int8)
    edges = np.diff(np.concatenate([[0], rolled, [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    k = int(np.argmax(stops - starts))
    return (int(starts[k]) + shift) % below.size, int(stops[k] - starts[k]), total


def _window_extreme(x: np.ndarray, centre: float, half: float, sign: float) -> float:
    """The largest of ``sign · x`` over the circular bins within ``half`` bins of ``centre``."""
    cols = np.arange(math.ceil(centre - half), math.floor(centre + half) + 1) % x.size
    return float(np.max(sign * x[cols]))


def patch_phase(
    ax: np.ndarray,
    az: np.ndarray,
    encoder: np.ndarray,
    counts_per_rev: int,
    rate: float,
    range_g: float,
    params: FeatureParams,
    quality: np.ndarray | None = None,
    sample_rate_hz: float = math.nan,
    liner_radius_m: float = math.nan,
) -> PatchPhase:
    """The run's patch phase from synchronous averages of ``ax`` and ``az`` over spread-out turns.

    Samples the ingest flagged (``quality`` bits), zeros, the rails, and then any sample far from
    its bin's first average (a slip-ring spike of hundreds of g would otherwise outweigh the patch
    at low speed) are left out. ``sample_rate_hz`` and ``liner_radius_m`` (the campaign's) give
    the expected out-of-patch level ω²r; without them that check is skipped.
    """
    n = int(ax.shape[0])
    cpr = int(counts_per_rev)
    turn = cpr / max(rate, 1e-9)  # samples per revolution
    chunk = int(min(n, math.ceil(_TURNS_PER_CHUNK * turn)))
    stride = max(1, int(turn / (1.5 * PHASE_BINS)))  # about 1.5 samples per bin and turn
    firsts = (np.arange(_CHUNKS) * (max(n - chunk, 0) // max(_CHUNKS - 1, 1))).astype(np.int64)
    picks = (firsts[:, None] + np.arange(0, chunk, stride)[None, :]).ravel()
    # the speed the average's radial level belongs to: the median of the speeds around the picks
    # over an eighth of a turn (not the caller's rate, which may be a slowest turn; a stretch of
    # the recording may hold a frozen or jumping encoder)
    reach = max(1, int(turn / 16))
    around = picks[::8]  # ~100 speeds per turn: plenty for a median
    lo, hi = np.maximum(around - reach, 0), np.minimum(around + reach, n - 1)
    local = (encoder[hi].astype(np.float64) - encoder[lo]) / np.maximum(hi - lo, 1)
    level_rate = upper_median(np.abs(local))
    flags = np.zeros(0, np.uint8) if quality is None else np.asarray(quality, dtype=np.uint8)
    values_x, bins, ok_x = angle_bins(ax, encoder, flags, picks, cpr, PHASE_BINS, float(range_g))
    values_z, _, ok_z = angle_bins(az, encoder, flags, picks, cpr, PHASE_BINS, float(range_g))
    ok = ok_x & ok_z
    means = []
    for values in (values_x, values_z):
        counts, mean = bin_means(values, bins, ok, PHASE_BINS)
        means.append(mean)
    if np.count_nonzero(counts) < PHASE_BINS // 2:
        return _lost("too few valid samples for the synchronous average")
    # second pass without the outliers of the first (robust to spikes the checks above let through)
    for values, mean in zip((values_x, values_z), means, strict=True):
        residual = np.abs(values - mean[bins])
        typical = upper_median(residual[ok])
        floor = 0.25 * float(mean.max() - mean.min())  # a clean signal has almost no spread within a bin
        ok &= residual <= max(8.0 * typical, floor)
    averages = []
    for values in (values_x, values_z):
        counts, mean = bin_means(values, bins, ok, PHASE_BINS)
        empty = counts == 0
        if empty.any():  # circular interpolation over bins no sample fell in
            filled = np.flatnonzero(~empty)
            mean[empty] = np.interp(np.flatnonzero(empty), filled, mean[filled], period=PHASE_BINS)
        averages.append(mean)
    mean_x, mean_z = averages

    # The radial witness: the dip below half the out-of-patch level.
    middle = upper_median(mean_z)
    sign = 1 if middle >= 0 else -1
    z = sign * mean_z
    level = sign * middle
    to_deg = 360.0 / PHASE_BINS
    if level < MIN_RADIAL_G:
        return _lost(
            f"the radial axis reads {level:.1f} g outside the patch: too little centripetal "
            f"level (< {MIN_RADIAL_G:g} g) for its dip to show where the patch is"
        )
    half_level = 0.5 * level
    first, length, total = _longest_dip(z < half_level)
    if length in (0, PHASE_BINS):
        return _lost("the radial signal never drops below half its out-of-patch level")
    before, start = (first - 1) % PHASE_BINS, first
    last, after = (first + length - 1) % PHASE_BINS, (first + length) % PHASE_BINS
    entry = first - 1 + (z[before] - half_level) / (z[before] - z[start]) + 0.5
    exit_ = first + length - 1 + (half_level - z[last]) / (z[after] - z[last]) + 0.5
    centre_bins = 0.5 * (entry + exit_)
    span_deg = (exit_ - entry) * to_deg
    centre = (centre_bins % PHASE_BINS) * cpr / PHASE_BINS
    if total > 1.5 * length:
        return _lost("the radial signal dips more than once per revolution", centre=centre, span=span_deg)
    if not params.min_patch_deg <= span_deg <= params.max_patch_deg:
        return _lost(f"its radial dip is {span_deg:.0f}° wide", centre=centre, span=span_deg)

    # The circumferential witness: opposite-sign x extremes at the dip's two edges.
    mean_of_z = float(mean_z.mean())
    leak = float(mean_x.mean()) / mean_of_z  # the true ax has no mean over a turn
    x = mean_x - leak * mean_z
    x = x - upper_median(x)
    tolerance = params.edge_tolerance_deg / to_deg
    heights = {}
    for polarity in (1, -1):
        at_b = _window_extreme(x, entry - 0.5, tolerance, float(polarity))
        at_d = _window_extreme(x, exit_ - 0.5, tolerance, -float(polarity))
        heights[polarity] = (at_b, at_d)
    polarity = 1 if sum(heights[1]) >= sum(heights[-1]) else -1
    at_b, at_d = heights[polarity]
    spread = 1.4826 * upper_median(np.abs(x))
    if not (at_b > 0 and at_d > 0) or at_b + at_d < 2.0 * spread:
        return PatchPhase(
            False, centre, polarity, span_deg,
            "its circumferential signal has no extremes of opposite sign at the radial dip's edges",
        )  # fmt: skip
    doubt = ""
    other = sum(heights[-polarity])
    if other > 0.7 * (at_b + at_d):
        doubt = (
            "the circumferential signal is nearly as strong with either polarity at the radial "
            "dip's edges: which way the sensor is mounted cannot be told"
        )
    expected = _centripetal_g(level_rate, cpr, sample_rate_hz, liner_radius_m)
    if math.isfinite(expected) and abs(level / expected - 1.0) > params.radial_level_tolerance:
        doubt = (
            f"the radial axis reads {level:.1f} g outside the patch where ω²r is {expected:.1f} g: "
            "check campaign.yaml's sensor.axes, sensor.range_g and tire.liner_radius_m"
        )
    return PatchPhase(True, centre, polarity, span_deg, "", sign, level, level_rate, leak, doubt)


def _centripetal_g(rate: float, cpr: int, sample_rate_hz: float, liner_radius_m: float) -> float:
    """ω²r in g at ``rate`` counts per sample, from the campaign's numbers (NaN without them)."""
    omega = rate * sample_rate_hz * 2.0 * math.pi / cpr
    return omega * omega * liner_radius_m / 9.80665


def passage_counts(
    phase: PatchPhase, first_count: float, last_count: float, counts_per_rev: int
) -> np.ndarray:
    """The counts at which the patch centre passes, over the recording's count range."""
    cpr = int(counts_per_rev)
    m0 = math.ceil((first_count - phase.centre_counts) / cpr)
    m1 = math.floor((last_count - phase.centre_counts) / cpr)
    return phase.centre_counts + cpr * np.arange(m0, m1 + 1, dtype=np.float64)


# The columns of ``Extremes.table`` (``kernels.patch_witnesses``' ``out``).
ENTRY, EXIT, B_COL, D_COL, B_VALUE, D_VALUE, HEIGHT_B, HEIGHT_D, GAP_DEG, C_COL = range(10)


@dataclass(slots=True)
class Extremes:
    """Both witnesses of each passage, as fractional columns of its segment (NaN: not found).

    ``table`` holds one row per passage (the columns above): a stream reads its one row as Python
    floats in one call (``table[0].tolist()``), the batch pipeline takes columns.
    """

    table: np.ndarray  # (rows, 10) float64
    problem: np.ndarray  # uint8 bits of the module's problem constants; 0 = found
    disagree: np.ndarray  # bool: the two witnesses' centres lie more than agree_deg apart

    @property
    def b_col(self) -> np.ndarray:  # circumferential entry B and exit D
        return self.table[:, B_COL]

    @property
    def d_col(self) -> np.ndarray:
        return self.table[:, D_COL]

    @property
    def b_value(
        self,
    ) -> np.ndarray:  # the low-passed circumferential acceleration at B and D, leak removed (g)
        return self.table[:, B_VALUE]

    @property
    def d_value(self) -> np.ndarray:
        return self.table[:, D_VALUE]

    @property
    def height_b(self) -> np.ndarray:  # the extremes' heights above (B) and below (D) the signal midway (g)
        return self.table[:, HEIGHT_B]

    @property
    def height_d(self) -> np.ndarray:
        return self.table[:, HEIGHT_D]

    @property
    def gap_deg(self) -> np.ndarray:  # the B–D midpoint minus the radial dip's midpoint (degrees)
        return self.table[:, GAP_DEG]

    @property
    def c_col(self) -> np.ndarray:
        """C: the mean of the two witnesses' centres (each has its own small bias with the liner's
        shape; they are trusted, and averaged, only where they agree)."""
        return self.table[:, C_COL]


def find_patch(
    filtered_ax: np.ndarray,
    filtered_az: np.ndarray,
    centre_col: int,
    search_cols: int,
    trusted: tuple[int, int],
    phase: PatchPhase,
    samples_per_deg: np.ndarray,
    rate: np.ndarray,
    params: FeatureParams,
) -> Extremes:
    """Both witnesses of each row within ``centre_col ± search_cols`` (rows × columns, low-passed;
    ``trusted``: the first and last column the filter can be trusted in).

    ``samples_per_deg`` and ``rate`` (counts per sample, one each per row) turn degrees into
    columns and scale the radial threshold with ω². Every check of a row alone is the kernel's
    (``kernels.patch_witnesses``); the caller applies the yardsticks that need more than one row
    (the typical peak heights, the typical offset from the phase). The batch pipeline calls this
    with all of a run's passages, the streaming estimator with one.
    """
    rows = filtered_ax.shape[0]
    lo, hi = centre_col - search_cols, centre_col + search_cols + 1
    out = np.empty((rows, 10))
    problem = np.empty(rows, dtype=np.uint8)
    disagree = np.empty(rows, dtype=np.bool_)
    half_level = 0.5 * phase.radial_level_g / phase.rate**2  # × a row's rate²: half its ω²r
    patch_witnesses(
        filtered_ax, filtered_az, lo, hi, trusted[0], trusted[1], phase.leak, float(phase.radial_sign),
        half_level, rate, phase.polarity, samples_per_deg, params.edge_tolerance_deg,
        (params.min_patch_deg, params.max_patch_deg), params.agree_deg, out, problem, disagree,
    )  # fmt: skip
    return Extremes(out, problem, disagree)


def weak_rows(
    height_b: np.ndarray | float,
    height_d: np.ndarray | float,
    typical_b: float,
    typical_d: float,
    params: FeatureParams,
) -> np.ndarray | bool:
    """Rows whose extremes are below ``min_peak_fraction`` of the typical ones: the run's median
    (batch, arrays) or the stream's rolling median (one passage, floats)."""
    fraction = params.min_peak_fraction
    return (height_b <= fraction * max(typical_b, 0.0)) | (height_d <= fraction * max(typical_d, 0.0))


def problem_names(bits: int) -> list[str]:
    return [name for bit, name in PATCH_PROBLEMS.items() if bits & bit]


def doubt_names(bits: int) -> list[str]:
    return [name for bit, name in PATCH_DOUBTS.items() if bits & bit]


__all__ = [
    "DISAGREE",
    "PATCH_DOUBTS",
    "PATCH_PROBLEMS",
    "PHASE_BINS",
    "RUN_DOUBTFUL",
    "Extremes",
    "PatchPhase",
    "doubt_names",
    "find_patch",
    "passage_counts",
    "patch_phase",
    "problem_names",
    "weak_rows",
]
