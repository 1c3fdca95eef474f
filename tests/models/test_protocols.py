"""The evaluation protocols: disjoint and covering splits, whole runs and days held out, clear limits."""

from __future__ import annotations

import numpy as np
import pytest

from tirelake.errors import BadInputError
from tirelake.models import (
    build_dataset,
    dataset_for,
    evaluate,
    grouped_kfold,
    kfold,
    leave_one_day_out,
    make_estimator,
    paper_split,
)
from tirelake.models.base import ForceEstimator


class _Mean(ForceEstimator):
    """Predicts the training mean: the protocols' bookkeeping is under test, not a model."""

    method = "mean"

    def _fit_scaled(self, X, y, X_val, y_val):
        self.mean_ = float(np.mean(y))

    def _predict_scaled(self, X):
        return np.full(X.shape[0], self.mean_)


@pytest.fixture(scope="module")
def fz(tiny_table):
    return build_dataset(tiny_table, "Fz")


def _assert_partition(fold, n: int | None = None):
    sets = [set(fold.train_index), set(fold.val_index), set(fold.test_index)]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    if n is not None:
        assert set().union(*sets) == set(range(n))


def test_paper_split_is_70_15_15_disjoint_and_covering(fz):
    r = paper_split(fz, _Mean())
    (fold,) = r.folds
    _assert_partition(fold, len(fz))
    assert (fold.n_train, fold.n_val, fold.n_test) == pytest.approx(
        (0.70 * len(fz), 0.15 * len(fz), 0.15 * len(fz)), abs=1
    )
    assert r.model is not None and fold.val_nrms is not None
    m = r.metrics()
    assert {
        "paper/test_nrms",
        "paper/val_nrms",
        "paper/test_rmse_n",
        "paper/train_seconds",
        "paper/n_train",
    } <= set(m)


def test_kfold_tests_every_revolution_once_and_validates_inside_training(fz):
    r = kfold(fz, _Mean(), n_splits=10)
    assert len(r.folds) == 10
    tested = np.concatenate([f.test_index for f in r.folds])
    assert sorted(tested) == list(range(len(fz)))
    for f in r.folds:
        _assert_partition(f, len(fz))  # validation carved from the training part, never the test fold
    s = r.summary()
    assert s["nrms_min"] <= s["nrms_mean"] <= s["nrms_max"]


def test_grouped_folds_never_share_a_run(fz):
    r = grouped_kfold(fz, _Mean(), n_splits=10)
    assert len(r.folds) == 10 and r.note == ""
    tested = np.concatenate([f.test_index for f in r.folds])
    assert sorted(tested) == list(range(len(fz)))
    for f in r.folds:
        _assert_partition(f)
        test_runs = set(fz.groups[f.test_index])
        assert test_runs.isdisjoint(fz.groups[f.train_index])
        assert test_runs.isdisjoint(fz.groups[f.val_index])
        # validation is whole runs of the training part too
        assert set(fz.groups[f.val_index]).isdisjoint(fz.groups[f.train_index])
        assert f.held_out.startswith("runs ")


def test_grouped_with_fewer_runs_than_folds_reduces_k_and_says_so(tiny_table):
    fx = build_dataset(tiny_table, "Fx")  # 4 driving runs
    assert fx.n_groups == 4
    r = grouped_kfold(fx, _Mean(), n_splits=10)
    assert len(r.folds) == 4
    assert "only 4 runs for 10 folds" in r.note and "leave one run out" in r.note
    assert all(len(set(fx.groups[f.test_index])) == 1 for f in r.folds)
    assert all("random revolutions" in f.note for f in r.folds)  # 3 training runs: too few to hold one out
    with pytest.raises(BadInputError, match="only 4 runs for 10 folds"):
        grouped_kfold(fx, _Mean(), n_splits=10, few_groups="error")


def test_lodo_folds_are_days(fz):
    r = leave_one_day_out(fz, _Mean())
    assert len(r.folds) == fz.n_days == 3
    for f in r.folds:
        _assert_partition(f)
        (day,) = set(fz.days[f.test_index])
        assert f.held_out == f"day {day}"
        assert day not in set(fz.days[f.train_index]) | set(fz.days[f.val_index])
        assert f.n_test == int(np.sum(fz.days == day))


def test_too_small_campaigns_are_refused_by_name(make_table):
    one_run = build_dataset(make_table({"r1": list(range(8))}), "Fz", maneuvers=None)
    with pytest.raises(BadInputError, match="only 8 revolutions for 10 folds"):
        kfold(one_run, _Mean())
    with pytest.raises(BadInputError, match="only 1 run"):
        grouped_kfold(one_run, _Mean())
    with pytest.raises(BadInputError, match="one day"):
        leave_one_day_out(one_run, _Mean())


