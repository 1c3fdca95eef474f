"""Every quality flag is raised by its own deliberate damage, on the revolution it hits, and not on a
clean run; the sensor's sign and where the patch lies against the index change nothing."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import polars as pl
import pytest

from tirelake.features.inputs import RunSignals
from tirelake.features.revolutions import index_pulses
from tirelake.features.run import featurize_run
from tirelake.features.table import FLAG_COLUMNS

from .conftest import sim_runs

RUN = "d1_fr_v060_step"


@pytest.fixture(scope="module")
def run(clean_campaign):
    folder, truth = clean_campaign
    return sim_runs.load_run(folder, truth, RUN)


@pytest.fixture(scope="module")
def baseline(run) -> pl.DataFrame:
    signals, forces, info = run
    return featurize_run(signals, forces, info).frame


def _copy(signals: RunSignals) -> RunSignals:
    return replace(
        signals, ax=signals.ax.copy(), ay=signals.ay.copy(), az=signals.az.copy(),
        encoder=signals.encoder.copy(), index=signals.index.copy(),
    )  # fmt: skip


def _target(baseline: pl.DataFrame, k: int = 12) -> dict:
    """A usable revolution in the middle of the run."""
    row = baseline.filter(pl.col("usable")).row(k, named=True)
    return row


def _flagged(frame: pl.DataFrame, flag: str) -> list[int]:
    return frame.filter(pl.col(flag))["revolution"].to_list()


def _others_clean(frame: pl.DataFrame, baseline: pl.DataFrame, revolutions: list[int]) -> None:
    """Every other revolution keeps the baseline's flags."""
    mine = frame.filter(~pl.col("revolution").is_in(revolutions)).select("revolution", *FLAG_COLUMNS)
    base = baseline.filter(~pl.col("revolution").is_in(revolutions)).select("revolution", *FLAG_COLUMNS)
    assert mine.equals(base)


def test_a_clean_run_has_no_flag_but_incomplete(baseline) -> None:
    for flag in FLAG_COLUMNS:
        if flag != "flag_incomplete":
            assert not baseline[flag].any(), flag
    assert baseline["usable"].sum() >= baseline.height - 2


@pytest.mark.parametrize(
    ("damage", "flag"),
    [
        ("clip", "flag_clipped"),
        ("zeros", "flag_dropout"),
        ("spike", "flag_dropout"),
        ("nan", "flag_nan"),
        ("flat", "flag_patch_not_found"),
        ("glitch", "flag_irregular"),
    ],
)
def test_sample_damage_flags_the_revolution_it_hits(run, baseline, damage: str, flag: str) -> None:
    signals, forces, info = run
    target = _target(baseline)
    c = round(target["c_sample"])
    bad = _copy(signals)
    if damage == "clip":
        bad.az[c + 3] = signals.range_g
    elif damage == "zeros":
        bad.ax[c - 2 : c + 3] = bad.ay[c - 2 : c + 3] = bad.az[c - 2 : c + 3] = 0.0
    elif damage == "spike":
        bad.ax[c : c + 3] = bad.ay[c : c + 3] = bad.az[c : c + 3] = 0.7 * signals.range_g
    elif damage == "nan":
        bad.ay[c - 10] = np.nan
    elif damage == "flat":  # the circumferential signal goes dead through the patch
        bad.ax[c - 200 : c + 200] = 0.01
    elif damage == "glitch":  # the counter runs backwards for a moment
        bad.encoder[c - 20 : c - 10] -= 40
    frame = featurize_run(bad, forces, info).frame
    assert _flagged(frame, flag) == [target["revolution"]]
    hit = frame.filter(pl.col("revolution") == target["revolution"]).row(0, named=True)
    assert not hit["usable"]
    _others_clean(frame, baseline, [target["revolution"]])
    if damage == "nan":  # a NaN never leaks into the stored window
        assert all(np.isfinite(hit["ay_win"]))


