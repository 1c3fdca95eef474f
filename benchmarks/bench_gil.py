"""Fits in a ``FitPool``'s threads while the calling thread runs Python: the GIL's switch interval.

Why: a training stage fits in two threads while its calling thread writes, logs and registers the
pairs already done (MLflow, skops, matplotlib: Python, holding the GIL). The NN's and RNN's
kernels release the GIL but take it back between calls (every epoch, every batch); at Python's
default switch interval a fit waiting for it waits up to 5 ms each time. While the calling
thread works, ``FitPool.caller_busy`` sets ``models.fitting.SWITCH_INTERVAL_S``; while it only
waits, the default stays, because fits that need the GIL often themselves (small forests) hand
it to each other more cheaply at 5 ms. This measures both sides.

Protocol, in one process: two fits of one (force, method) in a two-worker pool, the calling
thread either idle (waiting on the futures) or busy in a Python loop half of the time (50 ms
cycles), at the default interval (5 ms) and at the short one. Each case ``--repeat`` times,
interleaved, best wall time kept; reported as ratios to the idle case at 5 ms. Data: the
synthetic paper-sized table (``tirelake.models.synthetic``), the first ``--rows`` revolutions:
the RNN on Fy and the NN on Fz (kernels that release the GIL), the forest on Fx (352
revolutions: its Python between trees holds the GIL).

    .venv/bin/python -m benchmarks.bench_gil [--repeat 2] [--rows 3000]

Writes reports/bench/gil.json.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from typing import Any

import numpy as np
from sklearn.base import clone

from benchmarks.common import write_report
from tirelake.models import dataset_for, make_estimator
from tirelake.models.fitting import SWITCH_INTERVAL_S, FitPool
from tirelake.models.synthetic import synthetic_revolutions

CASES = (("idle, 5 ms", False, False), ("idle, short", False, True), ("busy, 5 ms", True, False),
         ("busy, short", True, True))  # fmt: skip


def _two_fits(estimator: Any, X: np.ndarray, y: np.ndarray, busy: bool, short: bool) -> float:
    """Wall time of two fits side by side; the caller busy half the time or idle."""
    halves = np.array_split(np.arange(len(y)), 2)
    with FitPool(2) as pool, pool.caller_busy() if short else contextlib.nullcontext():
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
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--rows", type=int, default=3000)
    args = parser.parse_args()
    table = synthetic_revolutions("paper", seed=0)
    figures: dict[str, Any] = {"switch_interval_s": SWITCH_INTERVAL_S, "cases": {}}
    for force, method in (("Fy", "rnn"), ("Fz", "nn"), ("Fx", "rf")):
        ds = dataset_for(table, force, method)
        estimator = make_estimator(method, {}, dataset=ds)
        X, y = ds.X[: args.rows], ds.y[: args.rows]
        clone(estimator).fit(X[:300], y[:300])  # the kernels compiled or loaded before timing
        best = {name: float("inf") for name, _, _ in CASES}
        for _ in range(args.repeat):
            for name, busy, short in CASES:
                best[name] = min(best[name], _two_fits(estimator, X, y, busy, short))
        idle = best["idle, 5 ms"]
        figures["cases"][f"{force}-{method}"] = {
            "rows": len(y),
            "seconds": best,
            "over_idle_at_5_ms": {name: best[name] / idle for name in best},
            "busy_caller_5_ms_over_short": best["busy, 5 ms"] / best["busy, short"],
            "idle_caller_5_ms_over_short": best["idle, 5 ms"] / best["idle, short"],
        }
    write_report("gil", figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