def test_evaluate_runs_all_protocols_side_by_side(fz):
    results = evaluate(fz, make_estimator("physics", dataset=fz), options={"kfold": {"n_splits": 5}})
    assert list(results) == ["paper", "kfold", "grouped", "lodo"]
    assert len(results["kfold"].folds) == 5
    preds = results["grouped"].predictions(fz)
    assert preds.height == len(fz)
    assert {"run", "revolution", "fold", "measured_n", "estimated_n", "residual_n"} <= set(preds.columns)
    metrics = {k: v for r in results.values() for k, v in r.metrics().items()}
    assert all(np.isfinite(v) for v in metrics.values())
    assert "grouped/nrms_mean" in metrics and "lodo/nrms_max" in metrics
    with pytest.raises(BadInputError, match="unknown protocol"):
        evaluate(fz, _Mean(), protocols=["holdout"])


def test_validation_runs_are_drawn_from_every_maneuver(tiny_table):
    """Every labelled revolution (the registered role): early stopping must see every maneuver.

    Drawn from all runs at once, a validation set could be free rolling only, where Fy and Fx
    are ≈ 0: no signal to stop on."""
    from tirelake.models.protocols import plan_grouped, plan_lodo

    ds = dataset_for(tiny_table, "Fy", "nn", maneuvers=None)
    maneuver = ds.keys["maneuver"].to_numpy()
    for plan in (plan_grouped(ds, n_splits=5), plan_lodo(ds)):
        for fold in plan.folds:
            trained = set(maneuver[fold.train])
            for kind in trained:
                runs = np.unique(
                    ds.groups[np.union1d(fold.train, fold.val)][
                        maneuver[np.union1d(fold.train, fold.val)] == kind
                    ]
                )
                if runs.size >= 3:
                    assert kind in set(maneuver[fold.val]), (plan.protocol, fold.fold, kind)
                else:  # a scarce maneuver's runs all stay to train on
                    assert kind not in set(maneuver[fold.val]), (plan.protocol, fold.fold, kind)
            assert not set(ds.groups[fold.train]) & set(ds.groups[fold.val])


def test_one_maneuver_draws_the_validation_runs_as_before(fz):
    """The paper's Fy (cornering) and Fx (driving) sets: one stratum, the same draw as always."""
    import dataclasses

    import polars as pl

    from tirelake.models.protocols import _carve_runs

    single = dataclasses.replace(fz, keys=fz.keys.with_columns(pl.lit("cornering").alias("maneuver")))
    train = np.arange(len(single))
    fit, val, _ = _carve_runs(single, train, 0.15, np.random.default_rng(7))
    rng, chosen, count = np.random.default_rng(7), [], 0
    for name in rng.permutation(np.unique(single.groups))[:-1]:  # the draw before maneuvers counted
        if count >= 0.15 * train.size:
            break
        chosen.append(name)
        count += int(np.sum(single.groups == name))
    assert set(single.groups[val]) == set(chosen) and fit.size + val.size == train.size


def test_a_protocol_the_data_cannot_run_is_na_with_its_reason_and_the_others_run(make_table):
    """In training (``evaluate`` / ``submit_protocols``) a protocol the campaign cannot run — one
    run, one day, fewer revolutions than folds — is no fold and NaN numbers with the reason as its
    note; the paper split still runs. Called alone, each protocol still refuses (test above)."""
    one_run = build_dataset(make_table({"r1": list(range(8))}), "Fz", maneuvers=None)
    results = evaluate(one_run, _Mean())
    assert results["paper"].available and len(results["paper"].folds) == 1
    for name, reason in (
        ("kfold", "only 8 revolutions for 10 folds"),
        ("grouped", "only 1 run"),
        ("lodo", "one day"),
    ):
        r = results[name]
        assert not r.available and r.folds == [] and r.note.startswith("n/a: ") and reason in r.note, r.note
        assert np.isnan(r.summary()["nrms_mean"]) and r.summary()["n_folds"] == 0
        assert r.metrics() == {f"{name}/n_folds": 0.0}  # the tracking server takes no NaN: no fold, said
        assert r.predictions(one_run).height == 0 and "residual_n" in r.predictions(one_run).columns
    assert results["kfold"].n_splits_requested == 10
    with pytest.raises(BadInputError, match="too few for a 70/15/15 split"):
        evaluate(build_dataset(make_table({"r1": list(range(5))}), "Fz", maneuvers=None), _Mean())
