"""Evaluation protocols: how honest is a force estimate, on revolutions, runs or days never seen?

* ``paper``: the paper's random 70 / 15 / 15 split of revolutions; test NRMS, and the
  validation NRMS on the 15 % validation split that also early-stops the networks.
* ``kfold``: the paper's 10-fold cross-validation over revolutions (min / mean / max NRMS, the
  box plot of its Figure 17).
* ``grouped``: 10-fold cross-validation holding out *whole runs* (scikit-learn's GroupKFold).
  Neighbouring revolutions of one run are nearly identical, so a random split puts near-copies of
  each test revolution in the training set; this protocol measures a run the model never saw.
  With fewer runs than folds (the paper's Fx set has 4 driving runs) the number of folds is
  reduced to the number of runs (leave one run out) and the result says so in ``note``;
  ``few_groups="error"`` refuses instead. Fewer than two runs is always an error.
* ``lodo``: leave one test day out (the sensor is re-glued between days, so a day brings a new
  mounting tilt and gain).

Every fold trains a fresh clone of the estimator. Validation data for early stopping comes from
the fold's training part only: random revolutions for ``kfold``; whole runs of the training
part for ``grouped`` and ``lodo`` (so early stopping is not fooled by near-copies either), or
random revolutions when the training part has fewer than five runs (said in the fold's
``note``). All methods get the same training rows, whether they use the validation split or
not, so their numbers compare like for like, as in the paper ("the same training and testing
data").

NRMS of a fold is normalised by max|F| of that fold's own test set (the paper's definition, see
``metrics``). Results are plain objects: numbers, index arrays and predictions; the tracking shell
turns them into MLflow metrics (``ProtocolResult.metrics``) and plots (``ProtocolResult.predictions``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import polars as pl
from sklearn.base import clone

from tirelake.errors import BadInputError
from tirelake.models.base import ForceEstimator
from tirelake.models.dataset import ForceDataset
from tirelake.models.fitting import FitPool, pool_or_inline
from tirelake.models.metrics import nrms, rmse

PROTOCOL_NAMES = ("paper", "kfold", "grouped", "lodo")
# Below this many runs in a fold's training part, holding a whole run out for validation would
# take a third or more of the training data (and maybe a whole speed): random revolutions instead.
MIN_RUNS_FOR_RUN_VALIDATION = 5


@dataclass
class FoldResult:
    """One train / (validation) / test round."""

    fold: int
    held_out: str  # what the test set is: "random 15 %", "runs …", "day 2019-06-11"
    train_index: np.ndarray
    val_index: np.ndarray
    test_index: np.ndarray
    test_nrms: float
    test_rmse: float
    val_nrms: float | None
    val_rmse: float | None
    train_seconds: float  # wall time of fit
    measured: np.ndarray  # test labels, N
    estimated: np.ndarray  # test predictions, N
    n_epochs: int | None = None
    note: str = ""
    train_cpu_seconds: float | None = None  # the process's CPU time of fit (not inflated by other jobs)

    @property
    def n_train(self) -> int:
        return int(self.train_index.size)

    @property
    def n_val(self) -> int:
        return int(self.val_index.size)

    @property
    def n_test(self) -> int:
        return int(self.test_index.size)


@dataclass
class ProtocolResult:
    """All folds of one protocol for one (force, method); ``model`` is the paper split's fitted estimator."""

    protocol: str
    force: str
    method: str
    folds: list[FoldResult]
    n_splits_requested: int
    note: str = ""
    model: ForceEstimator | None = field(default=None, repr=False)

    @property
    def nrms_values(self) -> np.ndarray:
        return np.array([f.test_nrms for f in self.folds])

    @property
    def available(self) -> bool:
        """False for a protocol the data cannot run (its ``note`` says why): no fold, NaN numbers."""
        return bool(self.folds)

    def summary(self) -> dict[str, float]:
        """NRMS min / mean / max / std over folds (one fold: all equal), RMSE mean, time and sizes;
        NaN (and no folds) for a protocol the data cannot run."""
        if not self.folds:
            keys = ("nrms_min", "nrms_mean", "nrms_max", "nrms_std", "rmse_mean_n", "val_nrms_mean")
            keys += ("train_seconds_total", "train_seconds_mean", "n_train_mean", "n_test_mean")
            return {k: float("nan") for k in keys} | {"n_folds": 0.0}
        v = self.nrms_values
        r = np.array([f.test_rmse for f in self.folds])
        vals = [f.val_nrms for f in self.folds if f.val_nrms is not None]
        return {
            "nrms_min": float(v.min()),
            "nrms_mean": float(v.mean()),
            "nrms_max": float(v.max()),
            "nrms_std": float(v.std()),
            "rmse_mean_n": float(r.mean()),
            "val_nrms_mean": float(np.mean(vals)) if vals else float("nan"),
            "train_seconds_total": float(sum(f.train_seconds for f in self.folds)),
            "train_seconds_mean": float(np.mean([f.train_seconds for f in self.folds])),
            "n_folds": float(len(self.folds)),
            "n_train_mean": float(np.mean([f.n_train for f in self.folds])),
            "n_test_mean": float(np.mean([f.n_test for f in self.folds])),
        }

    def metrics(self) -> dict[str, float]:
        """Flat ``<protocol>/<name>`` numbers for a tracking server (NaN-free)."""
        out = {f"{self.protocol}/{k}": v for k, v in self.summary().items() if np.isfinite(v)}
        if self.protocol == "paper":
            f = self.folds[0]
            out |= {
                "paper/test_nrms": f.test_nrms,
                "paper/test_rmse_n": f.test_rmse,
                "paper/train_seconds": f.train_seconds,
                "paper/n_train": float(f.n_train),
                "paper/n_val": float(f.n_val),
                "paper/n_test": float(f.n_test),
            }
            if f.val_nrms is not None and f.val_rmse is not None:
                out |= {"paper/val_nrms": f.val_nrms, "paper/val_rmse_n": f.val_rmse}
        return out

    def predictions(self, dataset: ForceDataset) -> pl.DataFrame:
        """Every test prediction with its revolution's keys, for measured-vs-estimated and residual plots."""
        if not self.folds:  # none: the same columns, no row
            return dataset.keys.head(0).with_columns(
                pl.lit(0).alias("fold"),
                pl.lit(0.0).alias("measured_n"),
                pl.lit(0.0).alias("estimated_n"),
                pl.lit(0.0).alias("residual_n"),
            )
        frames = []
        for f in self.folds:
            frames.append(
                dataset.keys[f.test_index].with_columns(
                    pl.lit(f.fold).alias("fold"),
                    pl.Series("measured_n", f.measured),
                    pl.Series("estimated_n", f.estimated),
                )
            )
        return pl.concat(frames).with_columns(
            (pl.col("estimated_n") - pl.col("measured_n")).alias("residual_n")
        )


