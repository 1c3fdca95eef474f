"""Fitting the Flat-Trac's clock to the DAQ's: ``t_daq = offset + scale * t_flattrac``.

Both systems record the same sync pulses, numbered by second from the test-start pulse
(``ingest.sync``). On each clock the pulse times are a straight line in the pulse number k
(each clock runs at its own constant rate), so

    t_daq(k) = A_d + B_d k,   t_ft(k) = A_f + B_f k,   scale = B_d / B_f,   offset = A_d - scale A_f.

The DAQ line is fitted by least squares on the interpolated edges: at 10 kHz it is known to
0.05 ms. The Flat-Trac line is the hard part: at 200 Hz an edge is only known to lie somewhere
in the 5 ms between the last low and the first high sample. Instead of pretending the midpoint
is the edge (plain least squares, kept as the fallback and for comparison), the fit keeps every
(A_f, B_f) consistent with *all* those intervals and takes the centre of mass of that set. As the
two clocks drift, the edges fall at different phases of the Flat-Trac's sampling, and the set
shrinks well below one sample period (docs/ingest.md gives the numbers). The set's extent also
gives an honest bound on the mapping error, stored as the uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tirelake.ingest.params import SyncParams
from tirelake.ingest.sync import NumberedPulses, PulseTrain, find_pulses, number_pulses

INTERVAL, LEAST_SQUARES = "sync-interval", "sync-ls"
_GRID = 257  # slopes sampled across the feasible set for its centre of mass
_PAIRWISE = 400  # up to this many pulses the slope range is found exactly from all pulse pairs


class ClockAlignmentError(Exception):
    """The clocks of one run cannot be aligned; the message says why (it becomes the run's reason)."""


@dataclass(frozen=True)
class ClockFit:
    offset_s: float
    scale: float
    method: str
    residual_s: float  # rms distance of the Flat-Trac edge midpoints from the fitted mapping
    max_residual_s: float
    uncertainty_s: float  # largest mapping error over the run consistent with the sync data
    pulses: int
    rejected: int
    start_daq_s: float
    start_flattrac_s: float
    ls_shift_s: float  # largest difference over the run between plain least squares and this fit
    ls_offset_s: float = float("nan")  # the plain least-squares mapping, kept for comparison
    ls_scale: float = float("nan")

    @property
    def drift_ppm(self) -> float:
        return (self.scale - 1.0) * 1e6

    def to_daq(self, t_flattrac: np.ndarray) -> np.ndarray:
        return self.offset_s + self.scale * np.asarray(t_flattrac, dtype=np.float64)


def fit_clocks(
    daq_sync: np.ndarray,
    daq_rate_hz: float,
    ft_sync: np.ndarray,
    ft_times_s: np.ndarray,
    params: SyncParams,
    names: tuple[str, str] = ("the TDMS file", "the .dat file"),
) -> ClockFit:
    """Align one run's clocks from the sync line in both files; raise ClockAlignmentError if not possible."""
    daq_train = find_pulses(daq_sync, params.threshold_v, rate_hz=daq_rate_hz)
    ft_train = find_pulses(ft_sync, params.threshold_v, times_s=ft_times_s)
    daq = _numbered(daq_train, params, f"{names[0]} (channel sync)")
    ft = _numbered(ft_train, params, f"{names[1]} (channel SYNC)")
    common, i_daq, i_ft = np.intersect1d(daq.k, ft.k, assume_unique=True, return_indices=True)
    if common.size < params.min_pulses:
        raise ClockAlignmentError(
            f"only {common.size} sync pulse(s) after the test-start pulse are in both files, "
            f"at least {params.min_pulses} are needed to fit offset and drift"
        )
    kc = (common - common.mean()).astype(np.float64)
    a_d, b_d = pulse_line(kc, daq.rise_s[i_daq])
    lo, hi, mid = ft.rise_lo_s[i_ft], ft.rise_hi_s[i_ft], ft.rise_s[i_ft]
    max_ratio = params.max_drift_ppm * 1e-6
    span = np.array([ft_times_s[0], ft_times_s[-1]], dtype=np.float64)

    a_ls, b_ls = pulse_line(kc, mid)
    ls = clock_mapping(a_d, b_d, a_ls, b_ls)
    solution = interval_fit(kc, lo, hi, b_d, max_ratio) if ft_train.binary else None
    if solution is not None:
        a_f, b_f, half_range = solution(span, a_d, b_d)
        method = INTERVAL
        uncertainty = half_range + 0.5 / daq_rate_hz
    else:
        a_f, b_f = a_ls, b_ls
        method = LEAST_SQUARES
        uncertainty = _ls_uncertainty(kc, mid - (a_ls + b_ls * kc), span, a_ls, b_ls, b_d)
        if ft_train.binary:
            uncertainty += 0.5 * ft_train.sample_period_s
    offset, scale = clock_mapping(a_d, b_d, a_f, b_f)
    if abs(scale - 1.0) > max_ratio:
        raise ClockAlignmentError(
            f"the sync pulses imply the clocks drift apart by {(scale - 1) * 1e6:+.0f} ppm, more than the "
            f"{params.max_drift_ppm:g} ppm a rig clock can: the pulses of the two files do not match"
        )
    residual = (a_d + b_d * kc) - (offset + scale * mid)
    fitted = offset + scale * span
    return ClockFit(
        offset_s=float(offset),
        scale=float(scale),
        method=method,
        residual_s=float(np.sqrt(np.mean(residual**2))),
        max_residual_s=float(np.max(np.abs(residual))),
        uncertainty_s=float(uncertainty),
        pulses=int(common.size),
        rejected=int(daq.rejected + ft.rejected),
        start_daq_s=daq.start_s,
        start_flattrac_s=ft.start_s,
        ls_shift_s=float(np.max(np.abs((ls[0] + ls[1] * span) - fitted))),
        ls_offset_s=float(ls[0]),
        ls_scale=float(ls[1]),
    )


def _numbered(train: PulseTrain, params: SyncParams, where: str) -> NumberedPulses:
    if len(train) == 0:
        raise ClockAlignmentError(f"{where} holds no sync pulses")
    numbered = number_pulses(train, params)
    if numbered is None:
        raise ClockAlignmentError(
            f"{where} holds {len(train)} pulse(s) but no test-start pulse "
            f"({params.start_pulse_s * 1000:g} ms), "
            "so it cannot be told which second is which"
        )
    return numbered


def pulse_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares intercept and slope of y = a + b x, with x centred (mean 0).

    On one clock: the pulse times ``y`` against the centred pulse numbers ``x``, (A, B) of the
    module's docstring. Public, with ``clock_mapping`` and ``interval_fit``, for the clock fit's
    Monte Carlo on synthetic edges (benchmarks/bench_ingest.py), which has no sync signal to feed
    ``fit_clocks``.
    """
    b = float(np.dot(x, y - y.mean()) / np.dot(x, x)) if np.dot(x, x) > 0 else 0.0
    return float(y.mean() - b * x.mean()), b


def clock_mapping(a_d: float, b_d: float, a_f: float, b_f: float) -> tuple[float, float]:
    """(offset, scale) of ``t_daq = offset + scale * t_flattrac`` from the two clocks' pulse lines."""
    scale = b_d / b_f
    return a_d - scale * a_f, scale


def _ls_uncertainty(
    kc: np.ndarray, residual: np.ndarray, span: np.ndarray, a: float, b: float, b_d: float
) -> float:
    """Twice the standard error of the predicted mapping at the run's ends (least squares)."""
    n = kc.size
    sigma = float(np.sqrt(np.sum(residual**2) / max(n - 2, 1)))
    k_end = (span - a) / b
    se = sigma * np.sqrt(1.0 / n + k_end**2 / np.dot(kc, kc))
    return float(2.0 * np.max(se) * abs(b_d / b))


def _slack(kc: np.ndarray, lo: np.ndarray, hi: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each slope B: the room left for the intercept, min(hi - B k) - max(lo - B k) (< 0: none).

    A concave, piecewise-linear function of B: the feasible slopes are the interval where it is >= 0.
    """
    bk = b[:, None] * kc[None, :]
    return np.min(hi[None, :] - bk, axis=1) - np.max(lo[None, :] - bk, axis=1)


def _refine(kc: np.ndarray, lo: np.ndarray, hi: np.ndarray, a: float, b: float, pick) -> tuple[float, float]:
    """Shrink [a, b] around the point ``pick`` chooses on a 65-point grid, 32x per step.

    Stops at 1e-13 s per pulse: over a ten-hour run that moves the mapping by less than 4 ns.
    """
    for _ in range(16):
        grid = np.linspace(a, b, 65)
        i = pick(_slack(kc, lo, hi, grid))
        a, b = grid[max(i - 1, 0)], grid[min(i + 1, 64)]
        if b - a <= 1e-13:
            break
    return a, b


def _slope_bounds(
    kc: np.ndarray, lo: np.ndarray, hi: np.ndarray, b_lo: float, b_hi: float
) -> tuple[float, float] | None:
    """Exact range of slopes B for which some A puts A + B k in every [lo_k, hi_k] (all pairs).

    Such an A exists iff lo_j - hi_k <= B (k_j - k_k) for every pair j, k: each pair bounds B from
    below (k_j > k_k) or above (k_j < k_k).
    """
    dk = kc[:, None] - kc[None, :]
    gap = lo[:, None] - hi[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = gap / dk
    lower = np.max(ratio[dk > 0], initial=b_lo)
    upper = np.min(ratio[dk < 0], initial=b_hi)
    if np.any(gap[dk == 0] > 0) or lower > upper:
        return None
    return float(max(lower, b_lo)), float(min(upper, b_hi))


def _slope_bounds_by_search(
    kc: np.ndarray, lo: np.ndarray, hi: np.ndarray, b_lo: float, b_hi: float
) -> tuple[float, float, float] | None:
    """The same range for many pulses (an hour-long run), by grid refinement of the concave slack."""
    a, b = _refine(kc, lo, hi, b_lo, b_hi, lambda g: int(np.argmax(g)))
    best = 0.5 * (a + b)
    if _slack(kc, lo, hi, np.array([best]))[0] < 0:
        return None

    def edge(start: float, stop: float) -> float:
        """The last feasible slope going from ``stop`` (feasible) towards ``start``."""
        if _slack(kc, lo, hi, np.array([start]))[0] >= 0:
            return start
        left, right = (start, stop) if start < stop else (stop, start)
        feasible_side = 1 if start < stop else 0

        def first_ok(g: np.ndarray) -> int:
            ok = np.flatnonzero(g >= 0)
            return int(ok[0]) if feasible_side else int(ok[-1])

        a_, b_ = _refine(kc, lo, hi, left, right, first_ok)
        return b_ if feasible_side else a_

    return edge(b_lo, best), edge(b_hi, best), best


def interval_fit(kc: np.ndarray, lo: np.ndarray, hi: np.ndarray, b_d: float, max_ratio: float):
    """The set of Flat-Trac lines A + B k passing through every edge interval [lo_k, hi_k].

    Returns None if no line does (the sampling was not as assumed: jitter, a filtered line);
    otherwise a function giving the set's centre of mass (A, B) and the largest distance, over the
    given Flat-Trac times, between the mapped time of the centre and that of any line of the set.
    """
    b_lo, b_hi = b_d / (1.0 + max_ratio), b_d / (1.0 - max_ratio)
    if kc.size <= _PAIRWISE:
        bounds = _slope_bounds(kc, lo, hi, b_lo, b_hi)
        if bounds is None:
            return None
        b_min, b_max = bounds
        best = 0.5 * (b_min + b_max)
    else:
        found = _slope_bounds_by_search(kc, lo, hi, b_lo, b_hi)
        if found is None:
            return None
        b_min, b_max, best = found
    b_grid = np.linspace(b_min, b_max, _GRID) if b_max > b_min else np.array([best])
    bk = b_grid[:, None] * kc[None, :]
    a_min = np.max(lo[None, :] - bk, axis=1)
    a_max = np.min(hi[None, :] - bk, axis=1)
    width = np.clip(a_max - a_min, 0.0, None)
    if width.sum() > 0:
        weight = width / width.sum()
        b_c = float(np.dot(weight, b_grid))
        a_c = float(np.dot(weight, 0.5 * (a_min + a_max)))
    else:  # a single line (or a sliver): its middle
        i = int(np.argmax(a_max - a_min))
        b_c, a_c = float(b_grid[i]), float(0.5 * (a_min[i] + a_max[i]))
    feasible = a_max >= a_min

    def solve(span: np.ndarray, a_d: float, b_d_: float) -> tuple[float, float, float]:
        bg = b_grid[feasible]
        corners = np.concatenate([a_min[feasible], a_max[feasible]])
        bb = np.concatenate([bg, bg])
        worst = 0.0
        for t in span:
            mapped = a_d + b_d_ * (t - corners) / bb
            centre = a_d + b_d_ * (t - a_c) / b_c
            worst = max(worst, float(np.max(mapped) - centre), float(centre - np.min(mapped)))
        return a_c, b_c, worst

    return solve
