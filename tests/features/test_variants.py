"""Patch detection on a family of liners, mounts and encoders, not one: against the simulator's truth,
batch against online, and what happens when a witness lies.

The cases are ``benchmarks.bench_patch_variants.CASES`` (the benchmark prints the same figures as a
table, docs/features.md): every ``rig.variants`` variant, 1024 and 4096 counts, and a campaign
like the one the old detector failed on (another tire, 3600 counts, a 100 Hz Flat-Trac, the sensor
glued just before the index, sharp excess curvature). Targets per case: C within 0.2° (median) and
0.6° (95th percentile) of the true patch centre, no usable revolution more than 2° off, at least
95 % of the detectable passages found and trusted.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from benchmarks.bench_patch_variants import (
    CASES,
    ERROR_LIMIT_DEG,
    REQUIRED,
    TARGET_FOUND,
    TARGET_MEDIAN_DEG,
    TARGET_P95_DEG,
    evaluate_case,
    evaluate_run,
    simulate_case,
)
from benchmarks.truth import load_run

from tirelake.features.extract import locate_patches
from tirelake.features.params import FeatureParams
from tirelake.features.run import featurize_run
from tirelake.online.config import StreamConfig
from tirelake.online.estimator import Calibration, StreamingEstimator
from tirelake.rig.campaign import read_campaign_yaml

SEED = 11


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    root = tmp_path_factory.mktemp("variants")
    return {name: simulate_case(case, root / name, SEED) for name, case in CASES.items()}


@pytest.fixture(scope="module")
def results(campaigns) -> dict[str, dict]:
    return {name: evaluate_case(*folders) for name, folders in campaigns.items()}


@pytest.mark.parametrize("name", REQUIRED)
def test_every_variant_meets_the_accuracy_targets(results, name: str) -> None:
    r = results[name]
    assert r["usable"] >= 150, r
    assert r["c_error_median_deg"] <= TARGET_MEDIAN_DEG, r
    assert r["c_error_p95_deg"] <= TARGET_P95_DEG, r
    assert r["usable_over_2_deg"] == 0, r
    assert r["found_trusted_share"] >= TARGET_FOUND, r
    assert r["doubtful_runs"] == [], r  # a clean campaign: no run is doubted


@pytest.mark.parametrize("name", [n for n in CASES if n not in REQUIRED])
def test_compounded_variants_never_pass_a_wrong_centre(results, name: str) -> None:
    """Every variant at once is harder than the targets promise; a wrong C must still not pass."""
    r = results[name]
    assert r["usable_over_2_deg"] == 0 and r["c_error_max_deg"] < ERROR_LIMIT_DEG, r
    assert r["found_trusted_share"] >= 0.9, r


def test_the_variants_change_what_the_old_detector_relied_on(campaigns) -> None:
    """The family is not one shape: the sign at B flips when the sensor is reversed (and the
    self-calibration turns it back), and where the patch sits against the index moves
    (mid-revolution, or straddling the index)."""
    by_case = {}
    for name in ("standard", "reversed", "near-index"):
        campaign, truth = campaigns[name]
        by_case[name] = evaluate_run(campaign, truth, "d1_fr_v060_step").filter(pl.col("usable"))
    campaign, truth = campaigns["reversed"]
    as_read = evaluate_run(campaign, truth, "d1_fr_v060_step", FeatureParams(self_calibrate=False))
    as_read = as_read.filter(pl.col("usable"))
    assert (as_read["ax_b_g"] < 0).all() and (by_case["standard"]["ax_b_g"] > 0).all()
    assert (by_case["reversed"]["ax_b_g"] > 0).all()  # corrected: x along the rolling direction again
    centres = by_case["near-index"]["true_encoder_center_deg"].to_numpy()
    assert ((centres > 340) | (centres < 20)).all()
    assert (np.abs(by_case["standard"]["true_encoder_center_deg"].to_numpy() - 180) < 20).all()


def _stream(signals, config: StreamConfig, calibration: Calibration | None):
    est = StreamingEstimator(config, None, calibration)
    out = []
    for a in range(0, signals.n_samples, 997):
        b = min(signals.n_samples, a + 997)
        out += est.feed(
            signals.ax[a:b], signals.ay[a:b], signals.az[a:b], signals.encoder[a:b], signals.index[a:b]
        )
    return out + est.finish()


@pytest.mark.parametrize("name", REQUIRED)
def test_batch_and_online_find_the_same_patches(campaigns, name: str) -> None:
    """One detection (``features.patch.find_patch``) in both: revolution by revolution the same
    verdicts and the same C, with the batch pipeline's calibration and self-calibrated."""
    campaign, truth = campaigns[name]
    spec = read_campaign_yaml(campaign / "campaign.yaml")
    config = StreamConfig.from_campaign(spec)
    for run in ("d1_fr_v060_step", "d1_fr_v090_step"):
        signals, _, info = load_run(campaign, truth, run)
        frame = featurize_run(signals, None, info).frame
        batch = {r["revolution"]: r for r in frame.iter_rows(named=True)}
        last = max(batch)
        calibration = Calibration.from_patches(locate_patches(signals), signals.counts_per_rev)
        for calibrated in (True, False):
            compared = 0
            for e in _stream(signals, config, calibration if calibrated else None):
                row = batch.get(e.revolution)
                if row is None or e.revolution in (-1, last):
                    continue
                for flag in ("flag_patch_not_found", "flag_patch_doubtful"):
                    assert e.flags[flag] == row[flag], (name, run, calibrated, e.revolution, flag)
                if not e.flags["flag_patch_not_found"]:
                    compared += 1
                    tolerance = 1e-3 if calibrated else 0.1  # samples (its own leak estimate)
                    assert e.c_sample == pytest.approx(row["c_sample"], abs=tolerance), (
                        name,
                        run,
                        e.revolution,
                    )
            assert compared >= 0.9 * (len(batch) - 2), (name, run, calibrated, compared)


