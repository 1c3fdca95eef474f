"""The fit pool: side-by-side fits give exactly the one-at-a-time results, and say how far they are."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest

from tirelake.models import build_dataset, dataset_for, evaluate, make_estimator
from tirelake.models.base import ForceEstimator, threads_pinned
from tirelake.models.fitting import SWITCH_INTERVAL_S, FitPool, FitProgress, clock, default_workers, every
from tirelake.models.protocols import submit_protocols
from tirelake.models.registered import train_registered

SMALL = {"nn": {"max_epochs": 300}, "rf": {"n_estimators": 12}, "gbm": {"max_iter": 40}, "physics": {}}


@pytest.fixture(scope="module")
def fz(tiny_table):
    return build_dataset(tiny_table, "Fz")


def _fold_values(results):
    return {
        name: [(f.test_nrms, f.estimated.tobytes(), f.train_index.tobytes()) for f in r.folds]
        for name, r in results.items()
    }


@pytest.mark.parametrize("method", list(SMALL))
def test_two_workers_give_the_one_worker_results_bit_for_bit(tiny_table, method):
    ds = dataset_for(tiny_table, "Fz", method)
    est = make_estimator(method, SMALL[method], dataset=ds)
    options = {"kfold": {"n_splits": 4}, "grouped": {"n_splits": 4}}
    alone = evaluate(ds, est, options=options)
    with FitPool(2) as pool:
        side_by_side = evaluate(ds, est, options=options, pool=pool)
    assert _fold_values(side_by_side) == _fold_values(alone)
    assert side_by_side["paper"].model is not None
    np.testing.assert_array_equal(
        side_by_side["paper"].model.predict(ds.X[:20]), alone["paper"].model.predict(ds.X[:20])
    )


def test_the_registered_role_is_the_same_in_a_pool(fz):
    est = make_estimator("nn", SMALL["nn"], dataset=fz)
    alone = train_registered(fz, est, n_splits=4)
    with FitPool(2) as pool:
        pooled = train_registered(fz, est, n_splits=4, pool=pool)
    assert _fold_values(pooled.results) == _fold_values(alone.results)
    assert pooled.interval.half_width_n == alone.interval.half_width_n
    assert pooled.coverage["grouped"].coverage == alone.coverage["grouped"].coverage


class _Recorder(ForceEstimator):
    """Predicts the mean and records the thread that fitted it (and whether threads were pinned)."""

    method = "recorder"
    seen: list[tuple[str, bool]] = []  # noqa: RUF012 (a test's shared log)

    def __init__(self, safe: bool = True):
        self.safe = safe

    @property
    def parallel_safe(self) -> bool:
        return self.safe

    def _fit_scaled(self, X, y, X_val, y_val):
        _Recorder.seen.append((threading.current_thread().name, threads_pinned()))
        self.mean_ = float(np.mean(y))

    def _predict_scaled(self, X):
        return np.full(X.shape[0], self.mean_)


def test_fits_run_in_pool_threads_pinned_and_unsafe_ones_in_the_caller(fz):
    _Recorder.seen = []
    with FitPool(2) as pool:
        evaluate(fz, _Recorder(), ("kfold",), {"kfold": {"n_splits": 4}}, pool=pool)
        evaluate(fz, _Recorder(safe=False), ("kfold",), {"kfold": {"n_splits": 4}}, pool=pool)
    safe, unsafe = _Recorder.seen[:4], _Recorder.seen[4:]
    assert all(name.startswith("fit") and pinned for name, pinned in safe)
    assert all(name == threading.current_thread().name for name, _ in unsafe)
    assert not threads_pinned()  # closed: the estimators' own thread settings apply again


def test_a_busy_caller_hands_the_gil_over_often_and_gives_the_interval_back():
    before = sys.getswitchinterval()
    assert before > SWITCH_INTERVAL_S  # Python's default, 5 ms
    with FitPool(1) as alone, alone.caller_busy():
        assert sys.getswitchinterval() == before  # fits in the caller: nothing to hand over
    with FitPool(2) as pool:
        assert sys.getswitchinterval() == before  # the caller waiting: fits hand it over at 5 ms
        with pool.caller_busy():
            assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)
            with FitPool(2) as inner, inner.caller_busy():  # a pool inside (a flow's task)
                assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)
            assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)  # the outer still busy
        assert sys.getswitchinterval() == before
        with pytest.raises(RuntimeError), pool.caller_busy():
            raise RuntimeError("writing a pair's outputs failed")
        assert sys.getswitchinterval() == before


def test_progress_counts_every_fit_and_ends_with_nothing_left(fz):
    seen: list[FitProgress] = []
    with FitPool(2, seen.append) as pool:
        evaluate(fz, _Recorder(), ("paper", "kfold", "lodo"), {"kfold": {"n_splits": 5}}, pool=pool)
    total = 1 + 5 + fz.n_days
    assert sorted(p.done for p in seen) == list(range(1, total + 1))
    assert all(p.done <= p.total <= total for p in seen)  # the total grows while fits are queued
    last = max(seen, key=lambda p: p.done)
    assert last.total == total and last.remaining_s == 0.0 and last.elapsed_s > 0
    assert last.line().startswith(f"fits {total} of {total}, ")
    assert any("kfold fold" in p.label for p in seen)


def test_an_error_in_a_fit_reaches_the_caller(fz):
    class _Broken(_Recorder):
        def _fit_scaled(self, X, y, X_val, y_val):
            raise ValueError("broken fit")

    with FitPool(2) as pool, pytest.raises(ValueError, match="broken fit"):
        evaluate(fz, _Broken(), ("kfold",), {"kfold": {"n_splits": 3}}, pool=pool)
    assert not threads_pinned()


def test_every_throttles_but_always_reports_the_last():
    calls: list[int] = []
    report = every(3600.0, lambda p: calls.append(p.done))
    for done in range(1, 6):
        report(FitProgress(done, 5, 1.0, 1.0))
    assert calls == [1, 5]


def test_clock_and_default_workers():
    assert clock(5) == "0:05" and clock(125.4) == "2:05" and clock(3725) == "1:02:05"
    assert default_workers(3) == 3 and default_workers(0) >= 1 and default_workers(None) >= 1


class _ProcessRecorder(_Recorder):
    """Fitted in a pool's worker processes: records the process it was fitted in."""

    parallel_processes = True

    def _fit_scaled(self, X, y, X_val, y_val):
        import os

        self.pid_ = os.getpid()
        self.pinned_ = threads_pinned()
        self.mean_ = float(np.mean(y))