def test_a_removed_index_pulse_flags_the_two_revolutions_it_bounded(run, baseline) -> None:
    signals, forces, info = run
    target = _target(baseline)
    bad = _copy(signals)
    pulses = index_pulses(bad.index)
    k = int(np.searchsorted(pulses, target["c_sample"]))  # the pulse right after the target's C
    bad.index[pulses[k]] = 0
    frame = featurize_run(bad, forces, info).frame
    flagged = _flagged(frame, "flag_irregular")
    assert flagged == [target["revolution"], target["revolution"] + 1]
    assert frame["revolution"].to_list() == baseline["revolution"].to_list()  # numbering unchanged
    reasons = frame.filter(pl.col("flag_irregular"))["irregular_reason"].to_list()
    assert all("missing_index" in r for r in reasons)
    _others_clean(frame, baseline, flagged)


def test_an_extra_index_pulse_flags_its_revolution(run, baseline) -> None:
    signals, forces, info = run
    target = _target(baseline)
    bad = _copy(signals)
    bad.index[round(target["c_sample"]) + 300] = 1
    frame = featurize_run(bad, forces, info).frame
    assert _flagged(frame, "flag_irregular") == [target["revolution"]]
    assert "extra_index" in frame.filter(pl.col("flag_irregular"))["irregular_reason"][0]
    _others_clean(frame, baseline, [target["revolution"]])


def test_first_and_last_incomplete_revolutions_are_flagged(run) -> None:
    """A recording that starts after an index pulse and stops after a patch: both partial turns hold one."""
    signals, _, info = run
    pulses = index_pulses(signals.index)
    turn = int(np.median(np.diff(pulses)))
    lo, hi = pulses[2] + turn // 10, pulses[-3] + (7 * turn) // 10
    cut = replace(
        signals, ax=signals.ax[lo:hi], ay=signals.ay[lo:hi], az=signals.az[lo:hi],
        encoder=signals.encoder[lo:hi], index=signals.index[lo:hi],
    )  # fmt: skip
    frame = featurize_run(cut, None, info).frame
    revolutions = frame["revolution"].to_list()
    assert revolutions[0] == -1
    assert _flagged(frame, "flag_incomplete") == [revolutions[0], revolutions[-1]]


def test_an_unlabelled_run_keeps_its_revolutions(run, baseline) -> None:
    signals, _, info = run
    frame = featurize_run(signals, None, info).frame
    assert frame.height == baseline.height
    assert frame["fz_n"].null_count() == frame.height
    assert frame["flag_unlabelled"].all() and not frame["usable"].any()


def test_opposite_sensor_sign_and_a_patch_on_the_index(run, baseline) -> None:
    """A sensor mounted the other way round, and the patch moved onto the index, give the same patches."""
    signals, forces, info = run
    flipped = featurize_run(replace(signals, ax=-signals.ax), forces, info).frame
    assert np.allclose(flipped["c_deg"].to_numpy(), baseline["c_deg"].to_numpy(), atol=1e-6, equal_nan=True)
    assert flipped["usable"].to_list() == baseline["usable"].to_list()

    cpr = signals.counts_per_rev
    at = round(np.median(baseline["c_deg"].drop_nulls().to_numpy()) * cpr / 360)  # the patch's count
    turn = np.floor_divide(signals.encoder.astype(np.int64) - at, cpr)
    index = np.zeros_like(signals.index)
    index[1:] = turn[1:] > turn[:-1]  # an encoder whose index mark sits under the sensor's patch
    moved = replace(signals, index=index)
    frame = featurize_run(moved, forces, info).frame
    c = frame.filter(pl.col("c_deg").is_not_null())["c_deg"].to_numpy()
    assert np.all((c < 20) | (c > 340))  # the patch straddles the index now
    assert frame["revolution"].n_unique() == frame.height
    assert frame["usable"].sum() >= baseline["usable"].sum() - 2
    b, d = frame["b_deg"].drop_nulls().to_numpy(), frame["d_deg"].drop_nulls().to_numpy()
    assert (b < 0).any() or (d > 360).any()  # B and D are read from their C's revolution's index