def _featurized(campaign: Path, truth: Path, run: str, **signal_changes):
    signals, forces, info = load_run(campaign, truth, run)
    return featurize_run(replace(signals, **signal_changes), forces, info)


def test_an_x_axis_that_disagrees_with_the_radial_one_makes_the_run_doubtful(campaigns) -> None:
    """The old detector's failure, forced: ax shifted 2° against az (the centres disagree) — every
    revolution is doubtful, none usable, and the run says why."""
    campaign, truth = campaigns["standard"]
    signals, _, _ = load_run(campaign, truth, "d1_fr_v060_step")
    rate = (int(signals.encoder[-1]) - int(signals.encoder[0])) / signals.n_samples  # counts per sample
    shift = round(2.0 * signals.counts_per_rev / 360.0 / rate)  # samples in 2°
    result = _featurized(campaign, truth, "d1_fr_v060_step", ax=np.roll(signals.ax, shift))
    frame = result.frame
    assert frame["usable"].sum() == 0
    assert frame.filter(~pl.col("flag_patch_not_found"))["flag_patch_doubtful"].all()
    assert "disagree by more than 1°" in result.run_problem
    assert frame["run_patch_problem"].drop_nulls().unique().to_list() == [result.run_problem]
    gap = frame["witness_gap_deg"].drop_nulls().median()
    assert 1.5 < abs(gap) < 2.5  # the gap it reports is the shift that was made


def test_an_x_axis_far_off_the_radial_dip_finds_no_patch(campaigns) -> None:
    campaign, truth = campaigns["standard"]
    signals, _, _ = load_run(campaign, truth, "d1_fr_v060_step")
    result = _featurized(campaign, truth, "d1_fr_v060_step", ax=np.roll(signals.ax, 60))  # ≈10°
    assert result.frame["usable"].sum() == 0
    assert "no contact patch" in result.run_problem or "found in only" in result.run_problem