def test_estimators_that_hold_the_gil_are_fitted_in_worker_processes(fz):
    import os

    seen: list[FitProgress] = []
    with FitPool(2, seen.append) as pool:
        results = evaluate(fz, _ProcessRecorder(), ("paper", "kfold"), {"kfold": {"n_splits": 4}}, pool=pool)
    model = results["paper"].model
    assert model.pid_ != os.getpid() and model.pinned_  # one thread per fit there too
    assert max(p.done for p in seen) == 5 and len(results["kfold"].folds) == 4
    alone = evaluate(fz, _ProcessRecorder(), ("paper", "kfold"), {"kfold": {"n_splits": 4}})
    assert alone["paper"].model.pid_ == os.getpid()
    assert _fold_values(alone) == _fold_values(results)


def test_a_failing_progress_report_never_fails_a_fit(fz):
    def broken(progress: FitProgress) -> None:
        raise RuntimeError("the log is gone")

    with FitPool(2, broken) as pool:
        result = evaluate(fz, _Recorder(), ("kfold",), {"kfold": {"n_splits": 3}}, pool=pool)
    assert len(result["kfold"].folds) == 3


def test_held_starts_the_costliest_group_first_and_its_costliest_fit_first():
    """One worker runs jobs as they start, so the log is the start order: groups by their total cost
    (b: 9 before a: 6 before c: 1), fits by their cost inside a group, its aside work after them."""
    log: list[str] = []
    with FitPool(1) as pool:
        with pool.held() as held:
            futures = {}
            for group, costs in (("a", (1.0, 5.0)), ("b", (4.0, 5.0)), ("c", (1.0,))):
                held.group(group)
                for i, cost in enumerate(costs):
                    name = f"{group}{i}"
                    futures[name] = pool.submit(lambda n=name: log.append(n) or n, cost=cost)
                futures[f"{group}-aside"] = pool.aside(lambda n=f"{group}-aside": log.append(n) or n)
            assert log == []  # nothing starts inside the block
        assert held.order == ["b", "a", "c"]
    assert log == ["b1", "b0", "b-aside", "a1", "a0", "a-aside", "c0", "c-aside"]
    assert {name: f.result() for name, f in futures.items()} == {name: name for name in futures}


def test_held_fits_in_threads_give_the_results_of_fits_submitted_one_by_one(fz):
    est = make_estimator("nn", SMALL["nn"], dataset=fz)
    options = {"kfold": {"n_splits": 4}, "grouped": {"n_splits": 4}}
    alone = evaluate(fz, est, ("paper", "kfold", "grouped"), options)
    seen: list[FitProgress] = []
    with FitPool(2, seen.append) as pool:
        with pool.held():
            pending = submit_protocols(fz, est, ("paper", "kfold", "grouped"), options, pool)
        held = {name: p.result() for name, p in pending.items()}
    for name, result in alone.items():
        assert [f.test_nrms for f in held[name].folds] == [f.test_nrms for f in result.folds]
    assert seen[-1].done == seen[-1].total == 9


def test_held_left_by_an_error_starts_nothing_and_the_errors_of_fits_still_arrive():
    ran: list[int] = []
    with FitPool(2) as pool:
        with pytest.raises(KeyError), pool.held():
            pool.submit(lambda: ran.append(1), cost=1.0)
            raise KeyError("a dataset that cannot be built")
        with pool.held():
            broken = pool.submit(lambda: 1 / 0, cost=2.0)
            fine = pool.submit(lambda: 7, cost=1.0)
        assert fine.result() == 7
        with pytest.raises(ZeroDivisionError):
            broken.result()
    assert ran == []
