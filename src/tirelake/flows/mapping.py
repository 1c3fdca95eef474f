"""A step's ``RunMap`` made of a Prefect task: each run a task run of the flow's task runner.

The steps (``tirelake.steps``) take a run map that decides where each run is computed; a flow
hands them this one, so every run is a task run in the UI, on the flow's threads or on the
pipeline's Dask cluster. The context is passed ``unmapped`` and not ``quote``d: a quoted argument
reaches a Dask worker as a bare tuple (the context pickles; a session with its lock stays in the flow).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

from prefect.futures import as_completed
from prefect.utilities.annotations import unmapped

from tirelake.steps import RunMap


def task_map(run_task: Any) -> RunMap:
    """``run_task(job, ctx=…)`` mapped over the jobs; the results in the order they finish."""

    def run_map(jobs: Sequence[Any], ctx: Any) -> Iterator[Any]:
        for future in as_completed(run_task.map(jobs, ctx=unmapped(ctx))):
            yield future.result()

    return run_map


__all__ = ["task_map"]
