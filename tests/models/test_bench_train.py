"""The training benchmark's split-seed spread: one fit per seed, summaries that agree with them."""

from __future__ import annotations

import pytest
from benchmarks.bench_train import PAPER, TARGET_PERCENT, bench_split_seeds

from tirelake.models.registry import dataset_for
from tirelake.models.synthetic import synthetic_revolutions


@pytest.fixture(scope="module")
def fz_rf_dataset():
    return dataset_for(synthetic_revolutions("tiny", seed=3), "Fz", "rf")


def test_each_split_seed_is_its_own_split_and_the_summary_counts_them(fz_rf_dataset):
    out = bench_split_seeds(fz_rf_dataset, "Fz", "rf", range(1, 4))
    fits = out["fits"]
    assert [f["split_seed"] for f in fits] == [1, 2, 3]
    assert len({round(f["test_nrms"], 9) for f in fits}) == 3  # three different test sets
    paper_seconds, _, paper_nrms = PAPER["Fz"]["rf"]
    for f in fits:
        assert f["time_percent_of_paper"] == pytest.approx(100 * f["fit_seconds"] / paper_seconds)
    assert out["seeds_meeting_time_target"] == sum(
        f["time_percent_of_paper"] < TARGET_PERCENT["rf"] for f in fits
    )
    assert out["seeds_meeting_nrms"] == sum(f["test_nrms"] <= paper_nrms for f in fits)
    nrms = sorted(f["test_nrms"] for f in fits)
    assert out["median_test_nrms"] == pytest.approx(nrms[1])
    assert out["test_nrms_range"] == pytest.approx([nrms[0], nrms[2]])
