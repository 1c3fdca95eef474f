"""Ingest throughput on a preset: channel-samples per second, campaign folder to committed lake.

A channel-sample is one value of one channel of either file (6 TDMS channels per DAQ sample, 14
Flat-Trac channels per .dat row), read, checked, converted and written. Target (issue 3): at least
30 million per second for the `paper` preset on the 2-core machine (a six-hour test day in under a
minute). The figure is the best of ``--repeat`` ingests into a fresh lake, all cores.

Where the time goes: one more ingest with one worker and every stage timed (the per-stage
seconds add up to about the single-thread wall time), and the machine's load average, because
other processes on a shared 2-core machine take cores away from the measurement.

    .venv/bin/python -m benchmarks.bench_ingest [--preset paper] [--campaign DIR] [--repeat 3]
"""

from __future__ import annotations

import argparse
import collections
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks.common import timed, write_report
from tirelake.steps.ingest import ingest_campaign

TARGET = 30e6


def _stage_profile(campaign: Path, lake: Path) -> dict[str, dict[str, float]]:
    """Wall and CPU seconds per stage of a single-worker ingest (the hash and write threads too).

    CPU seconds are those of the calling thread (``time.thread_time``): on a shared machine they
    are the steadier figure; polars' own reader threads are not in them.
    """
    import pyarrow.parquet as pq

    from tirelake.ingest import run as run_module
    from tirelake.lake import store

    wall: dict[str, float] = collections.defaultdict(float)
    cpu: dict[str, float] = collections.defaultdict(float)
    lock = threading.Lock()
    patched: list[tuple[Any, str, Callable]] = []

    def wrap(module: Any, name: str, label: str) -> None:
        original = getattr(module, name)

        def timed_call(*args: Any, **kwargs: Any) -> Any:
            start, start_cpu = time.perf_counter(), time.thread_time()
            try:
                return original(*args, **kwargs)
            finally:
                with lock:
                    wall[label] += time.perf_counter() - start
                    cpu[label] += time.thread_time() - start_cpu

        patched.append((module, name, original))
        setattr(module, name, timed_call)

    stages = {
        "read_daq_tdms": "read TDMS (nptdms)",
        "tdms_truncation": "TDMS segment walk",
        "read_flattrac_dat": "read .dat (polars)",
        "assess_daq": "sample quality",
        "assess_flattrac": "Flat-Trac NaN check",
        "fit_clocks": "clock fit",
        "check_wheel_speed": "wheel-speed check",
        "signals_table": "build signals table",
        "forces_table": "build forces table",
    }
    for name, label in stages.items():
        wrap(run_module, name, label)
    wrap(store, "sha256_file", "SHA-256 (raw files and written parts)")
    wrap(pq, "write_table", "Parquet encode + write")
    try:
        start, start_cpu = time.perf_counter(), time.process_time()
        ingest_campaign(campaign, lake, workers=1)
        wall["(total, one worker)"] = time.perf_counter() - start
        cpu["(total, one worker)"] = time.process_time() - start_cpu
    finally:
        for module, name, original in patched:
            setattr(module, name, original)
    order = sorted(wall, key=lambda k: -cpu.get(k, 0.0))
    return {k: {"wall_s": round(wall[k], 4), "cpu_s": round(cpu.get(k, 0.0), 4)} for k in order}


def alignment_accuracy(lake: Path, truth: Path) -> dict[str, Any]:
    """Mapping error against the simulator's true clocks, worst over each run's span, in ms."""
    import numpy as np
    import polars as pl

    from tirelake.lake.scan import scan_table

    runs = scan_table(lake, "runs").filter(pl.col("status") == "ingested").collect()
    true = pl.read_parquet(truth / "runs.parquet").with_columns(pl.col("day").cast(pl.Date))
    rows = runs.join(true, on=["campaign", "day", "run"]).to_dicts()
    fit_err, ls_err, period, covered, spans = [], [], [], [], []
    for r in rows:
        t = np.array([0.0, r["flattrac_duration_s"]])
        truth_map = r["ft_to_daq_offset_s"] + r["ft_to_daq_scale"] * t
        fit_err.append(float(np.max(np.abs(r["clock_offset_s"] + r["clock_scale"] * t - truth_map))))
        ls_err.append(float(np.max(np.abs(r["clock_ls_offset_s"] + r["clock_ls_scale"] * t - truth_map))))
        period.append(1.0 / r["flattrac_rate_hz"])
        covered.append(fit_err[-1] <= r["clock_uncertainty_s"])
        spans.append(r["flattrac_duration_s"])
    fit, ls = np.array(fit_err) * 1e3, np.array(ls_err) * 1e3
    return {
        "runs": len(rows),
        "run_span_s_median": float(np.median(spans)) if spans else None,
        "flattrac_period_ms": float(np.median(period)) * 1e3 if period else None,
        "fit_error_ms": {
            "max": float(fit.max()),
            "rms": float(np.sqrt(np.mean(fit**2))),
            "p95": float(np.percentile(fit, 95)),
        },
        "plain_ls_error_ms": {
            "max": float(ls.max()),
            "rms": float(np.sqrt(np.mean(ls**2))),
            "p95": float(np.percentile(ls, 95)),
        },
        "within_one_flattrac_period": float(np.mean(fit < np.array(period) * 1e3)),
        "within_stored_uncertainty": float(np.mean(covered)),
    }