@dataclass(frozen=True)
class FoldPlan:
    """One fold drawn, not yet fitted: which revolutions train, validate and test."""

    fold: int
    held_out: str
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    note: str = ""


@dataclass
class ProtocolPlan:
    """Every fold of one protocol, drawn before any is fitted (so the fits can run in any order)."""

    protocol: str
    folds: list[FoldPlan]
    n_splits_requested: int
    note: str = ""
    keep_model: bool = False  # the paper split keeps its fitted estimator


def _fit_fold(
    dataset: ForceDataset, estimator: ForceEstimator, plan: FoldPlan
) -> tuple[FoldResult, ForceEstimator]:
    """Fit a fresh clone on the fold's training part; predict its test (and validation) part."""
    train, val, test = plan.train, plan.val, plan.test
    if train.size == 0 or test.size == 0:
        raise BadInputError(
            f"campaign {dataset.campaign!r}, {dataset.force}: fold {plan.fold} ({plan.held_out}) "
            "has an empty training or test set"
        )
    model = clone(estimator)
    X, y = dataset.X, dataset.y
    if val.size:
        model.fit(X[train], y[train], X[val], y[val])
    else:
        model.fit(X[train], y[train])
    estimated = model.predict(X[test])
    val_nrms = val_rmse = None
    if val.size:
        val_pred = model.predict(X[val])
        val_nrms, val_rmse = nrms(y[val], val_pred), rmse(y[val], val_pred)
    result = FoldResult(
        fold=plan.fold,
        held_out=plan.held_out,
        train_index=train,
        val_index=val,
        test_index=test,
        test_nrms=nrms(y[test], estimated),
        test_rmse=rmse(y[test], estimated),
        val_nrms=val_nrms,
        val_rmse=val_rmse,
        train_seconds=float(model.fit_seconds_),
        measured=y[test].copy(),
        estimated=estimated,
        n_epochs=getattr(model, "n_epochs_", None),
        note=plan.note,
        train_cpu_seconds=float(model.fit_cpu_seconds_),
    )
    return result, model


