"""The stream against the batch pipeline (``featurize_run`` + ``model.predict``) on the same runs.

Two statements, two tolerances (docs/online.md):

* **Same calibration, same numbers.** Given the batch pipeline's patch phase and segment plan of a
  run (``Calibration.from_patches``), the stream measures every revolution as the batch pipeline
  does (one function, ``features.patch.find_patch``): windows within 5e-3 g (the same segment
  filter, applied as one matrix product instead of an FFT: float32 rounding, which moves the radial
  edges by a few 1e-4 sample), forces within 0.05 N, the same quality flags except on the run's last
  revolution (the batch pipeline knows it is the last).
* **Self-calibrated (the default).** The stream finds the phase over its first 6 turns; when that
  lands half a degree from the run-wide one the encoder line is fitted over slightly other samples,
  and windows move by its noise; it calibrates the sensor over the same 6 turns. Asserted here:
  NRMS within 20 % (relative) + 0.05 points of the batch's on each test run, and per revolution
  |ΔF| below 4 × the model's RMSE — except Fy on a run that starts cornering. Six turns at one slip
  angle cannot tell the lateral deflection a constant Fy carries out of the patch from the
  radial→lateral leak (measured on d2_co_v060_fz4160_step: 5.62 % against the run-wide 4.87 %), so
  its Fy NRMS rises from 3.56 to 5.37 %; asserted there: within 1.6 × the batch's. The remedy is the
  installation's calibration (``sensor=``, what ``tirelake estimate`` measures over the whole
  recording), which is the first statement.
"""

from __future__ import annotations

import numpy as np
import pytest

from tirelake.features.encoder import fit_lines
from tirelake.features.extract import locate_patches
from tirelake.features.run import featurize_run
from tirelake.features.table import FLAG_COLUMNS
from tirelake.models.metrics import nrms, rmse
from tirelake.online.estimator import Calibration
from tirelake.online.linefit import LineGeometry, line_at

RUNS = ("d1_fr_v030_step", "d1_fr_v090_step", "d2_co_v060_fz4160_step", "d2_dr_v030_step")
STARTS_CORNERING = {"d2_co_v060_fz4160_step"}  # its first turns at one slip angle (the docstring)
FLAGS = tuple(f for f in FLAG_COLUMNS if f != "flag_unlabelled")  # the flags both tables have


def _batch(run, models):
    frame = featurize_run(run.signals, None, run.info).frame.sort("revolution")
    found = ~frame["flag_patch_not_found"].to_numpy()
    windows = np.zeros((frame.height, 3, 71), dtype=np.float32)
    for k, column in enumerate(("ax_win", "ay_win", "az_win")):
        windows[found, k] = np.stack(frame.filter(~frame["flag_patch_not_found"])[column].to_numpy())
    predictions = models.predict_windows(windows)
    return frame, windows, predictions


@pytest.fixture(scope="module")
def batch(raw_runs, quick_models):
    return {name: _batch(raw_runs(name), quick_models) for name in RUNS}


@pytest.mark.parametrize("name", RUNS)
def test_with_the_batch_calibration_the_stream_measures_like_the_batch_pipeline(
    name, raw_runs, stream_config, quick_models, streamer, batch
):
    run = raw_runs(name)
    frame, windows, predictions = batch[name]
    calibration = Calibration.from_patches(locate_patches(run.signals), run.signals.counts_per_rev)
    estimates, _ = streamer(stream_config, run, [997], quick_models.predictor(), calibration)
    by_rev = {e.revolution: e for e in estimates}
    last = int(frame["revolution"].max())
    compared = 0
    for i, row in enumerate(frame.iter_rows(named=True)):
        e = by_rev.get(row["revolution"])
        if e is None:  # only a passage whose window reaches before the stream's start is skipped
            assert i == 0
            continue
        if row["revolution"] != last:
            assert {f: row[f] for f in FLAGS} == {f: e.flags[f] for f in FLAGS}, row["revolution"]
        if not e.usable:
            continue
        compared += 1
        assert np.abs(e.windows - windows[i]).max() <= 5e-3, row["revolution"]
        assert e.c_sample == pytest.approx(row["c_sample"], abs=1e-3)
        for force in ("Fx", "Fy", "Fz"):
            assert e.forces[force] == pytest.approx(predictions[force][i], abs=0.05)
    assert compared >= frame.height - 3


