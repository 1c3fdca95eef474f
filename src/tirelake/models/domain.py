"""Is a revolution like the ones a model was trained on? A Mahalanobis distance on a PCA of the windows.

Why: an estimator answers for any input. Fed windows unlike its training set (a speed it never
saw, free rolling for a model trained on cornering, a patch centred in the wrong place) a network
saturates or extrapolates and still returns a plausible number. The domain check says so per
revolution, next to the estimate, which is still given.

How: the windows (the axes the model reads; for a sequence model its last revolution) are
standardised per input, then scikit-learn's ``PCA`` fits the probabilistic PCA model of Tipping &
Bishop: a Gaussian whose covariance is the leading components plus an isotropic noise level for
the rest. The score is the squared Mahalanobis distance under that covariance
(``PCA.get_precision()``), divided by the number of inputs: about 1 for a typical training window.
It sees both a window that lies far along the components the training set spans (a speed, a load
never reached) and one that leaves their subspace (a shape never seen: a shifted patch, a dead
axis), and costs one product per revolution online.

The threshold is calibrated on runs held out (``GroupKFold`` over the runs): each run is scored by
a PCA fitted without it, and the threshold is the ``quantile`` (0.99) of those scores, so that
about 1 % of in-domain revolutions of a run never seen exceed it. Calibrating on the training
revolutions themselves would put it far too low: neighbouring revolutions of one run are
near-copies. With a single run the threshold falls back to the training scores' quantile, and
``calibration_`` says so.

What it cannot see: a revolution whose windows match training windows but whose force does not
(the input carries the force, so this is rare), and conditions the training set does contain,
however rarely. A cornering run's revolutions at zero slip angle are free rolling by their
windows, so free rolling at those speeds and loads is, rightly, in domain.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator

from tirelake.errors import BadInputError


def last_windows(X: Any) -> np.ndarray:
    """The windows the domain check reads: per-revolution inputs as they are, a sequence's last revolution."""
    X = np.asarray(X)
    return X[:, -1, :] if X.ndim == 3 else X


