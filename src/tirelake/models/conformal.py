"""Prediction intervals that hold on a run never seen: conformal prediction calibrated by run.

Why by run: neighbouring revolutions of one run are near-copies, so residuals on revolutions a
model was trained next to are far smaller than on a new run; an interval calibrated on them would
cover far less than it says. The conformity scores here are the absolute residuals of *out-of-fold*
predictions of the grouped protocol: every revolution estimated by a model that never saw its run.

How: MAPIE's split conformal regressor (``SplitConformalRegressor``, its finite-sample quantile) is
conformalised on those out-of-fold predictions. Its base regressor is the identity on a given
estimate (``GivenEstimate``): the estimate comes from the force model, the calibration from MAPIE.
The interval of a new revolution is then the registered model's estimate ± a calibrated width: the
"CV" form of cross-conformal prediction (Barber et al. 2021, *Predictive inference with the
jackknife+*), which needs one model online, not one per fold.

The width is one number per force and model by default (MAPIE's absolute score). With
``adaptive=True`` it grows with the force: MAPIE's residual-normalised score (Lei et al. 2018)
divides each residual by a predicted scale exp(a + b·F̂ + c·|F̂|), a linear model of the log
residual on the estimate, fitted by MAPIE on a quarter of the calibration residuals; the estimate
fed to the scale is held to the range of the calibration estimates. Why it is not the default: on
a campaign with few runs of a regime (the paper's 4 driving runs for Fx), the scale learned from
the other folds does not carry to a fold of bad fits, and the held-out coverage fell to 61 % on the
smoke campaign where one width kept 88 %. What one width costs is conditional coverage: on the
smoke campaign's Fy, 79 % of cornering and 99.6 % of free-rolling revolutions of runs held out
(adaptive: 83 % and 93 %). The registered role reports coverage by maneuver for that reason.

The coverage promised is marginal, over the revolutions of runs like the calibration runs; a
revolution out of domain (``models.domain``) has no promise at all, which is why both are reported
together.

``held_out_coverage`` measures what the interval does on runs never seen, without refitting: for
each fold, the half-width is calibrated on the out-of-fold residuals of the *other* folds and
applied to this fold's. MAPIE's ``regression_coverage_score`` and ``regression_mean_width_score``
count it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin

from tirelake.errors import BadInputError


class GivenEstimate(RegressorMixin, BaseEstimator):
    """MAPIE's base regressor over an estimate already made: the input's one column is the estimate."""

    def fit(self, X: Any, y: Any = None) -> GivenEstimate:
        self.n_features_in_ = 1
        return self

    def predict(self, X: Any) -> np.ndarray:
        return np.asarray(X, dtype=np.float64)[:, 0]


def scale_inputs(estimate: np.ndarray) -> np.ndarray:
    """MAPIE's input: the estimate (column 0, read by ``GivenEstimate``) and its magnitude; the
    residual scale is a linear function of both."""
    return np.stack([estimate, np.abs(estimate)], axis=1)


class ConformalInterval(BaseEstimator):
    """A force's interval ``estimate ± quantile_ · scale(estimate)`` at ``confidence`` (see the module)."""

    def __init__(self, confidence: float = 0.9, adaptive: bool = False, random_state: int = 0) -> None:
        self.confidence = confidence
        self.adaptive = adaptive
        self.random_state = random_state

    def fit(self, measured: Any, held_out_estimate: Any) -> ConformalInterval:
        """Calibrate on labels and their out-of-fold (held-out run) estimates, with MAPIE."""
        from mapie.conformity_scores import AbsoluteConformityScore, ResidualNormalisedScore
        from mapie.regression import SplitConformalRegressor
        from sklearn.linear_model import LinearRegression

        y, y_hat = _pair(measured, held_out_estimate)
        if not 0.0 < self.confidence < 1.0:
            raise BadInputError(f"ConformalInterval: confidence must lie in (0, 1), not {self.confidence}")
        minimum = 20 if self.adaptive else 2
        if y.size < minimum:
            raise BadInputError(
                f"ConformalInterval: {y.size} held-out estimates, too few to calibrate (at least {minimum})"
            )
        score = (
            ResidualNormalisedScore(LinearRegression(), split_size=0.25, random_state=self.random_state)
            if self.adaptive
            else AbsoluteConformityScore()
        )
        X = scale_inputs(y_hat)
        mapie = SplitConformalRegressor(
            GivenEstimate().fit(None), confidence_level=self.confidence, conformity_score=score, prefit=True
        ).conformalize(X, y)
        self.estimate_range_ = (float(y_hat.min()), float(y_hat.max()))
        self.median_estimate_ = float(np.median(y_hat))
        if self.adaptive:
            residual = score.residual_estimator_
            self.scale_coef_ = np.asarray(residual.coef_, dtype=np.float64).ravel()
            self.scale_intercept_ = float(residual.intercept_)
            self.eps_ = float(score.eps)
        else:
            self.scale_coef_ = np.zeros(2)
            self.scale_intercept_ = 0.0
            self.eps_ = 0.0
        points, bounds = mapie.predict_interval(scale_inputs(y_hat[:1]))
        self.quantile_ = float(bounds[0, 1, 0] - points[0]) / float(self._scale(y_hat[:1])[0])
        self.n_calibration_ = int(y.size)
        self._check_against(mapie, y_hat)
        return self

    def _scale(self, estimate: np.ndarray) -> np.ndarray:
        held = np.clip(estimate, *self.estimate_range_)
        z = self.scale_intercept_ + scale_inputs(held) @ self.scale_coef_
        return np.maximum(np.exp(z), self.eps_) if self.adaptive else np.ones_like(held)

    def _check_against(self, mapie, y_hat: np.ndarray) -> None:
        """The bounds computed here must be MAPIE's own (a changed MAPIE must not pass silently)."""
        probe = np.quantile(y_hat, [0.05, 0.5, 0.95])
        _, bounds = mapie.predict_interval(scale_inputs(probe))
        lo, hi = self.bounds(probe)
        if not (np.allclose(lo, bounds[:, 0, 0], rtol=1e-9, atol=1e-9) and np.allclose(hi, bounds[:, 1, 0])):
            raise RuntimeError("ConformalInterval: the interval disagrees with MAPIE's predict_interval")

    def half_width(self, estimate: Any) -> np.ndarray:
        """Half the interval's width, in newtons, for each estimate."""
        if not hasattr(self, "quantile_"):
            raise BadInputError("ConformalInterval: not calibrated")
        return self.quantile_ * self._scale(np.asarray(estimate, dtype=np.float64))

    def half_width_one(self, estimate: float) -> float:
        """The stream's per-revolution call: the half-width for one estimate, in plain floats."""
        held = min(max(estimate, self.estimate_range_[0]), self.estimate_range_[1])
        if not self.adaptive:
            return self.quantile_
        z = self.scale_intercept_ + self.scale_coef_[0] * held + self.scale_coef_[1] * abs(held)
        return self.quantile_ * max(math.exp(z), self.eps_)

    @property
    def half_width_n(self) -> float:
        """The half-width at the middle of the calibration estimates (the typical one)."""
        return float(self.half_width(np.array([self.median_estimate_]))[0])

    def bounds(self, estimate: Any) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) in newtons around the estimates."""
        estimate = np.asarray(estimate, dtype=np.float64)
        half = self.half_width(estimate)
        return estimate - half, estimate + half

    def describe(self) -> dict[str, Any]:
        low, high = self.estimate_range_
        return {
            "kind": "split conformal on out-of-fold estimates of runs held out (MAPIE, "
            + (
                "residual-normalised score: width grows with the force)"
                if self.adaptive
                else "absolute score)"
            ),
            "confidence": self.confidence,
            "quantile": self.quantile_,
            "scale": {
                "intercept": self.scale_intercept_,
                "coef_estimate": float(self.scale_coef_[0]),
                "coef_magnitude": float(self.scale_coef_[1]),
                "estimate_range_n": [low, high],
            },
            "half_width_n": self.half_width_n,  # at the median calibration estimate
            "half_width_at_range_ends_n": [
                float(self.half_width(np.array([low]))[0]),
                float(self.half_width(np.array([high]))[0]),
            ],
            "n_calibration": self.n_calibration_,
        }


@dataclass(frozen=True)
class Coverage:
    """What intervals did on revolutions never used to calibrate them."""

    coverage: float  # share of revolutions whose measured force lies in the interval
    width_mean_n: float
    n: int
    per_fold: tuple[float, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "coverage": self.coverage,
            "width_mean_n": self.width_mean_n,
            "n": self.n,
            "coverage_min_fold": min(self.per_fold) if self.per_fold else float("nan"),
            "coverage_max_fold": max(self.per_fold) if self.per_fold else float("nan"),
        }


def coverage_of(measured: Any, lo: Any, hi: Any) -> tuple[float, float]:
    """(coverage, mean width) of intervals, counted by MAPIE's regression metrics."""
    from mapie.metrics.regression import regression_coverage_score, regression_mean_width_score

    y = np.asarray(measured, dtype=np.float64)
    intervals = np.stack([np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)], axis=1)[
        :, :, None
    ]
    return (
        float(regression_coverage_score(y, intervals)[0]),
        float(regression_mean_width_score(intervals)[0]),
    )


