"""Is a revolution like the ones a model was trained on? A Mahalanobis distance on a PCA of the windows.

Why: an estimator answers for any input. Fed windows unlike its training set (a speed it never
saw, free rolling for a model trained on cornering, a patch centred in the wrong place) a network
saturates or extrapolates and still returns a plausible number. The domain check says so per
revolution, next to the estimate, which is still given.

How: the windows (the axes the model reads; for a sequence model its last revolution) are
standardised per input, then the probabilistic PCA model of Tipping & Bishop is fitted, as
scikit-learn's ``PCA`` fits it: a Gaussian whose covariance is the leading components plus an
isotropic noise level for the rest. It is computed from per-run moments (``RunMoments``: count,
sum and cross-product of each run's windows) rather than by a ``PCA`` of each fold's windows:
every fit pools whole runs, and a training stage fits 42 checks of six PCAs each (0.05 instead of
0.17 s a check on one core, the same thresholds to 1e-11).

The score is the squared Mahalanobis distance under that covariance (``PCA.get_precision()``),
divided by the number of inputs: about 1 for a typical training window.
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

from dataclasses import dataclass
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
    def fit(self, X: Any, groups: Any | None = None, moments: RunMoments | None = None) -> InputDomain:
        """Fit on the training windows; ``groups`` (the run of each row) calibrates the threshold.

        ``moments``: the per-run moments of a data set these rows are whole runs of (``RunMoments``,
        computed once for all the checks of a stage's folds); without them, or when a run of
        ``groups`` is not whole in them, they are computed from ``X``.
        """
        from sklearn.model_selection import GroupKFold

        X = self._check(X, "fit")
        if not 0.5 < self.quantile < 1.0:
            raise BadInputError(f"InputDomain: quantile must lie in (0.5, 1), not {self.quantile}")
        groups = np.zeros(X.shape[0], np.int64) if groups is None else np.asarray(groups)
        if groups.shape != (X.shape[0],):
            raise BadInputError(f"InputDomain.fit: {groups.shape} run labels for {X.shape[0]} windows")
        runs, codes = np.unique(groups, return_inverse=True)
        if moments is None or not moments.has_whole(runs, np.bincount(codes, minlength=runs.size)):
            moments = RunMoments.of(X, groups)
        slots = moments.slots(runs)  # run code -> its row in the moments
        center, precision, n_components = self._fit_moments(moments, slots)
        n_groups = runs.size
        if n_groups >= 2:
            held_out = np.empty(X.shape[0])
            k = min(int(self.n_splits), n_groups)
            for train, test in GroupKFold(n_splits=k).split(X, groups=codes):
                c, p, _ = self._fit_moments(moments, slots[np.unique(codes[train])])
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

    def _fit_moments(self, moments: RunMoments, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """The centre and the precision of the probabilistic PCA of the runs ``slots``, folded with
        the standardisation.

        score(x) = (x − centre)ᵀ · precision · (x − centre) / n_inputs, in float64: the form the
        stream computes with one product per revolution. The PCA is scikit-learn's
        (``svd_solver="covariance_eigh"``: the eigendecomposition of the standardised windows'
        covariance, n − 1 in the denominator; components up to the share of variance asked;
        the noise level the mean of the other eigenvalues; the precision Tipping & Bishop's)
        computed from the runs' moments instead of their windows: each fold of a check, and each
        check of a stage, pools whole runs, so one pass over the windows serves them all.
        """
        n, mean, cov = moments.pooled(slots)
        if n < 3:
            raise BadInputError(f"InputDomain.fit: {n} revolutions, too few to fit a domain")
        scale = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        scale[scale < 1e-9 * max(float(scale.max()), 1e-30)] = 1.0  # a constant input: no scaling
        p = mean.size
        cov_z = cov / np.outer(scale, scale) * (n / (n - 1))
        variance, vectors = np.linalg.eigh(cov_z)
        variance, vectors = variance[::-1], vectors[:, ::-1]
        variance[variance < 0.0] = 0.0
        k = self._components(variance, min(n - 1, p), n)
        noise = float(np.mean(variance[k:])) if k < min(p, n) else 0.0
        kept = variance[:k]
        if noise <= 0:  # all variance explained: give the rest a floor
            noise = 1e-6 * float(kept.min()) if kept.min() > 0 else 1e-12 * max(float(kept.max()), 1e-30)
        kept = np.maximum(kept, noise)  # sklearn's max(λ − σ², 0): a component no louder than the noise
        components = vectors[:, :k]
        precision_z = (components * (1.0 / kept - 1.0 / noise)) @ components.T
        precision_z[np.diag_indices(p)] += 1.0 / noise
        return mean, precision_z / np.outer(scale, scale), int(k)

    def _components(self, variance: np.ndarray, n_max: int, n: int) -> int:
        """How many components: a count (kept below the data's rank), or the first reaching a share."""
        wanted = self.n_components
        if isinstance(wanted, (int, np.integer)) and not isinstance(wanted, bool):
            if wanted < 1:
                raise BadInputError(f"InputDomain: n_components must be at least 1, not {wanted}")
            return int(max(1, n_max - 1) if wanted >= n_max else wanted)
        share = float(wanted)
        if not 0.0 < share < 1.0:
            raise BadInputError(f"InputDomain: n_components as a share must lie in (0, 1), not {wanted}")
        total = float(variance.sum())
        if total <= 0:
            return 1
        reached = np.searchsorted(np.cumsum(variance / total), share, side="right") + 1
        return int(min(reached, variance.size, n))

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


@dataclass(frozen=True)
class RunMoments:
    """Per run: the count, the sum and the cross-product of its windows (about a common reference).

    Every fit of a domain pools whole runs (a fold's training runs, a check's calibration folds),
    so the moments of any such pool are sums of these, and one pass over the windows (one
    product per run) replaces a covariance per fold: 42 checks of 6 fits each in a training
    stage. The reference is the windows' mean, so the pooled covariance subtracts no large
    numbers (the same digits as the windows' own covariance to ~1e-12).
    """

    runs: np.ndarray  # the run labels, sorted
    counts: np.ndarray  # (runs,) windows per run
    sums: np.ndarray  # (runs, inputs) sums of (window − reference)
    products: np.ndarray  # (runs, inputs, inputs) cross-products of (window − reference)
    reference: np.ndarray  # (inputs,) the data set's mean window

    @classmethod
    def of(cls, X: Any, groups: Any) -> RunMoments:
        """The moments of the windows ``X`` (sequences: their last windows), run by run."""
        X = np.asarray(last_windows(X), dtype=np.float64)
        runs, codes = np.unique(np.asarray(groups), return_inverse=True)
        reference = X.mean(axis=0)
        order = np.argsort(codes, kind="stable")
        counts = np.bincount(codes, minlength=runs.size)
        bounds = np.concatenate([[0], np.cumsum(counts)])
        p = X.shape[1]
        sums = np.empty((runs.size, p))
        products = np.empty((runs.size, p, p))
        for i in range(runs.size):
            D = X[order[bounds[i] : bounds[i + 1]]] - reference
            sums[i] = D.sum(axis=0)
            products[i] = D.T @ D
        return cls(runs, counts, sums, products, reference)

    def has_whole(self, runs: np.ndarray, counts: np.ndarray) -> bool:
        """True when each of ``runs`` is here with exactly ``counts`` windows (a whole run)."""
        at = np.searchsorted(self.runs, runs)
        if (at >= self.runs.size).any():
            return False
        return bool((self.runs[at] == runs).all() and (self.counts[at] == counts).all())

    def slots(self, runs: np.ndarray) -> np.ndarray:
        """The rows of ``runs`` in these moments."""
        return np.searchsorted(self.runs, runs)

    def pooled(self, slots: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """Count, mean and covariance (n in the denominator, as ``np.std``) of the runs ``slots``."""
        weights = np.zeros(self.runs.size)
        weights[slots] = 1.0
        n = int(self.counts[slots].sum())
        shift = weights @ self.sums / n
        p = shift.size
        cov = (weights @ self.products.reshape(self.runs.size, p * p)).reshape(p, p) / n - np.outer(
            shift, shift
        )
        return n, self.reference + shift, (cov + cov.T) / 2


def _score(X: np.ndarray, center: np.ndarray, precision: np.ndarray) -> np.ndarray:
    D = X - center
    return np.einsum("ij,ij->i", D @ precision, D) / X.shape[1]


__all__ = ["InputDomain", "RunMoments", "last_windows"]
