"""Tree ensembles: the paper's random forest, and gradient boosting, which a practitioner would try.

Both wrap scikit-learn behind the common interface so the scaling, NaN refusal and timing are
the same as for the networks (min-max scaling changes no split of a tree, but it keeps one
pipeline and one saved scaler for every method).

Random forest (paper: "100 or 150 decision trees" gave the lowest error). Defaults, measured on
the paper-sized synthetic data (benchmarks/bench_train.py):

* 100 trees, full depth;
* ``max_features="log2"`` (7 of 142–213 window samples per split): on highly correlated inputs,
  few features per split decorrelate the trees; as accurate as √p and all p (Fz test NRMS
  0.66 % for all three; Fy 4.17 % vs 4.28 % for all p) and 2x / 15x faster;
* ``max_samples=0.7``: each tree on a 70 % bootstrap. Fz CPU time 2.5 s instead of 3.5–4 s
  (so the paper's 309 s → 1 % target holds even when only one core is free), at the cost of
  Fz 0.659 vs 0.662 %, Fy 4.34 vs 4.17 %; ``None`` gives the classic full-size bootstrap;
* all cores (``n_jobs=-1``), as trees are independent; one per fit when a ``FitPool`` runs
  several fits side by side (the forest is the same).

Every setting is a parameter (they come from params.yaml).

Gradient boosting: ``HistGradientBoostingRegressor`` bins each feature into 255 levels once, so
each tree costs O(n) instead of a sort; early stopping on the protocol's validation split (not an
internal random one), 30 % of the features per split for speed, learning rate 0.1, one OpenMP
thread by default.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from tirelake.models.base import ForceEstimator, threads_pinned


@contextmanager
def _openmp_threads(n: int | None) -> Iterator[None]:
    """Limit OpenMP threads (HistGradientBoosting's); None leaves the library's default.

    On the 2-core lab machine shared with other jobs, OpenMP's spinning second thread made the
    boosting slower in wall time and twice as costly in CPU time.
    """
    if n is None:
        yield
        return
    # OpenMP's thread count is the calling thread's own setting, so this is safe inside a FitPool
    # (and needed there: a pool thread starts with OpenMP's default, one thread per core).
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=n, user_api="openmp"):
        yield


class RandomForestForce(ForceEstimator):
    """scikit-learn's RandomForestRegressor on the windows (bootstrap, squared error)."""

    method = "rf"

    def __init__(
        self,
        n_estimators: int = 100,
        max_features: float | str | None = "log2",
        max_depth: int | None = None,
        min_samples_leaf: int = 1,
        max_samples: float | None = 0.7,
        n_jobs: int | None = -1,
        random_state: int | None = 0,
    ):
        self.n_estimators = n_estimators
        self.max_features = max_features
        self.max_depth = max_depth
        self.min_samples_leaf = min_samples_leaf
        self.max_samples = max_samples
        self.n_jobs = n_jobs
        self.random_state = random_state

    def _fit_scaled(
        self, X: np.ndarray, y: np.ndarray, X_val: np.ndarray | None, y_val: np.ndarray | None
    ) -> None:
        from sklearn.ensemble import RandomForestRegressor

        self.model_: Any = RandomForestRegressor(
            n_estimators=self.n_estimators,
            max_features=self.max_features,
            max_depth=self.max_depth,
            min_samples_leaf=self.min_samples_leaf,
            max_samples=self.max_samples,
            # in a FitPool each fit has one core; the trees (and so the forest) are the same either way
            n_jobs=1 if threads_pinned() else self.n_jobs,
            random_state=self.random_state,
        ).fit(X, y)
        self.model_.set_params(n_jobs=self.n_jobs)  # predictions use every core again

    def _predict_scaled(self, X: np.ndarray) -> np.ndarray:
        return self.model_.predict(X)


class GradientBoostingForce(ForceEstimator):
    """scikit-learn's HistGradientBoostingRegressor, early-stopped on the validation split."""

    method = "gbm"
    uses_validation = True
    parallel_processes = True  # its tree grower is partly Python: threads gave 1.2x on two cores

    def __init__(
        self,
        max_iter: int = 500,
        learning_rate: float = 0.1,
        max_leaf_nodes: int = 31,
        min_samples_leaf: int = 20,
        l2_regularization: float = 0.0,
        max_features: float = 0.3,
        n_iter_no_change: int = 20,
        validation_fraction: float = 0.15,
        n_threads: int | None = 1,
        random_state: int | None = 0,
    ):
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.max_leaf_nodes = max_leaf_nodes
        self.min_samples_leaf = min_samples_leaf
        self.l2_regularization = l2_regularization
        self.max_features = max_features
        self.n_iter_no_change = n_iter_no_change
        self.validation_fraction = validation_fraction
        self.n_threads = n_threads
        self.random_state = random_state

    def _fit_scaled(
        self, X: np.ndarray, y: np.ndarray, X_val: np.ndarray | None, y_val: np.ndarray | None
    ) -> None:
        from sklearn.ensemble import HistGradientBoostingRegressor

        model = HistGradientBoostingRegressor(
            max_iter=self.max_iter,
            learning_rate=self.learning_rate,
            max_leaf_nodes=self.max_leaf_nodes,
            min_samples_leaf=self.min_samples_leaf,
            l2_regularization=self.l2_regularization,
            max_features=self.max_features,
            early_stopping=True,
            n_iter_no_change=self.n_iter_no_change,
            validation_fraction=None if X_val is not None else self.validation_fraction,
            random_state=self.random_state,
        )
        with _openmp_threads(self.n_threads):
            if X_val is not None:
                model.fit(X, y, X_val=X_val, y_val=y_val)
            else:
                model.fit(X, y)
        self.model_: Any = model
        self.n_iter_ = int(model.n_iter_)
        self.history_ = {"val_score": np.asarray(model.validation_score_, dtype=np.float64)}

    def _predict_scaled(self, X: np.ndarray) -> np.ndarray:
        with _openmp_threads(self.n_threads):
            return self.model_.predict(X)
