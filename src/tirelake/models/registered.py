"""The registered role: a model for the tire's whole operating range that says how far to trust it.

Two roles, both tracked (docs/models.md):

* **The paper's role** (``protocols.evaluate`` on the paper's data): its maneuver filters (Fy on
  cornering, Fx on driving) and its protocols, for ``reports/nrms_table.md``. Not registered.
* **The registered role** (here): what ``estimate-forces``, ``export-onnx`` and
  ``models:/tire-f?@champion`` use. A tire makes every kind of revolution, so the model is trained
  on *every labelled revolution* of the campaign (free rolling has Fy ≈ 0 and Fx ≈ 0: those are
  labels too). It is evaluated by runs held out (``grouped``, which also chooses the champion) and
  by the day held out (``lodo``), then fitted on all runs, and given

  * ``domain_``: an ``InputDomain`` fitted on its training windows, threshold calibrated on runs
    held out (about 1 % of in-domain revolutions of a new run exceed it);
  * ``interval_``: a ``ConformalInterval`` calibrated on the grouped protocol's out-of-fold
    residuals (every residual from a model that never saw its run).

Its NRMS on runs held out is *pooled*: the RMS of every held-out residual over the largest |F|
of the campaign. The paper's per-fold NRMS divides each fold by its own largest |F|, which for a
fold of free-rolling runs (Fx, Fy ≈ 0) turns a 30 N error into tens of percent; pooled, it is
what an error means across the tire's range. The champion is chosen on it.

What is measured, all on revolutions never used to fit or calibrate what is measured:
``coverage["grouped"]`` (each fold's interval calibrated on the other folds),
``coverage["lodo"]`` (the day's leave-one-day-out estimates, the interval calibrated on the runs of
the other days), and the share of out-of-domain revolutions on runs held out and on the day held
out (domains fitted without them).
"""

from __future__ import annotations

import threading
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl

from tirelake.errors import BadInputError
from tirelake.models.base import ForceEstimator
from tirelake.models.conformal import ConformalInterval, Coverage, held_out_coverage
from tirelake.models.dataset import ForceDataset
from tirelake.models.domain import InputDomain, RunMoments
from tirelake.models.fitting import FitPool, pool_or_inline
from tirelake.models.metrics import nrms
from tirelake.models.protocols import ProtocolResult, plan_grouped, plan_lodo, submit, submit_fit_on_all

ROLE_PAPER = "paper"
ROLE_REGISTERED = "registered"


@dataclass
class RegisteredRole:
    """The registered model of one (force, method), and what it did on runs and days held out."""

    model: ForceEstimator  # fitted on every labelled revolution, with domain_ and interval_
    results: dict[str, ProtocolResult]  # grouped (and lodo) on the whole-range data
    coverage: dict[str, Coverage]
    out_of_domain_share: dict[str, float]
    reused: tuple[str, ...] = ()  # protocols taken over from the paper's role (same data)
    frames: dict[str, pl.DataFrame] = field(default_factory=dict, repr=False)

    @property
    def interval(self) -> ConformalInterval:
        return self.model.interval_

    @property
    def domain(self) -> InputDomain:
        return self.model.domain_

    def summary(self, dataset: ForceDataset, maneuvers: list[str] | None) -> dict[str, Any]:
        protocols = {}
        for name, result in self.results.items():
            protocols[name] = {
                **result.summary(),
                "nrms_pooled": pooled_nrms(result),
                "n_splits_requested": result.n_splits_requested,
                "note": result.note,
                "interval": (
                    self.coverage[name].as_dict() | {"by_maneuver": self._coverage_by_maneuver(name)}
                    if name in self.coverage
                    else None
                ),
                "out_of_domain_share": self.out_of_domain_share.get(name),
            }
        return {
            "role": "whole operating range: every labelled revolution",
            "maneuvers": maneuvers or "all",
            "data_size": len(dataset),
            "by_maneuver": _counts(dataset),
            "protocols": protocols,
            "interval": self.interval.describe(),
            "domain": self.domain.describe(),
            "reused_from_paper_role": list(self.reused),
        }

    def _coverage_by_maneuver(self, name: str) -> dict[str, float]:
        """Coverage of the held-out intervals per maneuver: one width covers some regimes better."""
        frame = self.frames.get(name)
        if frame is None or "maneuver" not in frame.columns:
            return {}
        inside = (pl.col("measured_n") >= pl.col("lo_n")) & (pl.col("measured_n") <= pl.col("hi_n"))
        rows = frame.group_by("maneuver").agg(inside.mean().alias("coverage")).sort("maneuver")
        return {str(m): float(c) for m, c in rows.iter_rows()}

    def metrics(self) -> dict[str, float]:
        """Flat ``registered.<protocol>.<name>`` numbers for MLflow."""
        out: dict[str, float] = {}
        for name, result in self.results.items():
            for key, value in result.summary().items():
                if np.isfinite(value):
                    out[f"registered.{name}.{key}"] = float(value)
            out[f"registered.{name}.nrms_pooled"] = pooled_nrms(result)
            if name in self.coverage:
                out[f"registered.{name}.interval_coverage"] = self.coverage[name].coverage
                out[f"registered.{name}.interval_width_mean_n"] = self.coverage[name].width_mean_n
            if name in self.out_of_domain_share:
                out[f"registered.{name}.out_of_domain_share"] = self.out_of_domain_share[name]
        out["registered.interval_half_width_n"] = self.interval.half_width_n
        out["registered.domain_threshold"] = self.domain.threshold_
        return out

    def predictions(self) -> pl.DataFrame:
        """The held-out predictions of both protocols with their interval and domain check."""
        return pl.concat(list(self.frames.values()), how="vertical_relaxed")