def held_out_coverage(
    measured: Any,
    held_out_estimate: Any,
    folds: Sequence[np.ndarray],
    confidence: float,
    targets: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
    adaptive: bool = False,
) -> Coverage:
    """Coverage on runs never seen: each fold's interval calibrated on the other folds only.

    ``folds``: the test indices of each fold (into ``measured``/``held_out_estimate``, the
    out-of-fold estimates of a grouped protocol). ``targets``: optionally, per fold, (measured,
    estimate) of other revolutions to apply that fold's interval to (the day held out: estimates
    of the leave-one-day-out model, calibrated on the runs of the other days).
    """
    y, y_hat = _pair(measured, held_out_estimate)
    covered = widths = 0.0
    n = 0
    per_fold = []
    for k, test in enumerate(folds):
        rest = np.setdiff1d(np.arange(y.size), test)
        if rest.size < 2:
            raise BadInputError("held_out_coverage: a fold leaves fewer than 2 estimates to calibrate on")
        interval = ConformalInterval(confidence, adaptive).fit(y[rest], y_hat[rest])
        ty, te = (y[test], y_hat[test]) if targets is None else _pair(*targets[k])
        if ty.size == 0:
            continue
        lo, hi = interval.bounds(te)
        cov, width = coverage_of(ty, lo, hi)
        per_fold.append(cov)
        covered += cov * ty.size
        widths += width * ty.size
        n += ty.size
    if n == 0:
        raise BadInputError("held_out_coverage: no revolution to measure coverage on")
    return Coverage(covered / n, widths / n, n, tuple(per_fold))


def _pair(measured: Any, estimate: Any) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(measured, dtype=np.float64).ravel()
    y_hat = np.asarray(estimate, dtype=np.float64).ravel()
    if y.size != y_hat.size:
        raise BadInputError(f"{y.size} measured forces but {y_hat.size} estimates")
    if not (np.isfinite(y).all() and np.isfinite(y_hat).all()):
        raise BadInputError("measured forces and estimates must be finite to calibrate an interval")
    return y, y_hat


__all__ = ["ConformalInterval", "Coverage", "GivenEstimate", "coverage_of", "held_out_coverage"]
