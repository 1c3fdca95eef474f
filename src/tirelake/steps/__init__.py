"""The pipeline's steps: one module per DVC stage, the one function its three front doors call.

``tirelake <command>`` (and so the DVC stage of the same name), the Prefect task or flow of
``tirelake.flows`` and a notebook all call the same step function, which does that step's I/O
(lake, files, MLflow through ``tirelake.tracking``) around the pure core (``rig``, ``lake``,
``ingest``, ``features``, ``models``, ``online``, ``report``). A step knows nothing of Prefect: where
a step works run by run, the caller may hand it a ``RunMap`` that decides where each run is
computed (threads by default; a flow passes one that maps a Prefect task, so each run is a task
run in the UI, on threads or a Dask cluster).

Modules: ``simulate``, ``ingest``, ``featurize``, ``train``, ``calibration_effect``, ``report``,
``estimate`` (the DVC stages and the online one), and ``online_table`` (training on windows the
stream filtered).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import Any, TypeVar

J = TypeVar("J")
R = TypeVar("R")

# ``run_map(jobs, context)``: each job's result, in the order they finish. The per-run function
# is the step's; the map decides only where it runs (``in_threads``, or a flow's Prefect task).
RunMap = Callable[[Sequence[Any], Any], Iterable[Any]]


def worker_count(requested: int | None) -> int:
    """Threads for a run-by-run step: the number asked for, 0 or None = one per core."""
    return requested if requested and requested > 0 else (os.cpu_count() or 1)


def in_threads(fn: Callable[[J, Any], R], workers: int | None = None, prefix: str = "step") -> RunMap:
    """A ``RunMap`` computing ``fn(job, context)`` in ``workers`` threads (reading, hashing,
    Parquet coding and the features' kernels release the GIL)."""

    def run_map(jobs: Sequence[J], context: Any) -> Iterator[R]:
        n = max(1, min(worker_count(workers), len(jobs) or 1))
        with ThreadPoolExecutor(max_workers=n, thread_name_prefix=prefix) as pool:
            futures = [pool.submit(fn, job, context) for job in jobs]
            for future in as_completed(futures):
                yield future.result()

    return run_map


__all__ = ["RunMap", "in_threads", "worker_count"]