def pooled_nrms(result: ProtocolResult) -> float:
    """NRMS (%) of all held-out revolutions of a protocol together (see the module's docstring)."""
    measured = np.concatenate([f.measured for f in result.folds])
    estimated = np.concatenate([f.estimated for f in result.folds])
    return nrms(measured, estimated)


def _counts(dataset: ForceDataset) -> dict[str, int]:
    if "maneuver" not in dataset.keys.columns:
        return {}
    counts = dataset.keys.group_by("maneuver").len().sort("maneuver")
    return {str(m): int(n) for m, n in counts.iter_rows()}


def same_samples(a: ForceDataset, b: ForceDataset) -> bool:
    """True when two datasets hold the same samples in the same order (their results can be shared)."""
    return (
        len(a) == len(b)
        and a.X.shape == b.X.shape
        and a.keys.select("run", "revolution").equals(b.keys.select("run", "revolution"))
    )


@dataclass
class PendingRole:
    """The registered role's fits queued in a pool; ``result()`` waits, then calibrates the trust."""

    dataset: ForceDataset
    pending: dict[str, Any]  # protocol name -> PendingProtocol (or a finished one, reused)
    model: Future
    confidence: float
    adaptive: bool
    domain: dict[str, Any]
    reused: tuple[str, ...]
    checks: dict[str, list[Future]]  # protocol -> each fold's domain check (fitted without its test)
    whole_domain: Future  # the registered model's own domain check (every revolution)

    def result(self) -> RegisteredRole:
        dataset, confidence, adaptive = self.dataset, self.confidence, self.adaptive
        results = {name: p.result() for name, p in self.pending.items()}
        grouped = results["grouped"]
        oof = np.full(len(dataset), np.nan)
        for fold in grouped.folds:
            oof[fold.test_index] = fold.estimated
        if not np.isfinite(oof).all():
            raise BadInputError(
                f"campaign {dataset.campaign!r}, {dataset.force}: "
                "the grouped folds do not cover every revolution"
            )
        y = dataset.y
        model = self.model.result()
        model.interval_ = ConformalInterval(confidence, adaptive).fit(y, oof)
        model.domain_ = self.whole_domain.result()

        folds = [f.test_index for f in grouped.folds]
        coverage = {"grouped": held_out_coverage(y, oof, folds, confidence, adaptive=adaptive)}
        checks = {name: [f.result() for f in futures] for name, futures in self.checks.items()}
        frames = {
            "grouped": _frame(dataset, grouped, folds, y, oof, (confidence, adaptive), checks["grouped"])
        }
        shares = {"grouped": float(frames["grouped"]["out_of_domain"].mean())}
        if "lodo" in results:
            lodo = results["lodo"]
            day_folds = [np.flatnonzero(dataset.days == dataset.days[f.test_index[0]]) for f in lodo.folds]
            targets = [(f.measured, f.estimated) for f in lodo.folds]
            coverage["lodo"] = held_out_coverage(y, oof, day_folds, confidence, targets, adaptive)
            frames["lodo"] = _frame(dataset, lodo, day_folds, y, oof, (confidence, adaptive), checks["lodo"])
            shares["lodo"] = float(frames["lodo"]["out_of_domain"].mean())
        return RegisteredRole(model, results, coverage, shares, self.reused, frames)


@dataclass
class _Finished:
    """A protocol result already at hand, with the interface of a pending one."""

    value: ProtocolResult

    def result(self) -> ProtocolResult:
        return self.value


