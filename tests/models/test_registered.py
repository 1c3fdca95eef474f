"""The registered role on the simulated smoke campaign: whole-range models that know where they hold.

The smoke campaign has free rolling at 30, 60 and 90 km/h on three days and cornering at 30 and 60
km/h on days 2 and 3 (docs/simulator.md). A cornering run holds zero slip angle in its first
seconds (the triangular slip wave starts at its middle), so free rolling at 30 and 60 km/h *is*
in a cornering model's domain by its windows, and rightly so; free rolling at 90 km/h is a speed no
cornering run reaches. The campaign of the first test is therefore the smoke campaign's cornering
runs and its free-rolling runs at 90 km/h.
"""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from tirelake.models import SKOPS_TRUSTED_TYPES, build_dataset, make_estimator
from tirelake.models.protocols import grouped_kfold, leave_one_day_out
from tirelake.models.registered import same_samples, train_registered

DOMAIN = {"n_components": 0.999, "quantile": 0.99}


@pytest.fixture(scope="module")
def smoke_table(smoke_lake):
    from tirelake.steps.train import revolutions_for

    return revolutions_for(smoke_lake, None, 71)[0]


def _rmse(residual) -> float:
    return float(np.sqrt(np.mean(np.square(np.asarray(residual)))))


def test_a_fy_model_trained_on_cornering_flags_free_rolling_at_a_speed_it_never_saw(smoke_table):
    fast = pl.col("run").str.contains("_fr_v090_")
    campaign = smoke_table.filter((pl.col("maneuver") == "cornering") | fast)
    cornering = build_dataset(campaign, "Fy", maneuvers=["cornering"])
    free = build_dataset(campaign, "Fy", maneuvers=["free_rolling"])
    assert len(free) > 50 and all("_fr_v090_" in g for g in free.groups)
    role = train_registered(
        cornering, make_estimator("physics", dataset=cornering), n_splits=10, domain=DOMAIN
    )
    trusted = role.model.predict_with_trust(free.X)
    assert trusted["out_of_domain"].mean() >= 0.95
    # ... and the estimates it flags are worse than those of a model that saw that speed (runs held out)
    flagged = _rmse(trusted["estimate_n"] - free.y)
    whole = build_dataset(campaign, "Fy", maneuvers=None)
    seen = train_registered(whole, make_estimator("physics", dataset=whole), n_splits=10, domain=DOMAIN)
    held = seen.frames["grouped"].filter(pl.col("maneuver") == "free_rolling")
    assert flagged > 1.5 * _rmse(held["residual_n"])  # measured 136 N against 71 N
    # the flag is not raised on everything: cornering runs held out are in domain
    assert role.out_of_domain_share["grouped"] <= 0.05
    assert np.isfinite(trusted["domain_score"]).all() and (trusted["domain_score"] > 0).all()


def test_the_registered_fy_model_estimates_free_rolling_within_100_n_on_runs_held_out(smoke_table):
    whole = build_dataset(smoke_table, "Fy", maneuvers=None)
    assert set(whole.keys["maneuver"].unique()) == {"cornering", "driving", "free_rolling"}
    role = train_registered(whole, make_estimator("physics", dataset=whole), n_splits=10, domain=DOMAIN)
    held = role.frames["grouped"].filter(pl.col("maneuver") == "free_rolling")
    assert held.height == int((whole.keys["maneuver"] == "free_rolling").sum())
    assert _rmse(held["residual_n"]) < 100.0
    # the paper's Fy model (cornering only) on the same free-rolling revolutions, for contrast: with the
    # sensor self-calibrated it no longer meets each day's own leak there, so the gap is smaller
    # than it was on the raw axes (2 ×); measured 124 N against 83 N
    cornering = build_dataset(smoke_table, "Fy")
    paper = make_estimator("physics", dataset=cornering).fit(cornering.X, cornering.y)
    free = build_dataset(smoke_table, "Fy", maneuvers=["free_rolling"])
    assert _rmse(paper.predict(free.X) - free.y) > 1.3 * _rmse(held["residual_n"])


def test_intervals_cover_runs_held_out_and_every_held_out_row_carries_its_interval(smoke_table):
    whole = build_dataset(smoke_table, "Fz", maneuvers=None)
    role = train_registered(whole, make_estimator("physics", dataset=whole), n_splits=10, domain=DOMAIN)
    frame = role.frames["grouped"]
    inside = ((frame["measured_n"] >= frame["lo_n"]) & (frame["measured_n"] <= frame["hi_n"])).mean()
    assert inside == pytest.approx(role.coverage["grouped"].coverage)
    assert 0.85 <= role.coverage["grouped"].coverage <= 0.95
    width = (frame["hi_n"] - frame["lo_n"]).mean()
    assert width == pytest.approx(role.coverage["grouped"].width_mean_n)
    # the deployed interval is calibrated on every out-of-fold residual: its width is of their size
    oof_residual = np.abs(frame.sort("run", "revolution")["residual_n"].to_numpy())
    assert role.interval.half_width_n == pytest.approx(np.quantile(oof_residual, 0.9), rel=0.05)
    assert {"registered/grouped", "registered/lodo"} == set(role.predictions()["protocol"].unique())
    summary = role.summary(whole, None)
    assert summary["maneuvers"] == "all" and summary["data_size"] == len(whole)
    assert set(summary["protocols"]["grouped"]["interval"]["by_maneuver"]) == {
        "cornering", "driving", "free_rolling"
    }  # fmt: skip


def test_the_paper_roles_folds_are_reused_when_it_trained_on_the_same_revolutions(smoke_table):
    paper = build_dataset(smoke_table, "Fz")  # the paper trains Fz on every maneuver already
    whole = build_dataset(smoke_table, "Fz", maneuvers=None)
    assert same_samples(paper, whole)
    assert not same_samples(
        build_dataset(smoke_table, "Fy"), build_dataset(smoke_table, "Fy", maneuvers=None)
    )
    estimator = make_estimator("physics", dataset=paper)
    results = {
        "grouped": grouped_kfold(paper, estimator, n_splits=4),
        "lodo": leave_one_day_out(paper, estimator),
    }
    role = train_registered(whole, estimator, reuse=results, domain=DOMAIN)
    assert role.reused == ("grouped", "lodo") and role.results["grouped"] is results["grouped"]
    assert role.model.n_train_ == len(whole)  # the registered model learnt from every revolution
    # a protocol the paper's role could not run (n/a: no fold) is fitted afresh, never taken over
    from tirelake.models.protocols import ProtocolResult

    unavailable = ProtocolResult("lodo", "Fz", "physics", [], 0, note="n/a: one day")
    again = train_registered(whole, estimator, reuse={**results, "lodo": unavailable}, domain=DOMAIN)
    assert again.reused == ("grouped",) and again.results["lodo"].folds


def test_a_registered_model_saves_and_loads_with_its_domain_and_interval(smoke_table, tmp_path):
    import skops.io as sio

    whole = build_dataset(smoke_table, "Fx", maneuvers=None)
    role = train_registered(whole, make_estimator("physics", dataset=whole), n_splits=4, domain=DOMAIN)
    sio.dump(role.model, tmp_path / "model.skops")
    loaded = sio.load(tmp_path / "model.skops", trusted=SKOPS_TRUSTED_TYPES)
    before, after = role.model.predict_with_trust(whole.X[:50]), loaded.predict_with_trust(whole.X[:50])
    for key, value in before.items():
        assert np.array_equal(value, after[key]), key
    assert loaded.domain_.describe()["threshold"] == role.domain.threshold_
