"""How far to trust an online estimate: the interval and the domain check, per revolution and force.

The stream must give what ``ForceEstimator.predict_with_trust`` gives on the same windows (the
fused low-rank score to float64 rounding of ``InputDomain.score``; against the batch pipeline's
windows within what the windows themselves differ), flag windows unlike the training set while
leaving the revolution usable and estimated, give no interval where it gives no force, and carry
all of it to the CLI's table, scores, figure and the ONNX graph. The models are the quick NNs
given a domain and an in-sample interval (``trusted_models``): the plumbing is under test here,
the calibration in tests/models.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import polars as pl
import pytest

from tirelake.features.extract import locate_patches
from tirelake.features.run import featurize_run
from tirelake.models import dataset_for, make_estimator
from tirelake.models.conformal import ConformalInterval
from tirelake.models.domain import InputDomain
from tirelake.online.estimate import TRUST_COLUMNS, estimates_frame
from tirelake.online.estimator import Calibration
from tirelake.online.models import AXIS_ROW, ForceModel, ForceModels
from tirelake.online.trust import DomainScores, Prediction, low_rank_form

RUN = "d2_co_v060_fz4160_step"  # cornering: Fy and Fz both carry information
FORCES = ("Fx", "Fy", "Fz")


def _rows(model: ForceModel) -> list[int]:
    return [AXIS_ROW[a] for a in model.axes]


def _flat(windows: np.ndarray, model: ForceModel) -> np.ndarray:
    return windows[:, _rows(model), :].reshape(windows.shape[0], -1)


def _lake_windows(lake_revolutions: pl.DataFrame, run: str | None = None) -> np.ndarray:
    table = lake_revolutions.filter(pl.col("usable") & ~pl.col("flag_patch_not_found"))
    if run is not None:
        table = table.filter(pl.col("run") == run).sort("revolution")
    return np.stack([np.stack(table[c].to_numpy()) for c in ("ax_win", "ay_win", "az_win")], axis=1).astype(
        np.float32
    )


@pytest.fixture(scope="module")
def trusted_stream(raw_runs, stream_config, trusted_models, streamer):
    """The cornering run through the stream with the batch calibration, and its batch windows."""
    run = raw_runs(RUN)
    frame = featurize_run(run.signals, None, run.info).frame.sort("revolution")
    calibration = Calibration.from_patches(locate_patches(run.signals), run.signals.counts_per_rev)
    estimates, _ = streamer(stream_config, run, [997], trusted_models.predictor(), calibration)
    return estimates, frame


def test_the_fused_low_rank_score_is_the_domains_score(trusted_models, lake_revolutions):
    windows = _lake_windows(lake_revolutions)
    domains = [m.estimator.domain_ for m in trusted_models.models]
    columns = [np.concatenate([np.arange(71) + r * 71 for r in _rows(m)]) for m in trusted_models.models]
    scores = DomainScores(columns, domains)
    assert scores.n_fused == 3  # every probabilistic PCA has the low-rank form
    shifted = windows + np.float32(3.0)
    for sample in (windows[::7], shifted[::7]):
        got = np.array([scores(w) for w in sample])
        for k, model in enumerate(trusted_models.models):
            want = model.estimator.domain_.score(_flat(sample, model))
            np.testing.assert_allclose(got[:, k], want, rtol=1e-9)
    # a precision that is not "diagonal minus low rank" is refused and scored densely, as well
    rng = np.random.default_rng(4)
    a = rng.normal(size=(142, 142))
    dense = InputDomain().fit(rng.normal(size=(400, 142)))
    dense.precision_ = a @ a.T / 142 + np.eye(142)
    assert low_rank_form(dense.precision_, dense.n_components_) is None
    mixed = DomainScores([columns[2], columns[0]], [domains[2], dense])
    assert mixed.n_fused == 1
    w = windows[5]
    assert mixed(w) == pytest.approx(
        [domains[2].score_one(w[[0, 2]].reshape(-1)), dense.score_one(w[[0, 2]].reshape(-1))], rel=1e-12
    )


def test_the_stream_gives_what_predict_with_trust_gives(trusted_stream, trusted_models):
    estimates, frame = trusted_stream
    by_rev = {e.revolution: e for e in estimates}
    found = frame.filter(~pl.col("flag_patch_not_found"))
    batch = np.stack([np.stack(found[c].to_numpy()) for c in ("ax_win", "ay_win", "az_win")], axis=1)
    revolutions = found["revolution"].to_list()
    compared = 0
    for model in trusted_models.models:
        force = model.force
        want = model.estimator.predict_with_trust(_flat(batch, model))
        half = model.estimator.interval_.half_width_n
        for i, revolution in enumerate(revolutions):
            e = by_rev.get(revolution)
            if e is None or not e.usable:
                continue
            compared += 1
            t = e.trust[force]
            # the interval: the estimate ∓ the half-width, the estimate within the stream-vs-batch 0.05 N
            assert t.lo_n == pytest.approx(want["lo_n"][i], abs=0.05) and t.hi_n == pytest.approx(
                want["hi_n"][i], abs=0.05
            )
            assert t.hi_n - t.lo_n == pytest.approx(2 * half, abs=1e-9)
            # the score: exactly the domain's on the stream's own windows …
            own = model.estimator.domain_.score(e.windows[_rows(model)].reshape(1, -1))[0]
            assert t.domain_score == pytest.approx(own, rel=1e-9)
            # … and the batch's within what 5e-3 g of window rounding moves it
            assert t.domain_score == pytest.approx(want["domain_score"][i], rel=0.02, abs=0.02)
            threshold = model.estimator.domain_.threshold_
            if abs(want["domain_score"][i] - threshold) > 0.02 * threshold + 0.02:
                assert t.out_of_domain == bool(want["out_of_domain"][i])
    assert compared >= 3 * (len(revolutions) - 3)


def test_the_table_carries_the_interval_and_the_domain_check(trusted_stream):
    estimates, _ = trusted_stream
    frame = estimates_frame(estimates)
    assert set(TRUST_COLUMNS) <= set(frame.columns)
    assert not any(c.startswith("flag_") for c in TRUST_COLUMNS)  # out of domain is not a quality flag
    usable = frame.filter(pl.col("usable"))
    for prefix in ("fx", "fy", "fz"):
        assert usable[f"{prefix}_lo_n"].null_count() == 0
        assert (usable[f"{prefix}_lo_n"] < usable[f"{prefix}_n"]).all()
        assert (usable[f"{prefix}_n"] < usable[f"{prefix}_hi_n"]).all()
        assert usable[f"{prefix}_domain_score"].null_count() == 0
    any_force = usable["fx_out_of_domain"] | usable["fy_out_of_domain"] | usable["fz_out_of_domain"]
    assert (usable["out_of_domain"] == any_force).all()
    # a training-like run is mostly in domain
    assert usable["out_of_domain"].mean() <= 0.1


def test_windows_unlike_training_are_out_of_domain_and_still_estimated(
    raw_runs, stream_config, trusted_models, streamer, lake_revolutions
):
    run = raw_runs(RUN)
    predict = trusted_models.predictor()
    like = _lake_windows(lake_revolutions, RUN)
    inside = [predict(0, w, True) for w in like]
    assert isinstance(inside[0], Prediction)
    assert np.mean([p.trust["Fz"].out_of_domain for p in inside]) <= 0.1
    # the patch centred 8 points off, ay with a 30 g offset (only the Fy model reads ay). Fx's model is
    # the paper's, fitted on 122 driving revolutions of few runs: its threshold, calibrated on runs
    # held out, is far above the others' (a cornering run is already far from its driving windows).
    offset_ay = like + np.array([[0.0], [30.0], [0.0]], dtype=np.float32)
    for unlike, forces in ((np.roll(like, 8, axis=2), ("Fy", "Fz")), (offset_ay, ("Fy",))):
        out = [predict(0, w, True) for w in unlike]
        for force in forces:
            assert all(p.trust[force].out_of_domain for p in out), force
            assert all(math.isfinite(p[force]) for p in out)  # the estimate is still given
    # through the stream: the same run with a 30 g offset on ay's raw samples
    clean = [e for e in streamer(stream_config, run, [1000], predict)[0] if e.usable]
    shifted = type(run)(run.run, run.tdms, run.dat, _offset_ay(run.signals, 30.0), run.info)
    estimates, stats = streamer(stream_config, shifted, [1000], predict)
    usable = [e for e in estimates if e.usable]
    assert len(usable) >= len(clean) - 2  # out of domain is not a flag: the revolutions stay usable
    assert np.mean([e.trust["Fy"].out_of_domain for e in usable]) >= 0.9
    assert all(math.isfinite(e.forces["Fy"]) for e in usable)  # and are estimated
    # a 30 g offset is no sensor's: the self-calibration refuses it and leaves the axes as read
    assert any("axes left uncorrected" in note for note in stats.stats.notes)
    as_read = replace(stream_config, features=replace(stream_config.features, self_calibrate=False))
    clean_as_read = [e for e in streamer(as_read, run, [1000], predict)[0] if e.usable]
    fz = {e.revolution: e.trust["Fz"].domain_score for e in clean_as_read}
    for e in usable:  # the models that do not read ay do not see it (against the same run as read)
        if e.revolution in fz:
            assert e.trust["Fz"].domain_score == pytest.approx(fz[e.revolution], rel=1e-6)
    assert all(e.out_of_domain == any(t.out_of_domain for t in e.trust.values()) for e in usable)


def _offset_ay(signals, offset_g: float):
    from dataclasses import replace

    return replace(signals, ay=signals.ay + np.float32(offset_g))


def test_no_estimate_no_interval_and_models_without_trust(lake_revolutions, quick_models, trusting):
    dataset = dataset_for(lake_revolutions, "Fz", "rnn")
    rnn = make_estimator("rnn", {"max_epochs": 3, "patience": 2}, dataset=dataset).fit(dataset.X, dataset.y)
    rnn.domain_ = InputDomain().fit(dataset.X, dataset.groups)
    rnn.interval_ = ConformalInterval(0.9).fit(dataset.y, rnn.predict(dataset.X))
    fz = ForceModels([ForceModel("Fz", rnn, dataset.axes)], 71)
    predict = fz.predictor()
    windows = _lake_windows(lake_revolutions, RUN)
    out = [predict(r, windows[r], True) for r in range(11)]
    for p in out[:9]:  # the RNN's history is short: no force, no interval, but the window is checked
        assert math.isnan(p["Fz"]) and math.isnan(p.trust["Fz"].lo_n) and math.isnan(p.trust["Fz"].hi_n)
        assert math.isfinite(p.trust["Fz"].domain_score)
    # the RNN's score is of this revolution's window (the sequence's last), as predict_with_trust's
    sequence = np.stack([w[[0, 2]].reshape(-1) for w in windows[1:11]])[None]
    want = rnn.predict_with_trust(sequence)
    assert out[10].trust["Fz"].domain_score == pytest.approx(want["domain_score"][0], rel=1e-9)
    assert out[10].trust["Fz"].lo_n == pytest.approx(want["lo_n"][0], abs=1e-3)
    # a model from an older registry: NaN interval and score, never out of domain
    plain = quick_models.predictor()(0, windows[0], True)
    assert all(math.isfinite(plain[f]) for f in FORCES)
    for force in FORCES:
        t = plain.trust[force]
        assert (
            math.isnan(t.lo_n) and math.isnan(t.hi_n) and math.isnan(t.domain_score) and not t.out_of_domain
        )
    # and the switch the benchmark uses gives the plain forces
    bare = quick_models.predictor(trust=False)(0, windows[0], True)
    assert not hasattr(bare, "trust") and bare == pytest.approx(dict(plain))


def test_flagged_revolutions_carry_no_interval(raw_runs, stream_config, trusted_models, streamer):
    run = raw_runs(RUN)
    clean, _ = streamer(stream_config, run, [1000], trusted_models.predictor())
    az = run.signals.az.copy()
    for e in clean[5::6]:  # NaN at a few patch centres: those revolutions are flagged flag_nan
        centre = int(e.c_sample)
        az[centre - 3 : centre + 3] = np.nan
    damaged = type(run)(run.run, run.tdms, run.dat, _with_az(run.signals, az), run.info)
    estimates, _ = streamer(stream_config, damaged, [1000], trusted_models.predictor())
    flagged = [e for e in estimates if not e.usable and e.windows is not None]
    assert len(flagged) >= 4
    for e in flagged:
        for force in FORCES:
            assert math.isnan(e.forces[force]) and math.isnan(e.trust[force].lo_n)
            assert math.isnan(e.trust[force].hi_n)


def _with_az(signals, az):
    from dataclasses import replace

    return replace(signals, az=az)


def test_estimate_run_writes_the_columns_the_scores_and_the_figure(raw_runs, trusted_models, tmp_path):
    from matplotlib.collections import PolyCollection

    from tirelake.online.scoring import measured_vs_estimated
    from tirelake.steps.estimate import estimate_run

    run = raw_runs(RUN)
    out = tmp_path / f"{RUN}.parquet"
    result = estimate_run(run.tdms, dat=run.dat, out=out, models=trusted_models)
    frame = pl.read_parquet(out)
    assert set(TRUST_COLUMNS) <= set(frame.columns) and out.with_suffix(".png").stat().st_size > 10_000
    usable = frame.filter(pl.col("usable") & pl.col("fz_n_measured").is_not_null())
    for model in trusted_models.models:
        prefix, s = model.force.lower(), result.scores[model.force]
        measured = usable[f"{prefix}_n_measured"]
        inside = (measured >= usable[f"{prefix}_lo_n"]) & (measured <= usable[f"{prefix}_hi_n"])
        assert s["coverage"] == pytest.approx(inside.mean(), abs=1e-12)
        assert s["width_mean_n"] == pytest.approx(2 * model.estimator.interval_.half_width_n, rel=1e-9)
        assert s["out_of_domain"] == usable[f"{prefix}_out_of_domain"].sum()
        assert s["out_of_domain_share"] == pytest.approx(usable[f"{prefix}_out_of_domain"].mean())
    assert result.scores["Fz"]["coverage"] >= 0.5  # Fx's paper model (driving only) misses cornering
    summary = result.summary()
    assert summary["out_of_domain"]["any"] == frame.filter(pl.col("usable"))["out_of_domain"].sum()
    # the figure: the interval as a band, out-of-domain revolutions marked with a legend entry
    marked = frame.with_columns(
        (pl.col("revolution") % 9 == 0).alias("fz_out_of_domain"),
        (pl.col("revolution") % 9 == 0).alias("out_of_domain"),
    )
    figure = measured_vs_estimated(marked, result.scores, "test")
    left = figure.axes[2 * 2]  # Fz's time series
    assert any(isinstance(c, PolyCollection) for c in left.collections)
    labels = [t.get_text() for t in left.get_legend().get_texts()]
    assert "90 % interval" in labels and any(label.startswith("out of domain") for label in labels)


def test_the_onnx_graph_computes_the_interval_and_the_domain_check(
    trusted_models, lake_revolutions, tmp_path
):
    import onnx

    from tirelake.online.export import OUTPUT, TRUST_OUTPUTS, export_model, run_onnx_outputs

    for model in trusted_models.models:
        dataset = dataset_for(lake_revolutions, model.force, "nn")
        result = export_model(model, tmp_path, 71, check_inputs=dataset.X)
        graph = onnx.load(str(result.path))
        assert [o.name for o in graph.graph.output] == [OUTPUT, *TRUST_OUTPUTS]
        assert {n.op_type for n in graph.graph.node} >= {
            "Sub",
            "MatMul",
            "Mul",
            "ReduceSum",
            "Div",
            "Greater",
        }
        assert set(result.describe()["outputs"]) == {OUTPUT, *TRUST_OUTPUTS}
        rolled = np.roll(dataset.X[:50].reshape(50, -1, 71), 8, axis=2).reshape(50, -1)  # patch off-centre
        X = np.concatenate([dataset.X, rolled])
        got, want = run_onnx_outputs(result.path, X), model.estimator.predict_with_trust(X)
        np.testing.assert_allclose(got["domain_score"], want["domain_score"], rtol=1e-4)
        threshold = model.estimator.domain_.threshold_
        near = np.abs(want["domain_score"] - threshold) <= 1e-4 * threshold
        assert (got["out_of_domain"] == want["out_of_domain"])[~near].all() and got[
            "out_of_domain"
        ].dtype == bool
        span = model.estimator.scaler_._y_span
        for name in ("lo_n", "hi_n"):
            assert np.max(np.abs(got[name] - want[name])) <= 1e-5 * span
        if model.force != "Fx":  # Fx's domain (122 driving revolutions) sees the whole campaign as far
            assert want["out_of_domain"][-50:].mean() >= 0.5 and want["out_of_domain"][:-50].mean() < 0.05
    # the RNN: the same outputs from its wrapped torch module, the last revolution's window scored
    dataset = dataset_for(lake_revolutions, "Fz", "rnn")
    rnn = make_estimator("rnn", {"max_epochs": 3, "patience": 2}, dataset=dataset).fit(dataset.X, dataset.y)
    rnn.domain_ = InputDomain().fit(dataset.X, dataset.groups)
    rnn.interval_ = ConformalInterval(0.9).fit(dataset.y, rnn.predict(dataset.X))
    result = export_model(ForceModel("Fz", rnn, dataset.axes), tmp_path / "rnn", 71, check_inputs=dataset.X)
    assert result.outputs == (OUTPUT, *TRUST_OUTPUTS) and result.max_score_rel_diff <= 1e-4
    got, want = run_onnx_outputs(result.path, dataset.X[:200]), rnn.predict_with_trust(dataset.X[:200])
    np.testing.assert_allclose(got["domain_score"], want["domain_score"], rtol=1e-4)
    assert result.trust["half_width_n"] == rnn.interval_.half_width_n and result.trust["confidence"] == 0.9
