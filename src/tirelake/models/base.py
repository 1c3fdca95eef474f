"""The one interface every force estimator has: scikit-learn's, plus an optional validation split.

``fit(X, y, X_val=None, y_val=None)`` then ``predict(X)``; hyperparameters in ``__init__`` only
(so ``sklearn.base.clone`` and ``get_params`` work, and the tracking shell can log them as they
are); fitted state in attributes ending with ``_``. Every estimator does the same around its own
learning step, here once:

* refuses NaN / infinity and badly shaped inputs with a ``BadInputError`` (NaN never reaches a
  model);
* fits the min-max scaler of inputs and target on the training ``X, y`` only (``scaler_``) and
  applies it to the validation split and to whatever is predicted later;
* times the learning step (``fit_seconds_``, wall: the number the paper's Table 2 reports;
  ``fit_cpu_seconds_``, the process's CPU time, which other jobs on the machine do not inflate),
  after loading the training framework (``_load_framework``, timed apart as ``setup_seconds_``):
  the first torch optimizer of a process imports torch's compiler stack (``torch._dynamo``,
  about 1.7 s here), a once-per-process cost that says nothing about the estimator;
* given no validation split, estimators that need one for early stopping carve it from the
  training data themselves (``validation_fraction``, seeded by ``random_state``).

Fitted models hold only numpy arrays and plain numbers, never torch objects, so they pickle and
save with skops (see ``registry.SKOPS_TRUSTED_TYPES``) and predict without a training framework.

A registered model also knows how far to trust it (``models.registered``): ``domain_`` (an
``InputDomain``, the out-of-domain score and threshold) and ``interval_`` (a
``ConformalInterval``, calibrated on runs held out) are set after its fit and saved with it;
``predict_with_trust`` gives the estimate with both.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin

from tirelake.errors import BadInputError
from tirelake.models.scaling import MinMaxScaling


def check_inputs(X: Any, y: Any | None, *, ndim: int, what: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Float32 inputs of the expected rank and float64 targets, all finite, or a BadInputError."""
    X = np.asarray(X, dtype=np.float32)
    if X.ndim != ndim:
        shape = "(n, features)" if ndim == 2 else "(n, history, features)"
        raise BadInputError(f"{what}: expected inputs of shape {shape}, got {X.shape}")
    if X.shape[0] == 0:
        raise BadInputError(f"{what}: no samples")
    bad = ~np.isfinite(X.reshape(X.shape[0], -1)).all(axis=1)
    if bad.any():
        raise BadInputError(
            f"{what}: {int(bad.sum())} input rows contain NaN or infinity "
            f"(first: row {int(np.flatnonzero(bad)[0])}); "
            "NaN must be filtered out before a model sees it"
        )
    if y is None:
        return X, None
    y = np.asarray(y, dtype=np.float64).ravel()
    if y.size != X.shape[0]:
        raise BadInputError(f"{what}: {X.shape[0]} input rows but {y.size} labels")
    if not np.isfinite(y).all():
        raise BadInputError(f"{what}: {int((~np.isfinite(y)).sum())} labels are NaN or infinite")
    return X, y


def carve_validation(n: int, fraction: float, random_state: int | None) -> tuple[np.ndarray, np.ndarray]:
    """A seeded random (train, validation) split of ``range(n)``, for estimators given no validation."""
    rng = np.random.default_rng(random_state)
    order = rng.permutation(n)
    n_val = max(1, round(n * fraction)) if n > 1 else 0
    return np.sort(order[n_val:]), np.sort(order[:n_val])


_PINNED = [0]  # open multi-worker FitPools (models.fitting): every library runs one thread per fit


def threads_pinned() -> bool:
    """True while a multi-worker ``FitPool`` runs fits side by side in threads.

    The pool sets BLAS, OpenMP and torch to one thread each, once, for the whole process; the
    per-estimator contexts below then change nothing. Were they to set and restore a process-wide
    count from two threads at once, one fit could restore another's setting mid-fit.
    """
    return _PINNED[0] > 0


def pin_threads(delta: int) -> None:
    """Count a multi-worker pool in (+1) or out (-1); only ``models.fitting.FitPool`` calls it."""
    _PINNED[0] += delta
    if _PINNED[0] > 0:
        _pin_torch()


def _pin_torch() -> None:
    import sys

    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def load_torch(optimizers: bool = True) -> None:
    """Import torch, and with ``optimizers`` the compiler stack its first optimizer imports."""
    import torch

    if threads_pinned():
        _pin_torch()

    if optimizers:
        import torch._dynamo  # noqa: F401  (torch.optim's add_param_group imports it on first use)


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run torch with ``n`` intra-op threads, then restore the previous setting.

    Why: these networks are tiny (a few thousand weights); on a 2-core machine a second OpenMP
    thread costs more in synchronisation than it gains, measured 3–6x slower per epoch. One thread
    is the default; ``None`` leaves torch's own setting.
    """
    import torch

    if n is None or threads_pinned():
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextmanager
def blas_threads(n: int | None) -> Iterator[None]:
    """Limit numpy's BLAS (OpenBLAS) to ``n`` threads for the block; None leaves it alone."""
    if n is None or threads_pinned():
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=n, user_api="blas"):
        yield