def test_a_radial_level_unlike_omega_squared_r_makes_the_run_doubtful(campaigns) -> None:
    """Another physical law as a check: the radial axis outside the patch reads ω²r. A campaign.yaml
    whose liner radius (or axes) is wrong is caught, not featurized silently."""
    campaign, truth = campaigns["standard"]
    result = _featurized(campaign, truth, "d1_fr_v060_step", liner_radius_m=0.2)
    assert result.frame["usable"].sum() == 0
    assert "ω²r" in result.run_problem and "liner_radius_m" in result.run_problem
    right = _featurized(campaign, truth, "d1_fr_v060_step")
    assert right.run_problem == "" and right.frame["usable"].sum() > 30


def test_a_doubtful_run_is_shown_by_featurize_and_runs_and_left_out_of_training(
    campaigns, tmp_path: Path
) -> None:
    """On the lake: the featurize summary names the run and why, ``tirelake query … FROM runs``
    shows it, and the training dataset holds none of its revolutions."""
    import shutil

    import typer
    from typer.testing import CliRunner

    from tirelake.cli import featurize, query
    from tirelake.lake.scan import scan_table
    from tirelake.models import dataset_for
    from tirelake.rig.tdms_io import read_daq_tdms, write_daq_tdms
    from tirelake.steps.ingest import ingest_campaign

    source, _ = campaigns["standard"]
    campaign = tmp_path / "campaign"
    shutil.copytree(source, campaign)
    bad = "d1_fr_v030_step"
    path = next(campaign.glob(f"*/{bad}.tdms"))
    recording = read_daq_tdms(path)
    write_daq_tdms(replace(recording, ax=np.roll(recording.ax, 16)), path)  # ≈2.5° at 30 km/h
    lake = tmp_path / "lake"
    ingest_campaign(campaign, lake)
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    featurize.register(app)
    query.register(app)
    runner = CliRunner()
    out = runner.invoke(app, ["featurize", "--lake", str(lake)])
    assert out.exit_code == 0, out.output
    assert f"doubtful patch, not used: 2019-06-10/{bad}:" in out.output.replace("\n", " ")
    assert "1 run with a doubtful patch" in out.output
    query = runner.invoke(
        app,
        ["query", "SELECT run, usable_revolutions, patch_doubt FROM runs WHERE patch_doubt IS NOT NULL",
         "--lake", str(lake), "--format", "csv"],
    )  # fmt: skip
    assert query.exit_code == 0, query.output
    lines = query.output.strip().splitlines()
    assert len(lines) == 2 and lines[1].startswith(f"{bad},0,") and "disagree" in lines[1]
    table = scan_table(lake, "revolutions").collect()
    dataset = dataset_for(table, "Fz", "nn")
    assert not any(g.endswith(f"/{bad}") for g in dataset.groups)
    assert len(set(dataset.groups)) == 5  # the other runs are all there


def test_the_campaign_figure_marks_the_patch_featurize_finds(campaigns, tmp_path: Path) -> None:
    """``tirelake plot`` on a campaign without ground truth marks featurize's B, C, D (not a third
    detector's), and they land where the truth has them; the figure is written."""
    from tirelake.features.campaign_figures import _patch_marks, _revolution_bounds, plot_campaign
    from tirelake.rig.tdms_io import read_daq_tdms

    campaign, truth = campaigns["excess+asymmetric"]
    spec = read_campaign_yaml(campaign / "campaign.yaml")
    recording = read_daq_tdms(next(campaign.glob("*/d2_co_*.tdms")), spec.daq_rate_hz)
    k, lo, hi = _revolution_bounds(recording, None)
    angle = (recording.encoder[lo:hi].astype(np.int64) - int(recording.encoder[lo])) * 360.0 / 2048
    found, source = _patch_marks(recording, spec, k, lo, hi, angle, None)
    true, true_source = _patch_marks(recording, spec, k, lo, hi, angle, truth)
    assert source.startswith("patch from featurize's detection") and "ground truth" in true_source
    assert abs(found["C"] - true["C"]) < 0.6 and abs(found["B"] - true["B"]) < 1.5
    written = plot_campaign(campaign, tmp_path / "figures", runs=[recording.run_id])
    assert [p.name for p in written] == [
        f"{recording.run_id}_revolution.png",
        f"{recording.run_id}_forces.png",
    ]
    assert written[0].stat().st_size > 20_000
