"""The out-of-domain check and the conformal interval, on data whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.decomposition import PCA

from tirelake.errors import BadInputError
from tirelake.models.conformal import ConformalInterval, held_out_coverage
from tirelake.models.domain import InputDomain


def _runs(n_runs: int, per_run: int, seed: int, offset_scale: float = 1.0, dim: int = 40):
    """Windows of runs: a smooth shape scaled by a per-run level, a per-run offset, and noise."""
    rng = np.random.default_rng(seed)
    angle = np.linspace(-1, 1, dim)
    rows, groups = [], []
    for run in range(n_runs):
        level = rng.uniform(0.5, 2.0)
        offset = offset_scale * rng.normal(size=dim) * 0.05
        for _ in range(per_run):
            a = level * (1 + 0.1 * rng.normal())
            rows.append(a * np.exp(-4 * angle**2) + 0.3 * a * angle + offset + 0.02 * rng.normal(size=dim))
            groups.append(f"run{run}")
    return np.array(rows), np.array(groups)


def test_the_score_is_the_mahalanobis_distance_of_sklearns_probabilistic_pca():
    X, groups = _runs(12, 40, seed=1)
    domain = InputDomain(n_components=5).fit(X, groups)
    # sklearn's log-likelihood on the standardised windows, relative to the centre's, is -score·p/2
    mean, scale = X.mean(axis=0), X.std(axis=0)
    pca = PCA(n_components=5, svd_solver="full").fit((X - mean) / scale)
    probe = _runs(2, 5, seed=2)[0]
    log_like = pca.score_samples((probe - mean) / scale)
    at_centre = pca.score_samples(pca.mean_[None, :])[0]
    expected = -2 * (log_like - at_centre) / X.shape[1]
    assert np.allclose(domain.score(probe), expected, rtol=1e-8)
    assert math.isclose(domain.score_one(probe[0]), domain.score(probe[:1])[0], rel_tol=1e-12)
    assert domain.n_components_ == 5


def test_a_threshold_calibrated_on_runs_held_out_holds_on_new_runs_and_one_on_training_rows_does_not():
    # Revolutions of one run share its offset, so the share above a threshold is counted in runs:
    # many short runs make "about 1 %" measurable.
    X, groups = _runs(60, 20, seed=3)
    new, _ = _runs(60, 20, seed=4)  # other runs of the same process
    by_run = InputDomain(n_components=6).fit(X, groups)
    on_rows = InputDomain(n_components=6).fit(X)  # no runs: calibrated on its own training rows
    false_alarms = by_run.out_of_domain(new).mean()
    assert false_alarms <= 0.03, false_alarms
    assert on_rows.out_of_domain(new).mean() > max(0.03, 2 * false_alarms)
    assert "runs held out" in by_run.calibration_ and "one run" in on_rows.calibration_


def test_windows_unlike_the_training_set_are_out_of_domain():
    X, groups = _runs(15, 40, seed=5)
    domain = InputDomain().fit(X, groups)
    new, _ = _runs(5, 40, seed=6)
    shifted = np.roll(new, 4, axis=1)  # the same shape, the patch centred elsewhere
    louder = 3.0 * new  # a level (speed) never seen
    assert domain.out_of_domain(shifted).mean() > 0.95
    assert domain.out_of_domain(louder).mean() > 0.95
    assert domain.out_of_domain(new).mean() < 0.1


def test_the_domain_refuses_what_it_cannot_score():
    X, groups = _runs(4, 10, seed=7)
    domain = InputDomain().fit(X, groups)
    with pytest.raises(BadInputError, match="fitted on 40"):
        domain.score(X[:, :30])
    bad = X.copy()
    bad[0, 3] = np.nan
    with pytest.raises(BadInputError, match="NaN"):
        domain.score(bad)
    with pytest.raises(BadInputError, match="too few"):
        InputDomain().fit(X[:2])
    with pytest.raises(BadInputError, match="quantile"):
        InputDomain(quantile=1.5).fit(X)
    with pytest.raises(BadInputError, match="not fitted"):
        InputDomain().score(X)
    assert InputDomain().fit(X, groups).score(X.reshape(40, 1, 40)).shape == (40,)  # sequences: last window


def test_the_absolute_interval_is_the_conformal_order_statistic():
    rng = np.random.default_rng(8)
    y = rng.normal(size=501) * 100
    estimate = y + rng.standard_t(3, size=y.size) * 10
    interval = ConformalInterval(0.9).fit(y, estimate)
    k = math.ceil((y.size + 1) * 0.9)  # the k-th smallest residual (Lei et al. 2018)
    expected = np.sort(np.abs(y - estimate))[k - 1]
    assert math.isclose(interval.half_width_n, expected, rel_tol=1e-12)
    lo, hi = interval.bounds(np.array([0.0, 1000.0]))
    assert np.allclose(hi - lo, 2 * expected) and math.isclose(lo[1], 1000.0 - expected)
    assert interval.half_width_one(1000.0) == pytest.approx(expected)


def test_held_out_coverage_is_near_the_confidence_on_exchangeable_runs_and_below_it_when_runs_differ():
    rng = np.random.default_rng(9)
    n_runs, per_run = 40, 50
    y = rng.normal(size=n_runs * per_run) * 500
    run = np.repeat(np.arange(n_runs), per_run)
    folds = [np.flatnonzero(run % 8 == k) for k in range(8)]
    noise = rng.normal(size=y.size) * 20
    coverage = held_out_coverage(y, y + noise, folds, 0.9)
    assert 0.87 <= coverage.coverage <= 0.93
    assert coverage.n == y.size and len(coverage.per_fold) == 8
    assert math.isclose(coverage.width_mean_n, 2 * 1.645 * 20, rel_tol=0.1)
    # a per-run bias the calibration residuals do not have (residuals of training revolutions):
    # an interval calibrated on them covers far less than it says on the runs
    biased = y + noise + np.repeat(rng.normal(size=n_runs) * 60, per_run)
    interval = ConformalInterval(0.9).fit(y, y + noise)
    lo, hi = interval.bounds(biased)
    assert np.mean((y >= lo) & (y <= hi)) < 0.6


def test_an_adaptive_interval_grows_with_the_force_and_covers_both_regimes():
    rng = np.random.default_rng(10)
    small = rng.normal(size=3000) * 20  # free rolling: Fy ≈ 0, small errors
    large = rng.uniform(-6000, 6000, size=3000)  # cornering: errors growing with |F|
    y = np.concatenate([small, large])
    estimate = y + rng.normal(size=y.size) * 10 * np.exp(np.abs(y) / 2000)  # the scale MAPIE models
    regime = np.r_[np.zeros(3000, bool), np.ones(3000, bool)]
    order = rng.permutation(y.size)
    folds = np.array_split(order, 5)
    adaptive = ConformalInterval(0.9, adaptive=True).fit(y, estimate)
    assert adaptive.half_width(np.array([5000.0]))[0] > 5 * adaptive.half_width(np.array([0.0]))[0]
    assert adaptive.half_width_one(5000.0) == pytest.approx(adaptive.half_width(np.array([5000.0]))[0])
    worst = {}
    for flag in (False, True):
        covered = np.zeros(y.size, bool)
        for test in folds:
            rest = np.setdiff1d(np.arange(y.size), test)
            interval = ConformalInterval(0.9, adaptive=flag).fit(y[rest], estimate[rest])
            lo, hi = interval.bounds(estimate[test])
            covered[test] = (y[test] >= lo) & (y[test] <= hi)
        assert 0.87 <= covered.mean() <= 0.93  # both hold marginally
        worst[flag] = min(covered[regime].mean(), covered[~regime].mean())
        if not flag:  # one width: nearly always around free rolling, too seldom in cornering
            assert covered[~regime].mean() > 0.97 and covered[regime].mean() < 0.85
    assert worst[True] > 0.8 and worst[True] > worst[False] + 0.05


def test_the_interval_refuses_what_it_cannot_calibrate():
    with pytest.raises(BadInputError, match="3 measured forces but 2"):
        ConformalInterval().fit([1.0, 2.0, 3.0], [1.0, 2.0])
    with pytest.raises(BadInputError, match="finite"):
        ConformalInterval().fit([1.0, np.nan, 3.0], [1.0, 2.0, 3.0])
    with pytest.raises(BadInputError, match="confidence"):
        ConformalInterval(1.2).fit([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    with pytest.raises(BadInputError, match="too few"):
        ConformalInterval(adaptive=True).fit(np.arange(5.0), np.arange(5.0))
    with pytest.raises(BadInputError, match="not calibrated"):
        ConformalInterval().bounds([1.0])


def test_a_domain_from_shared_run_moments_is_the_domain_from_its_own_windows():
    from tirelake.models.domain import RunMoments

    X, groups = _runs(12, 30, seed=8)
    moments = RunMoments.of(X, groups)
    keep = ~np.isin(groups, ["run3", "run7"])  # a fold's training runs: whole runs of the moments
    shared = InputDomain(n_components=0.99).fit(X[keep], groups[keep], moments=moments)
    own = InputDomain(n_components=0.99).fit(X[keep], groups[keep])
    assert shared.n_components_ == own.n_components_
    assert shared.threshold_ == pytest.approx(own.threshold_, rel=1e-10)
    assert np.allclose(
        shared.precision_, own.precision_, rtol=1e-9, atol=1e-12 * np.abs(own.precision_).max()
    )
    # a run cut short is not whole in the moments: they are not used (the fit is the rows' own)
    part = np.flatnonzero(keep)[5:]
    cut = InputDomain(n_components=0.99).fit(X[part], groups[part], moments=moments)
    alone = InputDomain(n_components=0.99).fit(X[part], groups[part])
    assert cut.threshold_ == pytest.approx(alone.threshold_, rel=1e-10)
    assert cut.threshold_ != pytest.approx(shared.threshold_, rel=1e-6)


def test_the_components_are_chosen_as_sklearns_pca_chooses_them():
    X, groups = _runs(10, 30, seed=9)
    for share in (0.5, 0.9, 0.99, 0.999):
        domain = InputDomain(n_components=share).fit(X, groups)
        Z = (X - X.mean(axis=0)) / X.std(axis=0)
        assert (
            domain.n_components_ == PCA(n_components=share, svd_solver="covariance_eigh").fit(Z).n_components_
        )
    assert InputDomain(n_components=500).fit(X, groups).n_components_ == 39  # a count beyond the rank
    with pytest.raises(BadInputError, match="share"):
        InputDomain(n_components=1.5).fit(X, groups)
    with pytest.raises(BadInputError, match="at least 1"):
        InputDomain(n_components=0).fit(X, groups)
