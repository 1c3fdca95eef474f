"""Fits side by side on every core: the pool a training stage hands its folds to, and its progress.

A training stage is a few hundred independent fits (every fold of four protocols, both roles,
three forces). One at a time they left the second core of the lab machine idle. ``FitPool``
runs them in ``workers`` threads. Threads, not processes: the heavy part of every method runs
outside the GIL (the NN's and RNN's numba kernels are ``nogil``, BLAS, scikit-learn's tree
builders, OpenMP), a thread starts in microseconds where a process would import scikit-learn
and torch again (2–3 s each), and the datasets are shared, not copied. Measured on two cores,
four fits of the demo's Fz paper-split size in two threads against one after the other: NN 1.8×,
RF 1.9×, GBM 1.2× (its tree grower is partly Python: it gets processes, below).

Same outputs whatever the number of workers or the order fits finish in:

* every fit draws its randomness from its own seeded generator (its ``random_state``), and the
  folds are drawn before any fit starts, in the order the protocols always drew them;
* while a multi-worker pool is open, BLAS, OpenMP and torch run one thread per fit, set once for
  the process (``base.threads_pinned``), as the estimators' own one-thread defaults do when fits
  run one at a time;
* an estimator that is not safe to run beside another (``parallel_safe`` False: the RNN's torch
  engine seeds torch's process-wide generator) is fitted in the calling thread, one at a time;
* an estimator whose fit holds the GIL much of the time (``parallel_processes``: scikit-learn's
  histogram boosting grows its trees node by node in Python, 1.2x on two threads) is fitted in
  ``workers`` worker processes instead (forkserver, one thread each), its dataset pickled to them.

Jobs start in the order submitted (submit the costliest first), results come back as futures.
``FitProgress`` says how many fits of how many are done, with elapsed and remaining time
estimated from the cost of the fits done (a fit's cost ~ its training inputs), for the progress
line of the CLI and the Prefect run's log.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar

from tirelake.models.base import pin_threads

T = TypeVar("T")


@dataclass(frozen=True)
class FitProgress:
    """Where a pool is: fits done of those submitted, and the time spent and (estimated) left."""

    done: int
    total: int
    elapsed_s: float
    remaining_s: float | None  # None until the first fit is done
    label: str = ""  # the fit that just finished, e.g. "Fz-rnn grouped fold 3"

    def line(self, what: str = "fits") -> str:
        """``fit 12 of 101, 0:42 elapsed, about 1:30 left`` (plain text for logs)."""
        left = "" if self.remaining_s is None else f", about {clock(self.remaining_s)} left"
        return f"{what} {self.done} of {self.total}, {clock(self.elapsed_s)} elapsed{left}"


def clock(seconds: float) -> str:
    """Seconds as m:ss (or h:mm:ss)."""
    seconds = max(0, round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def every(seconds: float, callback: Callable[[FitProgress], None]) -> Callable[[FitProgress], None]:
    """``callback`` at most once per ``seconds`` (and always for the last fit): progress for a log."""
    lock = threading.Lock()
    last = [float("-inf")]

    def report(progress: FitProgress) -> None:
        with lock:
            now = time.monotonic()
            if now - last[0] < seconds and progress.done < progress.total:
                return
            last[0] = now
        callback(progress)

    return report


def default_workers(requested: int | None = 0) -> int:
    """``0`` or ``None``: one worker per core this process may use; otherwise the number asked."""
    if requested:
        return max(1, int(requested))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class FitPool:
    """Runs fit jobs in ``workers`` threads, or worker processes for ``process=True`` jobs
    (1 worker: every job in the calling thread, at submission).

    ``on_progress`` is called (one call at a time) after each fit; an error in it is dropped:
    progress is for people and never fails a fit. Use as a context manager, or call ``close`` to
    wait for every job and release the threads and processes.
    """

    def __init__(self, workers: int = 1, on_progress: Callable[[FitProgress], None] | None = None):
        self.workers = max(1, int(workers))
        self.on_progress = on_progress
        self._lock = threading.Lock()
        self._done = self._total = 0
        self._cost_done = self._cost_total = 0.0
        self._started = time.perf_counter()
        self._executor: ThreadPoolExecutor | None = None
        self._processes: ProcessPoolExecutor | None = None
        if self.workers > 1:
            from threadpoolctl import threadpool_limits

            self._limits = threadpool_limits(limits=1)  # BLAS and OpenMP: one thread per fit
            pin_threads(+1)
            self._executor = ThreadPoolExecutor(self.workers, thread_name_prefix="fit")

    def submit(
        self,
        fn: Callable[..., T],
        *args: Any,
        cost: float = 1.0,
        label: str = "",
        safe: bool = True,
        process: bool = False,
    ) -> Future[T]:
        """Queue ``fn(*args)``; ``safe=False`` runs it now, in this thread (see the module doc);
        ``process=True`` runs it in a worker process (``fn`` and its arguments must pickle)."""
        with self._lock:
            self._total += 1
            self._cost_total += cost
        if self._executor is None or not safe:
            future: Future[T] = Future()
            try:
                future.set_result(self._run(fn, args, cost, label))
            except BaseException as exc:  # delivered by future.result(), as from a thread
                future.set_exception(exc)
            return future
        if process:
            done = self._process_pool().submit(fn, *args)
            done.add_done_callback(lambda _: self._finished(cost, label))
            return done
        return self._executor.submit(self._run, fn, args, cost, label)

    def aside(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Work beside the fits that is not a fit (the registered role's domain checks): queued in
        the same threads after what is already queued — so a stage's last checks fill the core the
        last fit leaves idle — and not counted in the progress (one worker: run now)."""
        if self._executor is None:
            future: Future[T] = Future()
            try:
                future.set_result(fn(*args))
            except BaseException as exc:
                future.set_exception(exc)
            return future
        return self._executor.submit(fn, *args)

    def _process_pool(self) -> ProcessPoolExecutor:
        """Worker processes, started on first use (forkserver: not a fork of this threaded process)."""
        if self._processes is None:
            import multiprocessing

            self._processes = ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("forkserver"), initializer=_one_thread
            )
        return self._processes

    def _run(self, fn: Callable[..., T], args: tuple[Any, ...], cost: float, label: str) -> T:
        try:
            return fn(*args)
        finally:
            self._finished(cost, label)

    def _finished(self, cost: float, label: str) -> None:
        with self._lock:
            self._done += 1
            self._cost_done += cost
            elapsed = time.perf_counter() - self._started
            remaining = None
            if self._cost_done > 0:
                remaining = elapsed * max(0.0, self._cost_total - self._cost_done) / self._cost_done
            progress = FitProgress(self._done, self._total, elapsed, remaining, label)
            if self.on_progress is not None:
                with contextlib.suppress(Exception):
                    self.on_progress(progress)

    def close(self) -> None:
        if self._processes is not None:
            self._processes.shutdown(wait=True)
            self._processes = None
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
            pin_threads(-1)
            self._limits.restore_original_limits()

    def __enter__(self) -> FitPool:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is not None:
            for executor in (self._processes, self._executor):
                if executor is not None:
                    executor.shutdown(wait=True, cancel_futures=True)
        self.close()


_WORKER_LIMITS: list[Any] = []  # a worker process's thread limits, kept for its lifetime


def _one_thread() -> None:
    """A worker process's start: one BLAS / OpenMP / torch thread per fit, as in the pool's threads."""
    from threadpoolctl import threadpool_limits

    _WORKER_LIMITS.append(threadpool_limits(limits=1))
    pin_threads(+1)


def pool_or_inline(pool: FitPool | None) -> FitPool:
    """The pool to submit to: the one given, or a one-worker pool running fits as they come."""
    return pool if pool is not None else FitPool(1)


__all__ = ["FitPool", "FitProgress", "clock", "default_workers", "every", "pool_or_inline"]
