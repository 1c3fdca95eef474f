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

While the calling thread runs Python beside the fits (``FitPool.caller_busy``: a training stage
writing, logging and registering the pairs already done — MLflow, skops, matplotlib, imports),
the interpreter hands the GIL over every 0.1 ms instead of every 5 ms
(``sys.setswitchinterval``; ``SWITCH_INTERVAL_S``). The NN's and RNN's fits release the GIL in
their kernels but take it back between calls (each epoch, each batch), and waited up to 5 ms
behind the calling thread each time. Measured on two cores, two RNN fits of the demo's Fy size
beside a calling thread busy half the time: 6.3 s at 5 ms, 3.9 s at 0.1 ms (NN, Fz:
4.4 → 2.9 s; benchmarks/bench_gil.py). Only then: fits that need the GIL often themselves
(forests on the demo's Fx, 300 revolutions; measured with 120 trees) handed it to each other
more cheaply at 5 ms (two side by side, calling thread idle: median of ten 0.82 s at 5 ms,
1.01 s at 0.1 ms; the synthetic Fx of bench_gil shows no difference either way). The switch interval
changes no number.

Jobs start in the order submitted, or — submitted inside ``held()`` — in the longest-first order of
the whole set (below); results come back as futures either way.

Longest first (``held``): a stage submits every fit of its (force, method) pairs before the first
starts, and the pool starts them by groups (a pair), the costliest group first and within a group
the costliest fit first, each group's ``aside`` work right after its fits. Submitted in the order
they were written (Fx, Fy, Fz), the stage ended on Fz's fit on every revolution, its largest,
alone on one core for 4 s (random forest) while the other idled; in this order it ends on the
smallest fits of the cheapest pair, and the calling thread finishes the pairs in the order they
started, each while the later ones fit.

``FitProgress`` says how many fits of how many are done, with elapsed and remaining time
estimated from the cost of the fits done (a fit's cost ~ its training inputs), for the progress
line of the CLI and the Prefect run's log.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable, Hashable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, TypeVar

from tirelake.models.base import pin_threads

T = TypeVar("T")

SWITCH_INTERVAL_S = 1e-4  # the GIL's hand-over interval while the calling thread is busy (module doc)
_SWITCH_LOCK = threading.Lock()
_SWITCH: dict[str, Any] = {"busy": 0, "saved": None}


def _short_switch(delta: int) -> None:
    """Count a busy calling thread in (+1) or out (-1): the first sets the short GIL interval, the
    last gives the interpreter back the one it had (pools may nest or run in several threads)."""
    with _SWITCH_LOCK:
        if delta > 0 and _SWITCH["busy"] == 0:
            _SWITCH["saved"] = sys.getswitchinterval()
            sys.setswitchinterval(min(_SWITCH["saved"], SWITCH_INTERVAL_S))
        _SWITCH["busy"] += delta
        if delta < 0 and _SWITCH["busy"] == 0:
            sys.setswitchinterval(_SWITCH["saved"])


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


@dataclass
class _Job:
    """A submission waiting in ``FitPool.held``: what to run, how, and the future it answers."""

    fn: Callable[..., Any]
    args: tuple[Any, ...]
    cost: float
    label: str
    safe: bool
    process: bool
    aside: bool
    future: Future = field(default_factory=Future)


class Held:
    """The submissions of one ``FitPool.held`` block, by group; ``order``: the groups' keys in the
    order their work started (set when the block ends)."""

    def __init__(self) -> None:
        self.jobs: dict[Hashable, list[_Job]] = {}
        self.key: Hashable = None
        self.order: list[Hashable] = []

    def group(self, key: Hashable) -> None:
        """What is submitted from now on belongs to group ``key`` (a pair): it starts with its group."""
        self.key = key

    def add(self, job: _Job) -> Future:
        self.jobs.setdefault(self.key, []).append(job)
        return job.future

    def futures(self, key: Hashable) -> list[Future]:
        """Every future of group ``key`` (its fits and its aside work)."""
        return [job.future for job in self.jobs.get(key, [])]

    def schedule(self) -> list[_Job]:
        """The costliest group first; in a group the costliest fit first, then its aside work."""

        def total(key: Hashable) -> float:
            return sum(job.cost for job in self.jobs[key] if not job.aside)

        self.order = sorted(self.jobs, key=lambda key: -total(key))  # stable: ties keep their order
        out: list[_Job] = []
        for key in self.order:
            jobs = self.jobs[key]
            out += sorted((j for j in jobs if not j.aside), key=lambda j: -j.cost)
            out += [j for j in jobs if j.aside]
        return out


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
        self._held: Held | None = None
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
        ``process=True`` runs it in a worker process (``fn`` and its arguments must pickle).
        Inside ``held()`` it waits for the end of the block, as does everything submitted there."""
        with self._lock:
            self._total += 1
            self._cost_total += cost
        job = _Job(fn, args, cost, label, safe, process, aside=False)
        if self._held is not None:
            return self._held.add(job)
        self._start(job)
        return job.future

    def aside(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Work beside the fits that is not a fit (the registered role's domain checks): queued in
        the same threads after what is already queued (inside ``held()``: after its group's fits),
        so a stage's last checks fill the core the last fit leaves idle; not counted in the
        progress (one worker: run now)."""
        job = _Job(fn, args, 0.0, "", True, False, aside=True)
        if self._held is not None:
            return self._held.add(job)
        self._start(job)
        return job.future

    @contextlib.contextmanager
    def caller_busy(self) -> Iterator[None]:
        """The calling thread runs Python beside the fits in this block: the GIL changes hands
        every ``SWITCH_INTERVAL_S`` meanwhile (module doc); one worker: nothing to hand over."""
        if self._executor is None:
            yield
            return
        _short_switch(+1)
        try:
            yield
        finally:
            _short_switch(-1)

    @contextlib.contextmanager
    def held(self) -> Iterator[Held]:
        """Submissions inside the block wait; at its end they start longest first (module doc).

        ``held.group(key)`` puts what follows in group ``key``; after the block, ``held.order``
        lists the groups in the order they started (finish them in that order). The results are
        those of any other order: every fit is seeded on its own. A block left by an exception
        starts nothing.
        """
        if self._held is not None:
            raise RuntimeError("FitPool.held: already holding")
        held = self._held = Held()
        try:
            yield held
        finally:
            self._held = None
        for job in held.schedule():
            self._start(job)

    def _start(self, job: _Job) -> None:
        """Run a job now (one worker, or not ``safe``), in a worker process, or in the threads."""
        future = job.future
        if job.aside:
            if self._executor is None:
                _settle(future, job.fn, job.args)
            else:
                self._executor.submit(_settle, future, job.fn, job.args)
            return
        if self._executor is None or not job.safe:
            _settle(future, self._run, (job.fn, job.args, job.cost, job.label))
        elif job.process:
            done = self._process_pool().submit(job.fn, *job.args)
            done.add_done_callback(lambda d: self._answer(d, future, job.cost, job.label))
        else:
            self._executor.submit(_settle, future, self._run, (job.fn, job.args, job.cost, job.label))

    def _answer(self, done: Future, future: Future, cost: float, label: str) -> None:
        """A worker process's result, passed on to the job's future once counted as done."""
        self._finished(cost, label)
        if done.cancelled():
            future.cancel()
        elif done.exception() is not None:
            future.set_exception(done.exception())
        else:
            future.set_result(done.result())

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


def _settle(future: Future, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    """``fn(*args)`` into ``future``: its result, or the exception, as ``future.result()`` gives it."""
    if not future.set_running_or_notify_cancel():
        return
    try:
        future.set_result(fn(*args))
    except BaseException as exc:
        future.set_exception(exc)


_WORKER_LIMITS: list[Any] = []  # a worker process's thread limits, kept for its lifetime


def _one_thread() -> None:
    """A worker process's start: one BLAS / OpenMP / torch thread per fit, as in the pool's threads."""
    from threadpoolctl import threadpool_limits

    _WORKER_LIMITS.append(threadpool_limits(limits=1))
    pin_threads(+1)


def pool_or_inline(pool: FitPool | None) -> FitPool:
    """The pool to submit to: the one given, or a one-worker pool running fits as they come."""
    return pool if pool is not None else FitPool(1)


__all__ = [
    "SWITCH_INTERVAL_S",
    "FitPool",
    "FitProgress",
    "Held",
    "clock",
    "default_workers",
    "every",
    "pool_or_inline",
]