@pytest.mark.parametrize("name", RUNS)
def test_self_calibrated_the_stream_matches_the_batch_within_the_stated_tolerance(
    name, raw_runs, stream_config, quick_models, streamer, batch, lake_revolutions
):
    import polars as pl

    run = raw_runs(name)
    frame, _, predictions = batch[name]
    estimates, est = streamer(stream_config, run, [1000], quick_models.predictor())
    assert est.stats.calibrations == 1 and est.phase is not None and est.phase.found
    labels = lake_revolutions.filter(pl.col("run") == name).sort("revolution")
    by_rev = {e.revolution: e for e in estimates}
    usable_batch = {r["revolution"] for r in frame.iter_rows(named=True) if not any(r[f] for f in FLAGS)}
    usable_stream = {e.revolution for e in estimates if e.usable}
    assert usable_batch <= usable_stream and len(usable_stream - usable_batch) <= 1  # the run's last
    rows = [
        (i, r)
        for i, r in enumerate(frame.iter_rows(named=True))
        if r["revolution"] in usable_batch and r["revolution"] in by_rev
    ]
    for force, column in (("Fx", "fx_n"), ("Fy", "fy_n"), ("Fz", "fz_n")):
        truth = labels.filter(pl.col("revolution").is_in([r["revolution"] for _, r in rows]))[
            column
        ].to_numpy()
        b = np.array([predictions[force][i] for i, _ in rows])
        s = np.array([by_rev[r["revolution"]].forces[force] for _, r in rows])
        ok = np.isfinite(truth)
        batch_nrms, stream_nrms = nrms(truth[ok], b[ok]), nrms(truth[ok], s[ok])
        if force == "Fy" and name in STARTS_CORNERING:
            assert stream_nrms <= 1.6 * batch_nrms, (force, batch_nrms, stream_nrms)
            continue
        assert abs(stream_nrms - batch_nrms) <= 0.2 * batch_nrms + 0.05, (force, batch_nrms, stream_nrms)
        assert np.max(np.abs(s - b)) <= 4.0 * rmse(truth[ok], b[ok]), force


def test_the_line_fit_twin_is_fit_lines_for_one_row():
    rng = np.random.default_rng(3)
    for half, stride, n in ((52, 1, 400), (150, 4, 400), (75, 2, 160), (40, 3, 90)):
        counts = np.cumsum(rng.integers(1, 4, n)).astype(np.int64)
        counts[rng.integers(0, n)] -= 9  # a glitch somewhere, sometimes in the span
        geometry = LineGeometry.of(half, stride)
        for centre in (0, 5, n // 2, n - 3):
            ref = fit_lines(counts, np.array([centre]), half, stride, 3.0)
            offset, rate, glitch = line_at(counts, centre, geometry, 3.0)
            assert offset == pytest.approx(float(ref.offset[0]), abs=1e-9)
            assert rate == pytest.approx(float(ref.rate[0]), abs=1e-12)
            assert glitch == bool(ref.glitch[0])


def test_the_segment_filter_as_a_matrix_is_the_batch_segment_filter():
    from tirelake.features.filters import kernel_reach, lowpass_segments, segment_length
    from tirelake.online.passage import segment_filter_matrix

    rng = np.random.default_rng(9)
    margin = kernel_reach(10000.0, 400.0, 4, 5e-5)
    for length in (segment_length(2 * (52 + margin) + 1), segment_length(2 * (150 + margin) + 1)):
        matrix = segment_filter_matrix(10000.0, 400.0, 4, length, margin)
        raw = (rng.normal(0, 30, (3, length)) + np.array([[0.0], [0.0], [200.0]])).astype(np.float32)
        reference = lowpass_segments(raw, 10000.0, 400.0, 4)[:, margin : length - margin + 1]
        assert np.abs(raw @ matrix - reference).max() < 1e-3