class InputDomain(BaseEstimator):
    """Out-of-domain score of windows, and its threshold calibrated on runs held out.

    ``n_components``: the PCA's components, as a count or as the share of the standardised
    windows' variance they explain (0.99: the components up to 99 %). ``quantile``: the share of
    held-out in-domain revolutions below the threshold. ``n_splits``: folds of runs for the
    calibration (fewer runs: one run per fold).
    """

    def __init__(self, n_components: float | int = 0.99, quantile: float = 0.99, n_splits: int = 5) -> None:
        self.n_components = n_components
        self.quantile = quantile
        self.n_splits = n_splits

    # ------------------------------------------------------------------ fitting
    def fit(self, X: Any, groups: Any | None = None) -> InputDomain:
        """Fit on the training windows; ``groups`` (the run of each row) calibrates the threshold."""
        from sklearn.model_selection import GroupKFold

        X = self._check(X, "fit")
        if not 0.5 < self.quantile < 1.0:
            raise BadInputError(f"InputDomain: quantile must lie in (0.5, 1), not {self.quantile}")
        center, precision, n_components = self._fit_arrays(X)
        groups = None if groups is None else np.asarray(groups)
        n_groups = 0 if groups is None else int(np.unique(groups).size)
        if n_groups >= 2:
            held_out = np.empty(X.shape[0])
            k = min(int(self.n_splits), n_groups)
            for train, test in GroupKFold(n_splits=k).split(X, groups=groups):
                c, p, _ = self._fit_arrays(X[train])
                held_out[test] = _score(X[test], c, p)
            self.calibration_ = f"runs held out ({k} folds of {n_groups} runs)"
        else:
            held_out = _score(X, center, precision)
            self.calibration_ = "training revolutions (one run: no run to hold out; the threshold is low)"
        self.threshold_ = float(np.quantile(held_out, self.quantile))
        self.held_out_scores_ = np.quantile(held_out, [0.5, 0.9, 0.99, 1.0])
        self.center_ = center
        self.precision_ = precision
        self.n_components_ = n_components
        self.n_features_in_ = int(X.shape[1])
        self.n_samples_ = int(X.shape[0])
        return self

    def _fit_arrays(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """The centre and the precision of the probabilistic PCA, folded with the standardisation.

        score(x) = (x − centre)ᵀ · precision · (x − centre) / n_inputs, in float64: the form the
        stream computes with one product per revolution.
        """
        from sklearn.decomposition import PCA

        mean = X.mean(axis=0)
        scale = X.std(axis=0)
        scale[scale < 1e-9 * max(float(scale.max()), 1e-30)] = 1.0  # a constant input: no scaling
        Z = (X - mean) / scale
        n_max = min(X.shape[0] - 1, X.shape[1])
        n_components = self.n_components
        if isinstance(n_components, int) and n_components >= n_max:
            n_components = max(1, n_max - 1)
        # the covariance eigendecomposition: n revolutions ≫ p inputs, 6x faster than the full SVD here
        pca = PCA(n_components=n_components, svd_solver="covariance_eigh").fit(Z)
        if pca.noise_variance_ <= 0:  # all variance explained: give the rest a floor
            pca.noise_variance_ = 1e-6 * float(pca.explained_variance_.min())
        precision = pca.get_precision() / np.outer(scale, scale)
        center = mean + scale * pca.mean_
        return center, precision, int(pca.n_components_)

    # ------------------------------------------------------------------ use
    def score(self, X: Any) -> np.ndarray:
        """Squared Mahalanobis distance per input (≈ 1 for a typical training window), one per row."""
        self._fitted()
        return _score(self._check(X, "score"), self.center_, self.precision_)

    def out_of_domain(self, X: Any) -> np.ndarray:
        """True where the score exceeds the threshold calibrated on runs held out."""
        return self.score(X) > self.threshold_

    def score_one(self, x: np.ndarray) -> float:
        """The score of one window (a flat float array): the stream's per-revolution call."""
        d = x - self.center_
        return float(d @ (self.precision_ @ d)) / d.size

    def describe(self) -> dict[str, Any]:
        self._fitted()
        return {
            "kind": "Mahalanobis distance on a probabilistic PCA of the standardised windows",
            "n_components": self.n_components_,
            "n_inputs": self.n_features_in_,
            "threshold": self.threshold_,
            "quantile": self.quantile,
            "calibration": self.calibration_,
            "held_out_score_quantiles": {
                "p50": float(self.held_out_scores_[0]),
                "p90": float(self.held_out_scores_[1]),
                "p99": float(self.held_out_scores_[2]),
                "max": float(self.held_out_scores_[3]),
            },
        }

    # ------------------------------------------------------------------ checks
    def _fitted(self) -> None:
        if not hasattr(self, "threshold_"):
            raise BadInputError("InputDomain: not fitted")

    def _check(self, X: Any, what: str) -> np.ndarray:
        X = np.asarray(last_windows(X), dtype=np.float64)
        if X.ndim != 2 or X.shape[0] == 0:
            raise BadInputError(f"InputDomain.{what}: expected windows of shape (n, inputs), got {X.shape}")
        if what == "fit" and X.shape[0] < 3:
            raise BadInputError(f"InputDomain.fit: {X.shape[0]} revolutions, too few to fit a domain")
        if hasattr(self, "n_features_in_") and what != "fit" and X.shape[1] != self.n_features_in_:
            raise BadInputError(
                f"InputDomain.{what}: {X.shape[1]} inputs, the domain was fitted on {self.n_features_in_}"
            )
        if not np.isfinite(X).all():
            raise BadInputError(f"InputDomain.{what}: windows with NaN or infinity")
        return X


def _score(X: np.ndarray, center: np.ndarray, precision: np.ndarray) -> np.ndarray:
    D = X - center
    return np.einsum("ij,ij->i", D @ precision, D) / X.shape[1]


__all__ = ["InputDomain", "last_windows"]