def clock_monte_carlo(trials: int = 100, seed: int = 1) -> dict[str, Any]:
    """The clock fit on synthetic edge sets (random starts and drifts of ±60 ppm, 200 Hz Flat-Trac).

    For each run length: the worst and rms mapping error of the interval fit and of plain least
    squares on the edge midpoints, and how often the stored uncertainty covers the error. Shows
    what the interval fit buys: a bounded worst case on short runs, and sub-millisecond accuracy
    once the clocks' drift sweeps the edges through the Flat-Trac's sampling phase.
    """
    import numpy as np

    from tirelake.ingest import clock

    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {}
    for duration in (5, 30, 120, 600, 3600):
        fit_err, ls_err, unc = [], [], []
        for _ in range(trials):
            ppm_f, ppm_d = rng.uniform(-60, 60, 2)
            ft0, daq0 = rng.uniform(2.02, 2.98), rng.uniform(0.1, 2.9)
            k = np.arange(3, duration + 2)
            tau_f = (k - ft0) / (1 + ppm_f * 1e-6)
            tau_d = (k - daq0) / (1 + ppm_d * 1e-6)
            first_high = np.ceil(tau_f * 200.0 - 1e-12)
            lo, hi = (first_high - 1) / 200.0, first_high / 200.0
            offset, scale = (ft0 - daq0) / (1 + ppm_d * 1e-6), (1 + ppm_f * 1e-6) / (1 + ppm_d * 1e-6)
            kc = (k - k.mean()).astype(float)
            a_d, b_d = clock.pulse_line(kc, tau_d)
            span = np.array([lo[0] - 1.0, hi[-1] + 1.0])
            truth = offset + scale * span
            o_ls, s_ls = clock.clock_mapping(a_d, b_d, *clock.pulse_line(kc, 0.5 * (lo + hi)))
            solve = clock.interval_fit(kc, lo, hi, b_d, 500e-6)
            a_f, b_f, half = solve(span, a_d, b_d)
            o_iv, s_iv = clock.clock_mapping(a_d, b_d, a_f, b_f)
            fit_err.append(np.max(np.abs(o_iv + s_iv * span - truth)))
            ls_err.append(np.max(np.abs(o_ls + s_ls * span - truth)))
            unc.append(half)
        f, ls, u = np.array(fit_err) * 1e3, np.array(ls_err) * 1e3, np.array(unc) * 1e3
        out[f"{duration}s"] = {
            "interval_fit_ms": {"max": float(f.max()), "rms": float(np.sqrt(np.mean(f**2)))},
            "plain_ls_ms": {"max": float(ls.max()), "rms": float(np.sqrt(np.mean(ls**2)))},
            "uncertainty_mean_ms": float(u.mean()),
            "covered": float(np.mean(f <= u + 1e-12)),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="paper")
    parser.add_argument(
        "--campaign", type=Path, default=None, help="an existing campaign folder (skips simulating)"
    )
    parser.add_argument(
        "--truth", type=Path, default=None, help="its simulator truth (for the alignment figures)"
    )
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-ingest-"))
    try:
        campaign, truth = args.campaign, args.truth
        if campaign is None:
            from tirelake.rig.simulator import simulate

            campaign, truth = tmp / "campaign", tmp / "truth"
            simulate(args.preset, 20201013, campaign, truth=truth)
        raw_bytes = sum(p.stat().st_size for p in campaign.rglob("*") if p.is_file())
        load_before = os.getloadavg()
        lakes = iter(range(1000))
        cpu_seconds: list[float] = []

        def fresh_ingest():
            lake = tmp / f"lake-{next(lakes)}"
            start_cpu = time.process_time()
            summary = ingest_campaign(campaign, lake, workers=args.workers)
            cpu_seconds.append(time.process_time() - start_cpu)
            return lake, summary

        seconds, (lake, summary) = timed(fresh_ingest, repeat=args.repeat)
        load_after = os.getloadavg()
        rerun_seconds, rerun = timed(lambda: ingest_campaign(campaign, lake, workers=args.workers))
        profile = _stage_profile(campaign, tmp / "lake-profile")
        lake_bytes = sum(p.stat().st_size for p in lake.rglob("*.parquet"))
        channel_samples = summary.channel_samples
        write_report(
            "ingest",
            {
                "preset": args.preset if args.campaign is None else str(args.campaign),
                "runs": len(summary.outcomes),
                "counts": summary.counts(),
                "channel_samples": channel_samples,
                "daq_samples_per_channel": sum(o.daq_samples for o in summary.outcomes),
                "workers": args.workers or os.cpu_count(),
                "seconds": seconds,
                "channel_samples_per_second": channel_samples / seconds,
                "cpu_seconds_best": min(cpu_seconds),
                "channel_samples_per_cpu_second": channel_samples / min(cpu_seconds),
                "target_channel_samples_per_second": TARGET,
                "meets_target": channel_samples / seconds >= TARGET,
                "rerun_seconds_all_skipped": rerun_seconds,
                "rerun_skipped": rerun.counts()["skipped"],
                "raw_bytes": raw_bytes,
                "lake_bytes": lake_bytes,
                "load_average_before_after": [load_before[0], load_after[0]],
                "stage_seconds_one_worker": profile,
                "alignment_vs_simulator_truth": alignment_accuracy(lake, truth) if truth else None,
                "clock_fit_monte_carlo": clock_monte_carlo(),
                "note": "load average > 0 means other processes shared the 2 cores during the measurement",
            },
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
