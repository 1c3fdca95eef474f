"""How far to trust each revolution's estimate, online: its 90 % interval and its domain check.

A registered model carries ``interval_`` (``models.conformal.ConformalInterval``: the estimate ±
one half-width per force) and ``domain_`` (``models.domain.InputDomain``: the squared Mahalanobis
distance of the windows it reads, ≈ 1 typical, and its threshold). ``ForceModels.predictor()``
adds both to every revolution's forces (``Prediction.trust``); they are what
``ForceEstimator.predict_with_trust`` gives on the same windows. A model from an older registry
has neither: its interval and score are NaN and it is never out of domain.

Why not ``InputDomain.score_one``: one dense product with the precision per force is three
matrix–vector products of up to 213 × 213 per revolution, ~25 µs on this machine with warm caches
and twice that once the segment filter has evicted them. The precision of a probabilistic PCA is a
diagonal minus a low-rank term, P = D − BᵀB (B: one row per component), so the score is
(Σ Dᵢ dᵢ² − |B d|²) / p with d = x − centre: six numpy calls for all forces at once
(``DomainScores``), exact to float64 rounding (~1e-12 relative, tested). The decomposition is
recovered from P itself (``low_rank_form``) and checked; a precision that is not of that form is
scored densely.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from tirelake.models.conformal import ConformalInterval
from tirelake.models.domain import InputDomain

LOW_RANK_TOLERANCE = 1e-10  # largest |D − BᵀB − P| / max|P| accepted for the low-rank form


class ForceTrust(NamedTuple):
    """One force's interval (N) and domain check for one revolution."""

    lo_n: float
    hi_n: float
    domain_score: float  # squared Mahalanobis distance per input, ≈ 1 typical; NaN: no domain check
    out_of_domain: bool  # domain_score above the model's threshold (the estimate is still given)

    def without_interval(self) -> ForceTrust:
        """The same check with no interval: for a revolution whose force is not given."""
        return self._replace(lo_n=math.nan, hi_n=math.nan)


NO_TRUST = ForceTrust(math.nan, math.nan, math.nan, False)


class Prediction(dict):
    """One revolution's forces ``{force: N}`` (a plain dict to read) with ``trust``: {force: ForceTrust}."""

    __slots__ = ("trust",)

    def __init__(self, forces: Mapping[str, float], trust: dict[str, ForceTrust]) -> None:
        super().__init__(forces)
        self.trust = trust


def domain_of(estimator: Any) -> InputDomain | None:
    """The model's fitted ``domain_``, None for a model without one (an older registry)."""
    domain = getattr(estimator, "domain_", None)
    ok = domain is not None and all(hasattr(domain, a) for a in ("center_", "precision_", "threshold_"))
    return domain if ok else None


def interval_of(estimator: Any) -> ConformalInterval | None:
    """The model's calibrated ``interval_``, None for a model without one."""
    interval = getattr(estimator, "interval_", None)
    return interval if interval is not None and hasattr(interval, "half_width_n") else None


