"""Online estimation: per-revolution latency, throughput and real-time factor on one core.

``.venv/bin/python -m benchmarks.bench_online`` writes ``reports/bench/online.json``.

* **Data:** the simulator's smoke campaign (seed 7): its 90 km/h runs (the fastest, where a
  revolution lasts 78 ms), ingested and featurized into a temporary lake; one NN per force fitted on
  that lake (the paper's 10-5-1 network; what it weighs does not change what it costs).
* **Latency:** the stream is fed *one sample at a time*; the latency of a revolution is the CPU
  time (and the wall time) of the ``feed`` call that receives the sample completing its window and
  the filter's look-ahead, until it returns the estimate (the last columns of the segment filter,
  B/C/D, windows, flags, three NNs). The passage's early step (its encoder line and the filter's
  product over all but the segment's last 8 columns, ``online.passage.begin_passage``) runs 8
  samples before: its call is timed apart (``early_step_cpu_us``), as is an ordinary call
  (``idle_feed_call_us``). Measured with and without the models, so the
  models' share shows.
* **Trust** (issue 16): the same NNs given a domain check and a 90 % interval (fitted on the lake:
  ``InputDomain`` by run, the interval on in-sample residuals — what they weigh is what the
  registered ones weigh), the completing call timed with ``predictor(trust=True)`` and with
  ``predictor(trust=False)`` on the same runs, interleaved run by run in both orders (with, without,
  without, with): ``trust_latency`` gives both medians, their difference and ratio.
* **Throughput:** whole runs fed in chunks of 1, 10, 100 (a 10 ms DAQ block) and 1000 samples and
  all at once; samples and revolutions per second of one core; the real-time factor is the data's
  duration over the time it took (one tire at 90 km/h).
* **Filters** (``--skip-filters`` to leave out, ~3 min): the look-ahead each filter mode needs at
  30/60/90 km/h, and what the causal filter costs in NRMS — 10-fold CV of the NN on the batch
  table, on the stream's zero-phase table and on the stream's causal table (the same revolutions),
  and the batch-trained NN applied to causal windows.

The process is pinned to one CPU and BLAS to one thread. The machine is shared: the load average
before and after is recorded with the figures.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import write_report

FAST_RUNS = ("d1_fr_v090_step", "d1_fr_v090_tri", "d2_fr_v090_step", "d2_fr_v090_tri", "d3_fr_v090_step")
SPEED_RUNS = {"30": "d1_fr_v030_step", "60": "d1_fr_v060_step", "90": "d1_fr_v090_step"}
CHUNKS = (1, 10, 100, 1000, 0)  # 0: the whole recording at once


def _pin_one_core() -> int | None:
    try:
        cpu = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (AttributeError, OSError):
        return None


def _setup(root: Path):
    from tirelake.config import DEFAULTS
    from tirelake.features.params import FeatureParams
    from tirelake.features.table import register_revolutions
    from tirelake.lake.scan import scan_table
    from tirelake.models import dataset_for, make_estimator
    from tirelake.online.models import ForceModel, ForceModels
    from tirelake.rig.simulator import simulate
    from tirelake.steps.featurize import featurize_campaign
    from tirelake.steps.ingest import ingest_campaign

    sim = simulate("smoke", seed=7, out=root / "campaign")
    lake = root / "lake"
    ingest_campaign(sim.campaign_dir, lake)
    featurize_campaign(lake, sim.campaign.campaign_id, FeatureParams.from_mapping(DEFAULTS["featurize"]))
    register_revolutions(71)
    table = scan_table(lake, "revolutions").collect()
    from tirelake.models.conformal import ConformalInterval
    from tirelake.models.domain import InputDomain

    models = []
    for force in ("Fx", "Fy", "Fz"):
        ds = dataset_for(table, force, "nn")
        est = make_estimator("nn", {}, dataset=ds).fit(ds.X, ds.y)
        est.domain_ = InputDomain().fit(ds.X, ds.groups)
        est.interval_ = ConformalInterval(0.9).fit(ds.y, est.predict(ds.X))
        models.append(ForceModel(force, est, ds.axes))
    return sim, lake, table, ForceModels(models, 71)


def _raw(sim, run: str):
    from tirelake.rig.tdms_io import read_daq_tdms
    from tirelake.rig.test_plan import read_test_plan

    row = read_test_plan(sim.campaign_dir / "test_plan.csv").by_run()[run]
    return read_daq_tdms(sim.campaign_dir / row.day_folder / f"{run}.tdms", sim.campaign.daq_rate_hz)


def _latencies(rec, config, predictor) -> dict[str, list[float]]:
    """Per revolution: wall and CPU time (µs) of the feed call that receives the completing sample;
    CPU time of idle calls and of the early step's (µs); the look-ahead in data time (ms)."""
    from tirelake.online.estimator import StreamingEstimator

    est = StreamingEstimator(config, predictor)
    ax, ay, az, enc, idx = rec.ax, rec.ay, rec.az, rec.encoder, rec.index
    out_lists: dict[str, list[float]] = {"wall": [], "cpu": [], "idle": [], "ahead": [], "early": []}
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    for k in range(rec.n_samples):
        s = slice(k, k + 1)
        begun = est.early_step  # the passage's early step, once it ran
        t0, c0 = clock(), cpu_clock()
        out = est.feed(ax[s], ay[s], az[s], enc[s], idx[s])
        dt, dc = (clock() - t0) / 1e3, (cpu_clock() - c0) / 1e3
        if est.early_step is not None and est.early_step is not begun and not out:
            out_lists["early"].append(dc)
        elif out:
            if len(out) == 1 and out[0].usable:  # warm-up backlog and flagged passages aside
                out_lists["wall"].append(dt)
                out_lists["cpu"].append(dc)
                out_lists["ahead"].append(out[0].latency_s * 1e3)
        elif k % 7 == 0:
            out_lists["idle"].append(dc)
    est.finish()
    return out_lists