class ForceEstimator(RegressorMixin, BaseEstimator):
    """Base of all estimators: validation, train-only scaling, timing; subclasses learn scaled data."""

    method: ClassVar[str] = ""
    needs_sequences: ClassVar[bool] = False  # True: X is (n, history, features)
    uses_validation: ClassVar[bool] = False  # True: early-stopped on the validation split

    # True: a FitPool fits it in worker processes, not threads (its fit holds the GIL: see fitting)
    parallel_processes: ClassVar[bool] = False

    @property
    def parallel_safe(self) -> bool:
        """True when two fits may run at once in two threads and each give what it gives alone."""
        return True

    @property
    def _ndim(self) -> int:
        return 3 if self.needs_sequences else 2

    def fit(self, X: Any, y: Any, X_val: Any | None = None, y_val: Any | None = None) -> ForceEstimator:
        name = type(self).__name__
        X, y = check_inputs(X, y, ndim=self._ndim, what=f"{name}.fit")
        assert y is not None
        if (X_val is None) != (y_val is None):
            raise BadInputError(f"{name}.fit: give both X_val and y_val, or neither")
        if X_val is not None:
            X_val, y_val = check_inputs(X_val, y_val, ndim=self._ndim, what=f"{name}.fit (validation)")
            if X_val.shape[1:] != X.shape[1:]:
                raise BadInputError(
                    f"{name}.fit: validation inputs {X_val.shape[1:]} vs training {X.shape[1:]}"
                )
        self.scaler_ = MinMaxScaling.fit(X, y)
        self.n_features_in_ = int(X.shape[-1])
        self.input_shape_ = tuple(int(s) for s in X.shape[1:])
        Xs, ys = self.scaler_.transform_x(X), self.scaler_.transform_y(y)
        Xvs = self.scaler_.transform_x(X_val) if X_val is not None else None
        yvs = self.scaler_.transform_y(y_val) if y_val is not None else None
        self.n_train_ = int(X.shape[0])
        self.n_val_ = 0 if X_val is None else int(X_val.shape[0])
        start = time.perf_counter()
        self._load_framework()
        self.setup_seconds_ = time.perf_counter() - start
        # CPU time of this fit: the process's (all its threads) when fits run one at a time, this
        # thread's when a FitPool runs them side by side (each fit is then single-threaded).
        clock = time.thread_time if threads_pinned() else time.process_time
        start, cpu = time.perf_counter(), clock()
        self._fit_scaled(Xs, ys, Xvs, yvs)
        self.fit_seconds_ = time.perf_counter() - start
        self.fit_cpu_seconds_ = clock() - cpu  # tells load from work
        return self

    def predict(self, X: Any) -> np.ndarray:
        """Forces in newtons, one per sample."""
        if not hasattr(self, "scaler_"):
            raise BadInputError(f"{type(self).__name__}.predict: the estimator is not fitted")
        X, _ = check_inputs(X, None, ndim=self._ndim, what=f"{type(self).__name__}.predict")
        if tuple(X.shape[1:]) != self.input_shape_:
            raise BadInputError(
                f"{type(self).__name__}.predict: inputs {tuple(X.shape[1:])}, "
                f"the model was fitted on {self.input_shape_}"
            )
        return self.scaler_.inverse_y(self._predict_scaled(self.scaler_.transform_x(X)))

    def predict_with_trust(self, X: Any) -> dict[str, np.ndarray]:
        """Estimates with their interval and domain check: ``estimate_n``, ``lo_n``, ``hi_n``,
        ``domain_score``, ``out_of_domain`` (NaN / False where the model has no such calibration)."""
        estimate = self.predict(X)
        out = {"estimate_n": estimate}
        interval = getattr(self, "interval_", None)
        nan = np.full(estimate.shape, np.nan)
        lo, hi = interval.bounds(estimate) if interval is not None else (nan, nan.copy())
        out |= {"lo_n": lo, "hi_n": hi}
        domain = getattr(self, "domain_", None)
        if domain is not None:
            score = domain.score(X)
            out |= {"domain_score": score, "out_of_domain": score > domain.threshold_}
        else:
            out |= {"domain_score": nan.copy(), "out_of_domain": np.zeros(estimate.shape, dtype=bool)}
        return out

    def _load_framework(self) -> None:
        """Import what the learning step needs, before its clock starts (once per process)."""

    # Subclasses implement these two on min-max scaled float32 data.
    def _fit_scaled(
        self, X: np.ndarray, y: np.ndarray, X_val: np.ndarray | None, y_val: np.ndarray | None
    ) -> None:
        raise NotImplementedError

    def _predict_scaled(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError
