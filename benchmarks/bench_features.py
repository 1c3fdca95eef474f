"""Featurize throughput on a preset: raw samples per second through filter + segmentation + patch +
resampling (``tirelake.features.extract.locate_patches``), against a straightforward loop.

The baseline, written here and run in the same process on the same runs: the whole recording of
each axis through the reference ``zero_phase_lowpass`` (``sosfiltfilt``), then, for each passage of
the patch, ``np.polyfit`` through the encoder counts, the two witnesses (the radial dip and its
steepest edges, the x extremes near them, parabolic refinement) written as plain Python, and
``np.interp`` for each axis. It uses the same revolution grid, patch phase and
segment geometry (those are per run, not per revolution), so both must give the same B, C, D and
windows; the benchmark checks they do (B and D to 1e-3 sample, C to 0.05 sample, the windows at the
same positions to 1e-3 g: the segment filter equals the whole-signal one to ~1e-4 g inside its
margin) before it reports the ratio.

Targets (issue 4): at least 20 M raw time samples per second, and at least 20 × the loop, both
judged on one thread (``fast_seconds``: the algorithm against the loop, core for core). Two
threads and two forked processes over the runs are reported beside it.
Samples are counted per time sample (one sample of ax, ay, az, encoder and index); channel-samples
(× 5) are reported too.

    .venv/bin/python -m benchmarks.bench_features [--preset paper] [--campaign DIR] [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.common import timed, write_report
from tirelake.features.extract import locate_patches, plan_segments, self_calibrate
from tirelake.features.filters import zero_phase_lowpass
from tirelake.features.inputs import RunSignals
from tirelake.features.params import FeatureParams
from tirelake.features.patch import passage_counts, patch_phase
from tirelake.features.quality import sample_quality
from tirelake.features.revolutions import build_revolution_grid
from tirelake.rig.campaign import read_campaign_yaml
from tirelake.rig.simulator import simulate
from tirelake.rig.tdms_io import read_daq_tdms

# The windows are compared at the same positions (the fast path's), so only the two filters
# differ there. B and D agree to 1e-4 samples; C to a few 1e-2 samples (under 0.01°): the radial
# edges are the steepest points of broad slopes, which the float32 segment filter's rounding of a
# 100-500 g radial signal moves that much (on the radial flanks, up to 40 g per sample at 90 km/h,
# that alone would move a window value by 0.5 g).
WINDOW_TOLERANCE_G = 1e-3  # 1/60 of a 14-bit ADC step over ±500 g
SAMPLE_TOLERANCE = 1e-3  # B and D positions, in samples
CENTRE_TOLERANCE = 0.05  # C, in samples


def cpu_timed(fn, repeat: int = 1):
    """Best CPU time of this thread over ``repeat`` calls: steadier than wall time on a shared machine."""
    best, result = float("inf"), None
    for _ in range(repeat):
        start = time.thread_time()
        result = fn()
        best = min(best, time.thread_time() - start)
    return best, result


def load_runs(campaign_dir: Path) -> list[RunSignals]:
    """Every run of the campaign, with the per-sample quality bits the lake would hand over."""
    spec = read_campaign_yaml(campaign_dir / "campaign.yaml")
    runs = []
    for path in sorted(campaign_dir.glob("*/*.tdms")):
        rec = read_daq_tdms(path, spec.daq_rate_hz)
        quality = sample_quality(rec.ax, rec.ay, rec.az, spec.sensor_range_g)
        runs.append(
            RunSignals(
                rec.ax,
                rec.ay,
                rec.az,
                rec.encoder,
                rec.index,
                spec.daq_rate_hz,
                spec.encoder_counts_per_rev,
                spec.sensor_range_g,
                quality,
                liner_radius_m=spec.tire.liner_radius_m,
            )
        )
    return runs


def _vertex(y0: float, y1: float, y2: float) -> float:
    curvature = y0 - 2 * y1 + y2
    return 0.0 if curvature == 0 else min(max(0.5 * (y0 - y2) / curvature, -0.5), 0.5)


def _steepest(z: np.ndarray, first: int, final: int, sign: float) -> float:
    """Where ``z`` falls (sign −1) or rises (+1) fastest between two samples, by central differences."""
    slopes = [sign * (z[k + 1] - z[k - 1]) for k in range(first, final + 1)]
    k = first + int(np.argmax(slopes))
    return k + _vertex(sign * (z[k] - z[k - 2]), slopes[k - first], sign * (z[k + 2] - z[k]))


def loop_patch(
    x: np.ndarray, z: np.ndarray, lo: int, hi: int, inner: int, outer: int, phase, t: float, tol: float
):
    """One passage's two witnesses the plain way (``kernels.patch_witnesses``' reference): the radial
    dip below ``t`` and its steepest edges, then the x extremes within ``tol`` samples of them."""
    deepest = lo + int(np.argmin(z[lo:hi]))
    if not z[deepest] < t:
        return None
    left, right = deepest, deepest
    while left > lo and z[left - 1] < t:
        left -= 1
    while right < hi - 1 and z[right + 1] < t:
        right += 1
    if left == lo or right == hi - 1:
        return None
    s_in, s_out = left - 1, right + 1
    while s_in > inner and z[s_in - 1] > z[s_in]:
        s_in -= 1
    while s_out < outer and z[s_out + 1] > z[s_out]:
        s_out += 1
    entry, exit_ = _steepest(z, s_in, left, -1.0), _steepest(z, right, s_out, 1.0)
    if entry < inner + 0.5 or exit_ > outer - 0.5:
        return None
    edges = []
    for edge, sign in ((entry, phase.polarity), (exit_, -phase.polarity)):
        cols = np.arange(math.ceil(edge - tol), math.floor(edge + tol) + 1)
        k = int(cols[np.argmax(sign * x[cols])])
        edges.append(k + _vertex(*(float(v) for v in x[k - 1 : k + 2])))
    b, d = edges
    return b, d, 0.25 * (b + d + entry + exit_)


def loop_run(signals: RunSignals, params: FeatureParams) -> dict[str, np.ndarray]:
    """The straightforward way: filter everything, then one revolution at a time."""
    fs, cpr = signals.sample_rate_hz, signals.counts_per_rev
    encoder = signals.encoder
    grid = build_revolution_grid(encoder, signals.index, cpr, params)
    phase = patch_phase(
        signals.ax, signals.az, encoder, cpr, grid.rate, signals.range_g, params, signals.quality,
        fs, signals.liner_radius_m,
    )  # fmt: skip
    # the sensor's self-calibration, as the fast path does it (it is not what this compares)
    _, calibrated = self_calibrate(signals, encoder, grid, phase, params)
    if calibrated is not signals:
        signals = calibrated
        phase = patch_phase(
            signals.ax, signals.az, encoder, cpr, grid.rate, signals.range_g, params, signals.quality,
            fs, signals.liner_radius_m,
        )  # fmt: skip
    filtered = [
        zero_phase_lowpass(x, fs, params.cutoff_hz, params.filter_order)
        for x in (signals.ax, signals.ay, signals.az)
    ]
    plan = plan_segments(signals, grid, params)
    n = signals.n_samples
    reach = math.ceil((params.half_window_deg + params.recentre_deg) * plan.samples_per_deg)
    offsets = params.offsets_deg() * cpr / 360.0
    stride = max(1, (2 * plan.valid + 1) // 64)
    x_corrected = filtered[0] - phase.leak * filtered[2]
    z = phase.radial_sign * filtered[2]
    out: dict[str, list] = {"c": [], "b": [], "d": [], "win": [], "filtered": filtered}
    for target in passage_counts(phase, float(encoder[0]), float(encoder[-1]), cpr):
        centre = int(np.searchsorted(encoder, math.ceil(target)))
        if centre - reach < 0 or centre + reach > n - 1:
            continue
        lags = np.arange(-plan.valid, plan.valid + 1, stride)
        lo = min(max(centre + lags[0], 0), n - 1 - (lags[-1] - lags[0]))
        x = lo + lags - lags[0]
        slope, intercept = np.polyfit(x - centre, encoder[x].astype(np.float64) + 0.5, 1)
        start = centre - plan.half  # the fast path's segment, for the columns it trusts
        inner = start + max(plan.margin, 2)
        outer = start + min(plan.length - 1 - plan.margin, plan.length - 3)
        threshold = 0.5 * phase.radial_level_g * (slope / phase.rate) ** 2
        tolerance = params.edge_tolerance_deg * cpr / 360.0 / slope
        lo_s, hi_s = centre - plan.search, centre + plan.search + 1
        found = loop_patch(x_corrected, z, lo_s, hi_s, inner, outer, phase, threshold, tolerance)
        b, d, c = found if found is not None else (math.nan, math.nan, math.nan)
        theta_c = intercept + slope * (c - centre)
        at = centre + (theta_c + offsets - intercept) / slope
        if found is not None:
            lo_s, hi_s = int(at[0]) - 2, int(at[-1]) + 3
            grid_s = np.arange(lo_s, hi_s)
            out["win"].append(np.stack([np.interp(at, grid_s, f[lo_s:hi_s]) for f in filtered]))
        else:
            out["win"].append(np.full((3, offsets.size), np.nan))
        out["c"].append(c)
        out["b"].append(b)
        out["d"].append(d)
    return {k: np.asarray(v) if k != "filtered" else v for k, v in out.items()}


_RUNS: list[RunSignals] = []  # the forked workers' copy of the runs (no pickling of the signals)


def _located_share(share: tuple[int, int]) -> int:
    """Every ``step``-th run from ``first`` through ``locate_patches``, in a worker process."""
    first, step = share
    params = FeatureParams()
    return sum(locate_patches(r, params, workers=1).size for r in _RUNS[first::step])


def time_processes(runs: list[RunSignals], repeat: int, processes: int = 2) -> float | None:
    """Best wall time of the runs split over ``processes`` forked workers (None without fork).

    Threads help little here (1.1 ×): most of the per-run work that is left is numpy calls on
    arrays of a few hundred values, each holding the GIL for most of its time; processes do not
    share it.
    """
    if "fork" not in multiprocessing.get_all_start_methods():
        return None
    _RUNS[:] = runs
    try:
        context = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(processes, mp_context=context) as pool:
            shares = [(k, processes) for k in range(processes)]
            list(pool.map(_located_share, shares))  # warm the workers (filter designs, FFT plans)
            best, _ = timed(lambda: list(pool.map(_located_share, shares)), repeat)
    finally:
        _RUNS.clear()
    return best


def compare(fast: list, slow: list) -> dict[str, float]:
    """Largest differences between the two over every passage both found.

    B, C and D are compared as each found them; the windows at the same positions (the fast
    path's A … E, equally spaced on its encoder line), read from the loop's whole-signal filter.
    """
    worst = {"windows_g": 0.0, "b_d_samples": 0.0, "c_samples": 0.0, "passages_fast": 0, "passages_loop": 0}
    for patches, ref in zip(fast, slow, strict=True):
        ok = patches.found & ~patches.at_edge  # at the recording's ends both filters see its edge
        worst["passages_fast"] += int(patches.size)
        worst["passages_loop"] += int(ref["c"].size)
        if patches.size != ref["c"].size:
            raise AssertionError(f"fast found {patches.size} passages, the loop {ref['c'].size}")
        if np.isnan(ref["c"][ok]).any():
            raise AssertionError("the loop found no patch where the fast path found one")
        pairs = (("b_d_samples", "b", patches.b_sample), ("b_d_samples", "d", patches.d_sample))
        for key, name, mine in (*pairs, ("c_samples", "c", patches.c_sample)):
            diff = np.abs(mine[ok] - ref[name][ok])
            worst[key] = max(worst[key], float(diff.max(initial=0.0)))
        rows = np.flatnonzero(ok)
        steps = np.linspace(0.0, 1.0, patches.windows.shape[2])
        at = patches.a_sample[rows, None] + (patches.e_sample - patches.a_sample)[rows, None] * steps
        grid = np.arange(ref["filtered"][0].size)
        for axis in range(3):
            loop_windows = np.interp(at.ravel(), grid, ref["filtered"][axis]).reshape(at.shape)
            diff = np.abs(patches.windows[axis, rows] - loop_windows)
            worst["windows_g"] = max(worst["windows_g"], float(diff.max(initial=0.0)))
    return worst


def within_tolerance(worst: dict[str, float]) -> bool:
    return (
        worst["windows_g"] <= WINDOW_TOLERANCE_G
        and worst["b_d_samples"] <= SAMPLE_TOLERANCE
        and worst["c_samples"] <= CENTRE_TOLERANCE
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--seed", type=int, default=20201013)
    parser.add_argument(
        "--campaign", type=Path, default=None, help="an existing campaign folder (skips simulating)"
    )
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    params = FeatureParams()
    with tempfile.TemporaryDirectory(prefix="bench-features-") as tmp:
        campaign = args.campaign
        if campaign is None:
            campaign = Path(tmp) / "campaign"
            simulate(args.preset, args.seed, campaign)
        runs = load_runs(campaign)
    samples = sum(r.n_samples for r in runs)
    for r in runs[:2]:  # warm caches (filter designs, FFT plans)
        locate_patches(r, params)

    def fast_all() -> list:
        return [locate_patches(r, params, workers=1) for r in runs]

    def fast_threads() -> list:
        with ThreadPoolExecutor(max_workers=2) as pool:
            return list(pool.map(lambda r: locate_patches(r, params, workers=1), runs))

    t_fast, fast = timed(fast_all, args.repeat)
    t_threads, _ = timed(fast_threads, args.repeat)
    t_processes = time_processes(runs, args.repeat)
    t_loop, slow = timed(lambda: [loop_run(r, params) for r in runs], 2)
    cpu_fast, _ = cpu_timed(fast_all, args.repeat)
    cpu_loop, _ = cpu_timed(lambda: [loop_run(r, params) for r in runs], 1)
    worst = compare(fast, slow)
    if not within_tolerance(worst):
        raise SystemExit(f"fast and loop outputs differ: {worst}")
    figures = {
        "preset": args.preset if args.campaign is None else str(args.campaign),
        "runs": len(runs),
        "time_samples": samples,
        "channel_samples": 5 * samples,
        "revolutions": worst["passages_fast"],
        "fast_seconds": t_fast,
        "fast_samples_per_s": samples / t_fast,
        "fast_channel_samples_per_s": 5 * samples / t_fast,
        "fast_2_threads_seconds": t_threads,
        "fast_2_threads_samples_per_s": samples / t_threads,
        "loop_seconds": t_loop,
        "loop_samples_per_s": samples / t_loop,
        "speedup_vs_loop": t_loop / t_fast,
        "speedup_vs_loop_2_threads": t_loop / t_threads,
        "fast_2_processes_seconds": t_processes,
        "fast_2_processes_samples_per_s": samples / t_processes if t_processes else None,
        "speedup_vs_loop_2_processes": t_loop / t_processes if t_processes else None,
        "fast_cpu_seconds": cpu_fast,
        "loop_cpu_seconds": cpu_loop,
        "speedup_vs_loop_cpu_time": cpu_loop / cpu_fast,
        "max_window_difference_g": worst["windows_g"],
        "max_bd_difference_samples": worst["b_d_samples"],
        "max_c_difference_samples": worst["c_samples"],
        "targets": {"samples_per_s": 20e6, "speedup_vs_loop": 20.0},
        "meets_targets": bool(samples / t_fast >= 20e6 and t_loop / t_fast >= 20.0),
    }
    write_report(f"features-{args.preset}", figures)


if __name__ == "__main__":
    main()