def _throughput(rec, config, predictor_factory, chunk: int) -> dict[str, float]:
    from tirelake.online.estimator import StreamingEstimator

    est = StreamingEstimator(config, predictor_factory())
    n = rec.n_samples
    size = chunk or n
    revs = 0
    wall, cpu = time.perf_counter(), time.process_time()
    for a in range(0, n, size):
        b = min(n, a + size)
        revs += len(est.feed(rec.ax[a:b], rec.ay[a:b], rec.az[a:b], rec.encoder[a:b], rec.index[a:b]))
    revs += len(est.finish())
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    seconds = n / config.sample_rate_hz
    return {
        "chunk_samples": size,
        "wall_s": wall,
        "cpu_s": cpu,
        "samples_per_s": n / wall,
        "revolutions_per_s": revs / wall,
        "real_time_factor": seconds / wall,
        "revolutions": revs,
        "data_s": seconds,
    }


def _summary(values: list[float]) -> dict[str, float]:
    v = np.asarray(values)
    return {
        "n": int(v.size),
        "median": float(np.median(v)),
        "p90": float(np.percentile(v, 90)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
        "mean": float(v.mean()),
    }


def _onnx_latency(models, tmp: Path) -> dict[str, float]:
    """One revolution through the three exported NNs with onnxruntime (what an embedded runtime does)."""
    import onnxruntime as ort

    from tirelake.online.export import INPUT, OUTPUT, export_model

    sessions = []
    for model in models.models:
        result = export_model(model, tmp / "onnx", models.n_points)
        options = ort.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        session = ort.InferenceSession(str(result.path), options, providers=["CPUExecutionProvider"])
        x = (model.estimator.scaler_.x_min[None, :]).astype(np.float32)
        sessions.append((session, x))

    def timed(call) -> float:
        times = []
        for k in range(2000):
            t0 = time.perf_counter_ns()
            call(k)
            times.append((time.perf_counter_ns() - t0) / 1e3)
        return _summary(times)["median"]

    windows = np.zeros((3, models.n_points), dtype=np.float32)
    plain, trusted = models.predictor(trust=False), models.predictor(trust=True)
    return {
        "onnxruntime_three_nns_us": timed(lambda k: [s.run([OUTPUT], {INPUT: x}) for s, x in sessions]),
        "onnxruntime_three_nns_all_outputs_us": timed(
            lambda k: [s.run(None, {INPUT: x}) for s, x in sessions]
        ),
        "numpy_three_nns_us": timed(lambda k: plain(k, windows, True)),
        "numpy_three_nns_with_trust_us": timed(lambda k: trusted(k, windows, True)),
    }


def _filters(sim, lake: Path, table, config) -> dict[str, Any]:
    """Look-ahead per filter mode and speed; NRMS of the causal filter against the batch pipeline."""
    from dataclasses import replace

    import polars as pl

    from tirelake.models import dataset_for, evaluate, make_estimator, nrms
    from tirelake.online.passage import plan_for
    from tirelake.steps.online_table import online_table

    ahead: dict[str, dict[str, float]] = {}
    for speed, run in SPEED_RUNS.items():
        rec = _raw(sim, run)
        rate = (float(rec.encoder[-1]) - float(rec.encoder[0])) / rec.n_samples
        for mode in ("zero-phase", "causal"):
            plan = plan_for(rate, replace(config, filter=mode))
            ahead.setdefault(mode, {})[f"{speed}_kph_ms"] = plan.right / config.sample_rate_hz * 1e3
    tables = {"batch": table}
    for mode in ("zero-phase", "causal"):
        tables[mode] = online_table(lake, filter=mode)[0]
    keys = ["run", "revolution"]
    common = None
    for frame in tables.values():
        usable = frame.filter(pl.col("usable")).select(keys)
        common = usable if common is None else common.join(usable, on=keys)
    nrms_out: dict[str, Any] = {}
    for force in ("Fz", "Fy", "Fx"):
        row: dict[str, Any] = {}
        fitted = {}
        for name, frame in tables.items():
            subset = frame.join(common, on=keys)
            ds = dataset_for(subset, force, "nn")
            est = make_estimator("nn", {}, dataset=ds)
            result = evaluate(ds, est, ("kfold", "paper"), {"kfold": {"n_splits": 10, "random_state": 0},
                                                            "paper": {"random_state": 0}})  # fmt: skip
            summary = result["kfold"].summary()
            row[f"{name}_kfold_nrms_mean"] = summary["nrms_mean"]
            row[f"{name}_kfold_nrms_std"] = summary["nrms_std"]
            fitted[name] = (result["paper"].model, ds)
        model, _ = fitted["batch"]
        _, causal_ds = fitted["causal"]
        _, batch_ds = fitted["batch"]
        row["batch_model_on_batch_windows_nrms"] = nrms(batch_ds.y, model.predict(batch_ds.X))
        row["batch_model_on_causal_windows_nrms"] = nrms(causal_ds.y, model.predict(causal_ds.X))
        row["revolutions"] = len(batch_ds)
        nrms_out[force] = row
    return {"lookahead": ahead, "nrms": nrms_out}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-filters", action="store_true", help="Leave out the filter comparison.")
    parser.add_argument("--runs", type=int, default=len(FAST_RUNS), help="90 km/h runs timed (≤ 5).")
    args = parser.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from tirelake.online.config import StreamConfig

    cpu = _pin_one_core()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-online-") as tmp, threadpool_limits(1):
        root = Path(tmp)
        t0 = time.perf_counter()
        sim, lake, table, models = _setup(root)
        setup_s = time.perf_counter() - t0
        config = StreamConfig.from_campaign(sim.campaign)
        runs = FAST_RUNS[: max(1, min(args.runs, len(FAST_RUNS)))]
        records = {run: _raw(sim, run) for run in runs}
        for rec in records.values():  # warm every cache (FFT plans, the filter design) once
            _throughput(rec, config, models.predictor, 0)
        emit, cpu_us, idle, ahead, bare, early, plain = [], [], [], [], [], [], []
        gc.collect()
        for rec in records.values():
            timed = _latencies(rec, config, models.predictor(trust=True))
            emit += timed["wall"]
            cpu_us += timed["cpu"]
            idle += timed["idle"]
            ahead += timed["ahead"]
            early += timed["early"]
            bare += _latencies(rec, config, None)["wall"]
            plain += _latencies(rec, config, models.predictor(trust=False))["cpu"]
            # a second round in the other order: a load that drifts over the run hits both alike
            plain += _latencies(rec, config, models.predictor(trust=False))["cpu"]
            cpu_us += _latencies(rec, config, models.predictor(trust=True))["cpu"]
        throughput = {}
        for chunk in CHUNKS:
            per_run = [_throughput(rec, config, models.predictor, chunk) for rec in records.values()]
            data_s = sum(r["data_s"] for r in per_run)
            wall = sum(r["wall_s"] for r in per_run)
            revs = sum(r["revolutions"] for r in per_run)
            throughput[str(chunk or "whole")] = {
                "chunk_samples": chunk or "whole recording",
                "samples_per_s": sum(r["data_s"] for r in per_run) * config.sample_rate_hz / wall,
                "revolutions_per_s": revs / wall,
                "real_time_factor": data_s / wall,
                "cpu_s": sum(r["cpu_s"] for r in per_run),
                "wall_s": wall,
            }
        onnx = _onnx_latency(models, root)
        filters = None if args.skip_filters else _filters(sim, lake, table, config)
        period_s = statistics.median(
            2 * np.pi / (e.omega_rad_s) for e in _stream_once(records[runs[0]], config, models) if e.usable
        )
    latency = _summary(emit)
    latency_cpu = _summary(cpu_us)
    figures = {
        "command": ".venv/bin/python -m benchmarks.bench_online",
        "data": f"smoke campaign (seed 7), runs {', '.join(runs)}; NNs fitted on its lake",
        "pinned_cpu": cpu,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "setup_s": setup_s,
        "latency_us": latency,
        "latency_cpu_us": latency_cpu,
        "latency_without_models_us": _summary(bare),
        "latency_cpu_without_trust_us": _summary(plain),
        "trust_latency": _trust_latency(latency_cpu, _summary(plain)),
        "idle_feed_call_us": _summary(idle),
        "early_step_cpu_us": _summary(early),
        "lookahead_ms": _summary(ahead),
        "revolution_period_90kph_s": period_s,
        "real_time_factor_per_revolution": period_s / (latency_cpu["median"] * 1e-6),
        "throughput": throughput,
        "nn_inference": onnx,
        "target_median_us": 200.0,
        "target_measure": "latency_cpu_us: CPU time of the completing feed call (wall time also counts "
        "the other processes of a shared machine)",
        "median_under_target": latency_cpu["median"] < 200.0,
        "filters": filters,
    }
    write_report("online", figures)


def _trust_latency(with_trust: dict[str, float], without: dict[str, float]) -> dict[str, Any]:
    """What the interval and the domain check add to the completing call (CPU time, same run)."""
    added = with_trust["median"] - without["median"]
    return {
        "median_with_us": with_trust["median"],
        "median_without_us": without["median"],
        "median_added_us": added,
        "ratio": with_trust["median"] / without["median"],
        "p90_added_us": with_trust["p90"] - without["p90"],
        "budget_added_us": 50.0,
        "within_budget": added <= 50.0,
    }


def _stream_once(rec, config, models):
    from tirelake.online.estimator import StreamingEstimator

    est = StreamingEstimator(config, models.predictor())
    out = est.feed(rec.ax, rec.ay, rec.az, rec.encoder, rec.index)
    return out + est.finish()


if __name__ == "__main__":
    main()