def fit_cost(dataset: ForceDataset, n_train: int) -> float:
    """A fit's cost for scheduling and progress: its training inputs (samples × values per sample)."""
    return float(n_train) * float(dataset.X[0].size)


def _carve_rows(
    train: np.ndarray, fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    order = rng.permutation(train)
    n_val = round(train.size * fraction)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def _carve_runs(
    dataset: ForceDataset, train: np.ndarray, fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, str]:
    """Validation = whole runs of the training part, about ``fraction`` of its revolutions.

    With several maneuvers (the registered role's every labelled revolution, the paper's Fz), the
    runs are drawn maneuver by maneuver, about ``fraction`` of each: drawn from all runs at once,
    the validation of Fy on the demo campaign was free-rolling runs only (Fy ≈ 0, no variance),
    and early stopping on it ended the RNN's fits after 5–11 epochs, untrained. A maneuver with
    fewer than three runs in the training part gives none: its runs are scarce training data.
    """
    groups = dataset.groups[train]
    names = np.unique(groups)
    if names.size < MIN_RUNS_FOR_RUN_VALIDATION:
        fit, val = _carve_rows(train, fraction, rng)
        return fit, val, f"validation from random revolutions: only {names.size} runs in the training part"
    chosen: list[str] = []
    strata = _maneuver_strata(dataset, train, groups, names)
    for stratum in strata:
        # one maneuver: as always, one run stays; several: a maneuver keeps two runs to train on
        # (a day held out leaves the demo's Fx two driving runs: one for validation halved them)
        chosen += _draw_runs(groups, stratum, fraction, rng, keep=1 if len(strata) == 1 else 2)
    is_val = np.isin(groups, chosen)
    return train[~is_val], train[is_val], ""


def _maneuver_strata(
    dataset: ForceDataset, train: np.ndarray, groups: np.ndarray, names: np.ndarray
) -> list[np.ndarray]:
    """The training part's runs by maneuver (one stratum when there is one maneuver, or none known)."""
    if "maneuver" not in dataset.keys.columns:
        return [names]
    maneuvers = dataset.keys["maneuver"].to_numpy()[train]
    by_run = dict(zip(groups.tolist(), maneuvers.tolist(), strict=True))  # a run is one maneuver
    kinds = sorted({str(by_run[n]) for n in names})
    if len(kinds) < 2:
        return [names]
    return [np.array([n for n in names if str(by_run[n]) == kind]) for kind in kinds]


def _draw_runs(
    groups: np.ndarray, names: np.ndarray, fraction: float, rng: np.random.Generator, keep: int = 1
) -> list[str]:
    """Random runs of ``names`` until about ``fraction`` of their revolutions; ``keep`` always stay."""
    target = fraction * int(np.isin(groups, names).sum())
    chosen: list[str] = []
    count = 0
    for name in rng.permutation(names)[: max(0, names.size - keep)]:  # leave runs to train on
        if count >= target:
            break
        chosen.append(str(name))
        count += int(np.sum(groups == name))
    return chosen


def plan_paper(
    dataset: ForceDataset,
    *,
    train_fraction: float = 0.70,
    val_fraction: float = 0.15,
    random_state: int = 0,
) -> ProtocolPlan:
    """The paper's protocol: one random 70 / 15 / 15 split of revolutions."""
    n = len(dataset)
    if n < 7:
        raise BadInputError(
            f"campaign {dataset.campaign!r}, {dataset.force}: only {n} revolutions, "
            "too few for a 70/15/15 split"
        )
    order = np.random.default_rng(random_state).permutation(n)
    n_train = round(train_fraction * n)
    n_val = round(val_fraction * n)
    train, val, test = (
        np.sort(a) for a in (order[:n_train], order[n_train : n_train + n_val], order[n_train + n_val :])
    )
    held_out = f"random {100 * (1 - train_fraction - val_fraction):.0f} %"
    return ProtocolPlan("paper", [FoldPlan(0, held_out, train, val, test)], 1, keep_model=True)


def plan_kfold(
    dataset: ForceDataset, *, n_splits: int = 10, val_fraction: float = 0.15, random_state: int = 0
) -> ProtocolPlan:
    """The paper's 10-fold cross-validation over shuffled revolutions."""
    from sklearn.model_selection import KFold

    dataset.check_folds(n_splits, "revolutions")
    rng = np.random.default_rng(random_state)
    folds = []
    splitter = KFold(n_splits=n_splits, shuffle=True, random_state=random_state)
    for k, (train_all, test) in enumerate(splitter.split(dataset.y)):
        train, val = _carve_rows(train_all, val_fraction, rng)
        folds.append(FoldPlan(k, "random fold", train, val, test))
    return ProtocolPlan("kfold", folds, n_splits)


def plan_grouped(
    dataset: ForceDataset,
    *,
    n_splits: int = 10,
    val_fraction: float = 0.15,
    random_state: int = 0,
    few_groups: Literal["reduce", "error"] = "reduce",
) -> ProtocolPlan:
    """k-fold over whole runs (GroupKFold); with fewer runs than folds, one run per fold (see module doc)."""
    from sklearn.model_selection import GroupKFold

    n_groups = dataset.n_groups
    if n_groups < 2:
        raise BadInputError(
            f"campaign {dataset.campaign!r}, {dataset.force}: only {n_groups} run, "
            "so no run can be held out; "
            "the grouped protocol needs at least 2 runs"
        )
    note = ""
    k = n_splits
    if n_groups < n_splits:
        if few_groups == "error":
            dataset.check_folds(n_splits, "runs")
        k = n_groups
        note = f"only {n_groups} runs for {n_splits} folds: reduced to {k} folds (leave one run out)"
    rng = np.random.default_rng(random_state)
    folds = []
    for i, (train_all, test) in enumerate(GroupKFold(n_splits=k).split(dataset.y, groups=dataset.groups)):
        train, val, fold_note = _carve_runs(dataset, train_all, val_fraction, rng)
        runs = ", ".join(sorted(np.unique(dataset.groups[test]).tolist()))
        folds.append(FoldPlan(i, f"runs {runs}", train, val, test, fold_note))
    return ProtocolPlan("grouped", folds, n_splits, note=note)


def plan_lodo(dataset: ForceDataset, *, val_fraction: float = 0.15, random_state: int = 0) -> ProtocolPlan:
    """One fold per test day: train on the other days, test on the held-out one."""
    days = np.unique(dataset.days)
    if days.size < 2:
        raise BadInputError(
            f"campaign {dataset.campaign!r}, {dataset.force}: all revolutions are from one day "
            f"({days[0] if days.size else '-'}); "
            "leave-one-day-out needs at least 2 test days"
        )
    rng = np.random.default_rng(random_state)
    folds = []
    for i, day in enumerate(days):
        test = np.flatnonzero(dataset.days == day)
        train_all = np.flatnonzero(dataset.days != day)
        train, val, note = _carve_runs(dataset, train_all, val_fraction, rng)
        folds.append(FoldPlan(i, f"day {day}", train, val, test, note))
    return ProtocolPlan("lodo", folds, int(days.size))


@dataclass
class PendingProtocol:
    """A protocol whose folds are queued in a pool; ``result()`` waits for them."""

    plan: ProtocolPlan
    dataset: ForceDataset
    method: str
    futures: list[Future]

    def result(self) -> ProtocolResult:
        fitted = [f.result() for f in self.futures]
        plan = self.plan
        return ProtocolResult(
            plan.protocol,
            self.dataset.force,
            self.method,
            [fold for fold, _ in fitted],
            plan.n_splits_requested,
            note=plan.note,
            model=fitted[0][1] if plan.keep_model else None,
        )


def submit(
    plan: ProtocolPlan,
    dataset: ForceDataset,
    estimator: ForceEstimator,
    pool: FitPool | None = None,
    label: str = "",
) -> PendingProtocol:
    """Queue every fold of ``plan`` in ``pool`` (none: fit them now, one by one)."""
    pool = pool_or_inline(pool)
    futures = [
        pool.submit(
            _fit_fold,
            dataset,
            estimator,
            fold,
            cost=fit_cost(dataset, fold.train.size),
            label=f"{label or dataset.force + '-' + estimator.method} {plan.protocol} fold {fold.fold}",
            safe=estimator.parallel_safe,
            process=estimator.parallel_processes,
        )
        for fold in plan.folds
    ]
    return PendingProtocol(plan, dataset, estimator.method, futures)


def _run(plan: ProtocolPlan, dataset: ForceDataset, estimator: ForceEstimator) -> ProtocolResult:
    return submit(plan, dataset, estimator).result()


def paper_split(dataset: ForceDataset, estimator: ForceEstimator, **options: Any) -> ProtocolResult:
    """The paper's protocol (``plan_paper``'s options); fitted here, keeps the fitted model."""
    return _run(plan_paper(dataset, **options), dataset, estimator)


def kfold(dataset: ForceDataset, estimator: ForceEstimator, **options: Any) -> ProtocolResult:
    """The paper's 10-fold cross-validation (``plan_kfold``'s options), fitted here."""
    return _run(plan_kfold(dataset, **options), dataset, estimator)


def grouped_kfold(dataset: ForceDataset, estimator: ForceEstimator, **options: Any) -> ProtocolResult:
    """k-fold over whole runs (``plan_grouped``'s options), fitted here."""
    return _run(plan_grouped(dataset, **options), dataset, estimator)


def leave_one_day_out(dataset: ForceDataset, estimator: ForceEstimator, **options: Any) -> ProtocolResult:
    """One fold per test day (``plan_lodo``'s options), fitted here."""
    return _run(plan_lodo(dataset, **options), dataset, estimator)


def _fit_all(dataset: ForceDataset, estimator: ForceEstimator, train: np.ndarray, val: np.ndarray):
    model = clone(estimator)
    if val.size:
        return model.fit(dataset.X[train], dataset.y[train], dataset.X[val], dataset.y[val])
    return model.fit(dataset.X[train], dataset.y[train])


def submit_fit_on_all(
    dataset: ForceDataset,
    estimator: ForceEstimator,
    pool: FitPool | None = None,
    *,
    val_fraction: float = 0.15,
    random_state: int = 0,
) -> Future:
    """Queue ``fit_on_all``'s fit; the future's result is the fitted estimator."""
    everything = np.arange(len(dataset))
    train, val = everything, np.empty(0, dtype=np.int64)
    if type(estimator).uses_validation:
        rng = np.random.default_rng(random_state)
        fit, held, _ = _carve_runs(dataset, everything, val_fraction, rng)
        if held.size:
            train, val = fit, held
    return pool_or_inline(pool).submit(
        _fit_all,
        dataset,
        estimator,
        train,
        val,
        cost=fit_cost(dataset, train.size),
        label=f"{dataset.force}-{estimator.method} registered fit on all",
        safe=estimator.parallel_safe,
        process=estimator.parallel_processes,
    )


def fit_on_all(
    dataset: ForceDataset,
    estimator: ForceEstimator,
    *,
    val_fraction: float = 0.15,
    random_state: int = 0,
) -> ForceEstimator:
    """A fresh clone fitted on every sample: the registered model.

    An early-stopped estimator stops on whole runs carved from the samples, as in the grouped
    protocol (random revolutions with fewer than five runs); the others learn from all of them.
    """
    return submit_fit_on_all(
        dataset, estimator, val_fraction=val_fraction, random_state=random_state
    ).result()


PLANS: dict[str, Callable[..., ProtocolPlan]] = {
    "paper": plan_paper,
    "kfold": plan_kfold,
    "grouped": plan_grouped,
    "lodo": plan_lodo,
}
PROTOCOLS: dict[str, Callable[..., ProtocolResult]] = {
    "paper": paper_split,
    "kfold": kfold,
    "grouped": grouped_kfold,
    "lodo": leave_one_day_out,
}


def submit_protocols(
    dataset: ForceDataset,
    estimator: ForceEstimator,
    protocols: Sequence[str] = PROTOCOL_NAMES,
    options: dict[str, dict[str, Any]] | None = None,
    pool: FitPool | None = None,
) -> dict[str, PendingProtocol]:
    """Draw every protocol's folds, then queue all their fits in ``pool``, the costliest first."""
    unknown = [p for p in protocols if p not in PROTOCOLS]
    if unknown:
        raise BadInputError(f"unknown protocol(s) {', '.join(unknown)}: choose among {', '.join(PROTOCOLS)}")
    options = options or {}
    plans = {name: _plan_or_unavailable(name, dataset, options.get(name, {})) for name in protocols}
    return {name: submit(plan, dataset, estimator, pool) for name, plan in _costliest_first(plans)}


def _plan_or_unavailable(name: str, dataset: ForceDataset, options: dict[str, Any]) -> ProtocolPlan:
    """The protocol's folds; for one the data cannot run (too few runs or days, too few
    revolutions for the folds), a plan of no fold whose note says why: the table shows it as n/a
    and the other protocols still run. The paper split is the table's first column: without it
    there is nothing to report, so its refusal stands."""
    try:
        return PLANS[name](dataset, **options)
    except BadInputError as exc:
        if name == "paper":
            raise
        requested = int(options.get("n_splits", 10)) if name in ("kfold", "grouped") else 0
        return ProtocolPlan(name, [], requested, note=f"n/a: {exc}")


def _costliest_first(plans: dict[str, ProtocolPlan]) -> list[tuple[str, ProtocolPlan]]:
    """Protocols by their largest fold, so a pool's last fits are small ones (results keep their order)."""
    return sorted(plans.items(), key=lambda item: -max((f.train.size for f in item[1].folds), default=0))


def evaluate(
    dataset: ForceDataset,
    estimator: ForceEstimator,
    protocols: Sequence[str] = PROTOCOL_NAMES,
    options: dict[str, dict[str, Any]] | None = None,
    pool: FitPool | None = None,
) -> dict[str, ProtocolResult]:
    """Run several protocols side by side; ``options[name]`` are keyword arguments of that protocol.

    With a multi-worker ``pool`` their fits run in parallel; the results are the same.
    """
    pending = submit_protocols(dataset, estimator, protocols, options, pool)
    return {name: pending[name].result() for name in protocols}
