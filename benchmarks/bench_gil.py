"""Fits in a ``FitPool``'s threads while the calling thread runs Python: the GIL's switch interval.

Why: a training stage fits in two threads while its calling thread writes, logs and registers the
pairs already done (MLflow, skops, matplotlib: Python, holding the GIL). The NN's and RNN's
kernels release the GIL but take it back between calls (every epoch, every batch); at Python's
default switch interval a fit waiting for it waits up to 5 ms each time. ``FitPool`` sets
``models.fitting.SWITCH_INTERVAL_S`` while it is open; this measures what that changes.

Protocol, in one process: two fits of one (force, method) in a two-worker pool, the calling
thread either idle (waiting on the futures) or busy in a Python loop half of the time (50 ms
cycles), at the default interval (5 ms) and at the pool's. Each case ``--repeat`` times,
interleaved, best wall time kept; reported as ratios to the idle case. Data: the synthetic
paper-sized table (``tirelake.models.synthetic``), the first ``--rows`` revolutions.

    .venv/bin/python -m benchmarks.bench_gil [--repeat 2] [--rows 3000]

Writes reports/bench/gil.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np
from sklearn.base import clone

from benchmarks.common import write_report
from tirelake.models import dataset_for, make_estimator
from tirelake.models.fitting import SWITCH_INTERVAL_S, FitPool
from tirelake.models.synthetic import synthetic_revolutions

CASES = (("idle", None), ("busy, 5 ms", 0.005), ("busy, pool's interval", SWITCH_INTERVAL_S))


def _two_fits(estimator: Any, X: np.ndarray, y: np.ndarray, busy: bool, interval: float | None) -> float:
    """Wall time of two fits side by side; the caller busy half the time or idle."""
    halves = np.array_split(np.arange(len(y)), 2)
    with FitPool(2) as pool:
        if interval is not None:
            sys.setswitchinterval(interval)  # the pool's own setting, overridden for this case
        start = time.perf_counter()
        futures = [pool.submit(clone(estimator).fit, X[rows], y[rows]) for rows in halves]
        while busy and not all(f.done() for f in futures):
            spin = time.perf_counter()
            while time.perf_counter() - spin < 0.025:
                pass
            time.sleep(0.025)
        for future in futures:
            future.result()
        return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--rows", type=int, default=3000)
    args = parser.parse_args()
    table = synthetic_revolutions("paper", seed=0)
    figures: dict[str, Any] = {"switch_interval_s": SWITCH_INTERVAL_S, "cases": {}}
    for force, method in (("Fy", "rnn"), ("Fz", "nn")):
        ds = dataset_for(table, force, method)
        estimator = make_estimator(method, {}, dataset=ds)
        X, y = ds.X[: args.rows], ds.y[: args.rows]
        clone(estimator).fit(X[:300], y[:300])  # the kernels compiled or loaded before timing
        best = {name: float("inf") for name, _ in CASES}
        for _ in range(args.repeat):
            for name, interval in CASES:
                busy = name != "idle"
                best[name] = min(best[name], _two_fits(estimator, X, y, busy, interval))
        idle = best["idle"]
        figures["cases"][f"{force}-{method}"] = {
            "rows": len(y),
            "seconds": best,
            "busy_over_idle": {name: best[name] / idle for name in best},
            "default_over_pool_interval": best["busy, 5 ms"] / best["busy, pool's interval"],
        }
    write_report("gil", figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