def low_rank_form(precision: np.ndarray, n_components: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(D, B) with precision = diag(D) − BᵀB and B of ``n_components`` rows, or None if it is not so.

    BᵀB has rank q, so its diagonal follows from its off-diagonal entries, which are −P's: split
    the inputs in three interleaved groups; for a group G₁ and the two others G₂, G₃,
    (BᵀB)[G₁,G₁] = M[G₁,G₂] · pinv_q(M[G₃,G₂]) · M[G₃,G₁] with M = −P off the diagonal (every
    block used lies off the diagonal). B is then the top q of BᵀB's eigen-decomposition. The
    result is checked against P; anything that does not reproduce it is refused.
    """
    p, q = precision.shape[0], int(n_components)
    if q < 1 or 3 * q > p:
        return None
    m = -np.asarray(precision, dtype=np.float64)
    groups = [np.arange(k, p, 3) for k in range(3)]
    diagonal = np.empty(p)
    for k in range(3):
        g1, g2, g3 = groups[k], groups[(k + 1) % 3], groups[(k + 2) % 3]
        u, s, vt = np.linalg.svd(m[np.ix_(g3, g2)])
        if not s[q - 1] > 1e-12 * s[0]:
            return None
        pinv = (vt[:q].T / s[:q]) @ u[:, :q].T
        diagonal[g1] = np.einsum("ij,ji->i", m[np.ix_(g1, g2)] @ pinv, m[np.ix_(g3, g1)])
    np.fill_diagonal(m, diagonal)
    w, v = np.linalg.eigh(m)
    b = (v[:, -q:] * np.sqrt(np.clip(w[-q:], 0.0, None))).T
    d = np.diag(precision) + diagonal
    error = np.abs(np.diag(d) - b.T @ b - precision).max()
    if not error <= LOW_RANK_TOLERANCE * np.abs(precision).max():
        return None
    return d, b


class DomainScores:
    """The domain scores of several models from one revolution's (3, n_points) windows, fused.

    ``columns``: per model, the flat indices of the windows it reads (its axes' rows); ``domains``:
    their ``InputDomain``. The windows enter as float32 and are read in float64, as
    ``InputDomain.score`` reads them. With P = diag(D) − BᵀB and d = x − c, a model's score is
    (Σ Dᵢ xᵢ² − 2 Σ Dᵢ cᵢ xᵢ + Σ Dᵢ cᵢ² − |B x − B c|²) / p: everything but the last square is
    linear in v = [x, x², 1]. So one product of a matrix over v gives every model's diagonal part
    and its z = B d; z squared in place, and one product with the block sums (÷ p folded in) gives
    the scores: six numpy calls for all models, whatever their number (each call costs ~2 µs here,
    whatever its size). Models whose precision is not of that form are scored with ``score_one``.
    """

    def __init__(self, columns: Sequence[np.ndarray], domains: Sequence[InputDomain]) -> None:
        fused, self._dense = [], []
        for k, (cols, domain) in enumerate(zip(columns, domains, strict=True)):
            form = low_rank_form(domain.precision_, getattr(domain, "n_components_", 0))
            if form is None or not (form[0] > 0).all():
                self._dense.append((k, np.asarray(cols), domain))
            else:
                fused.append((k, np.asarray(cols), domain.center_, *form))
        self.n = len(domains)
        self.n_fused = len(fused)
        self._order = [k for k, *_ in fused] + [k for k, *_ in self._dense]
        if fused:
            self._fuse(fused)

    def _fuse(self, fused: list) -> None:
        width = int(max(cols.max() for _, cols, *_ in fused)) + 1  # the flat windows' length
        self._v = np.ones(2 * width + 1)  # x, x², 1
        self._x, self._x2 = self._v[:width], self._v[width : 2 * width]
        n_z = sum(b.shape[0] for *_, b in fused)
        rows = np.zeros((n_z + len(fused), 2 * width + 1))
        sums = np.zeros((len(fused), n_z + len(fused)))
        at = 0
        for m, (_, cols, center, _, b) in enumerate(fused):  # z rows: B x − B c
            q = b.shape[0]
            rows[at : at + q, cols] = b
            rows[at : at + q, -1] = -(b @ center)
            sums[m, at : at + q] = -1.0 / cols.size
            at += q
        for m, (_, cols, center, d, _) in enumerate(fused):  # the diagonal part, one row per model
            rows[n_z + m, cols] = -2.0 * d * center
            rows[n_z + m, width + cols] = d
            rows[n_z + m, -1] = float(d @ center**2)
            sums[m, n_z + m] = 1.0 / cols.size
        self._rows, self._sums = rows, sums
        self._out = np.empty(rows.shape[0])
        self._z = self._out[:n_z]

    def __call__(self, windows: np.ndarray) -> list[float]:
        """The scores, one per model in the order given (NaN where the windows are not finite)."""
        scores: list[float] = []
        if self.n_fused:
            x = self._x
            x[...] = windows.reshape(-1)
            np.square(x, out=self._x2)
            np.dot(self._rows, self._v, out=self._out)
            np.square(self._z, out=self._z)
            scores = np.dot(self._sums, self._out).tolist()
        for _, cols, domain in self._dense:
            scores.append(domain.score_one(windows.take(cols)))
        if self._dense:  # back to the order given
            ordered = [math.nan] * self.n
            for k, value in zip(self._order, scores, strict=True):
                ordered[k] = value
            return ordered
        return scores


__all__ = [
    "NO_TRUST",
    "DomainScores",
    "ForceTrust",
    "Prediction",
    "domain_of",
    "interval_of",
    "low_rank_form",
]