def submit_registered(
    dataset: ForceDataset,
    estimator: ForceEstimator,
    *,
    n_splits: int = 10,
    random_state: int = 0,
    confidence: float = 0.9,
    adaptive: bool = False,
    domain: dict[str, Any] | None = None,
    reuse: dict[str, Any] | None = None,
    pool: FitPool | None = None,
) -> PendingRole:
    """Queue the role's fits (runs and day held out, the fit on all runs) in ``pool``.

    ``reuse``: the paper role's results on the *same* samples (Fz: the paper trains it on every
    maneuver already), finished or pending; their grouped and lodo folds are taken over instead of
    refitted.
    """
    pending: dict[str, Any] = {}
    reused: list[str] = []
    for name in ("grouped", "lodo"):
        if reuse and name in reuse and _ran(reuse[name]):  # never a protocol that could not run
            found = reuse[name]
            pending[name] = found if hasattr(found, "result") else _Finished(found)
            reused.append(name)
    label = f"{dataset.force}-{estimator.method} registered"
    if "grouped" not in pending:
        plan = plan_grouped(dataset, n_splits=n_splits, random_state=random_state)
        pending["grouped"] = submit(plan, dataset, estimator, pool, label)
    if "lodo" not in pending and dataset.n_days >= 2:
        pending["lodo"] = submit(
            plan_lodo(dataset, random_state=random_state), dataset, estimator, pool, label
        )
    model = submit_fit_on_all(dataset, estimator, pool, random_state=random_state)
    # The domain checks need the folds, not the fits: queued now, they are done when the fits are.
    domain = dict(domain or {})
    runner = pool_or_inline(pool)
    moments = _Moments(dataset)  # every check pools whole runs of the data set: one pass for all
    checks = {
        name: [runner.aside(_fit_domain, dataset, train, domain, moments) for train in _fold_training(p)]
        for name, p in pending.items()
    }
    whole = runner.aside(_fit_domain, dataset, np.arange(len(dataset)), domain, moments)
    return PendingRole(dataset, pending, model, confidence, adaptive, domain, tuple(reused), checks, whole)


def _fold_training(protocol: Any) -> list[np.ndarray]:
    """Each fold's training and validation revolutions (what a model of that fold saw), in fold
    order, from a pending protocol's plan or a finished protocol's folds."""
    plan = getattr(protocol, "plan", None)
    if plan is not None:
        return [np.union1d(f.train, f.val) for f in plan.folds]
    return [np.union1d(f.train_index, f.val_index) for f in protocol.result().folds]


class _Moments:
    """The data set's per-run moments (``RunMoments``), computed by the first check that needs
    them; the checks run in the pool's threads, so the first one computes and the others wait."""

    def __init__(self, dataset: ForceDataset) -> None:
        self.dataset = dataset
        self._lock = threading.Lock()
        self._value: RunMoments | None = None

    def get(self) -> RunMoments:
        with self._lock:
            if self._value is None:
                self._value = RunMoments.of(self.dataset.X, self.dataset.groups)
            return self._value


def _fit_domain(
    dataset: ForceDataset, rows: np.ndarray, params: dict[str, Any], moments: _Moments
) -> InputDomain:
    return InputDomain(**params).fit(dataset.X[rows], dataset.groups[rows], moments=moments.get())


def _ran(protocol: Any) -> bool:
    """A paper-role protocol, pending or finished, that has folds (not one the data could not run)."""
    plan = getattr(protocol, "plan", None)
    return bool(plan.folds if plan is not None else getattr(protocol, "folds", True))


def train_registered(dataset: ForceDataset, estimator: ForceEstimator, **options: Any) -> RegisteredRole:
    """Evaluate by runs and day held out, fit on all runs, calibrate the interval and the domain.

    ``options``: those of ``submit_registered`` (``reuse`` may be finished results); fitted here,
    or in the ``pool`` given.
    """
    return submit_registered(dataset, estimator, **options).result()


def _frame(
    dataset: ForceDataset,
    result: ProtocolResult,
    calibration_folds: list[np.ndarray],
    y: np.ndarray,
    oof: np.ndarray,
    interval_options: tuple[float, bool],
    checks: list[InputDomain],
) -> pl.DataFrame:
    """Each fold's test predictions with the interval and the domain a model without them would give
    (``checks``: each fold's domain, fitted on that fold's training and validation revolutions)."""
    frames = []
    for fold, held, check in zip(result.folds, calibration_folds, checks, strict=True):
        rest = np.setdiff1d(np.arange(y.size), held)
        interval = ConformalInterval(*interval_options).fit(y[rest], oof[rest])
        lo, hi = interval.bounds(fold.estimated)
        score = check.score(dataset.X[fold.test_index])
        frames.append(
            dataset.keys[fold.test_index].with_columns(
                pl.lit(fold.fold).alias("fold"),
                pl.Series("measured_n", fold.measured),
                pl.Series("estimated_n", fold.estimated),
                pl.Series("lo_n", lo),
                pl.Series("hi_n", hi),
                pl.Series("domain_score", score),
                pl.Series("out_of_domain", score > check.threshold_),
                pl.lit(f"{ROLE_REGISTERED}/{result.protocol}").alias("protocol"),
            )
        )
    return pl.concat(frames).with_columns((pl.col("estimated_n") - pl.col("measured_n")).alias("residual_n"))


__all__ = [
    "ROLE_PAPER",
    "ROLE_REGISTERED",
    "PendingRole",
    "RegisteredRole",
    "pooled_nrms",
    "same_samples",
    "submit_registered",
    "train_registered",
]
