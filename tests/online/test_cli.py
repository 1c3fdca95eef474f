"""``tirelake estimate`` and ``tirelake export-onnx`` against a real (temporary) MLflow registry.

The champions are quick NNs registered by the training step itself (``champion_store``). The
estimate of a smoke run must reproduce the batch pipeline's NRMS on the same run with the same
model (the issue's "matches the batch NRMS"), with labels from the ingest's own clock fit.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import polars as pl
import pytest
import typer
from typer.testing import CliRunner

from tirelake.cli import estimate as estimate_cli
from tirelake.models.metrics import nrms

RUN = "d2_co_v060_fz4160_step"  # cornering at 60 km/h: Fy and Fz both carry information


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    estimate_cli.register(app)
    return app


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


def test_estimate_writes_the_revolutions_and_matches_the_batch_nrms(
    app, runner, champions, raw_runs, lake_revolutions, tmp_path
):
    from tirelake.model_store import load_models

    run = raw_runs(RUN)
    out = tmp_path / "est" / f"{RUN}.parquet"
    result = runner.invoke(app, ["estimate", str(run.tdms), "--dat", str(run.dat), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"{RUN}:" in result.output and "usable" in result.output and "out of domain" in result.output
    frame = pl.read_parquet(out)
    trust = {"fz_lo_n", "fz_hi_n", "fz_domain_score", "fz_out_of_domain", "out_of_domain"}
    assert trust <= set(frame.columns)
    for column in ("run", "revolution", "t_center_s", "speed_kph", "fx_n", "fy_n", "fz_n", "usable",
                   "flag_nan", "flag_irregular", "reason", "fz_n_measured"):  # fmt: skip
        assert column in frame.columns
    assert frame.height >= 45 and frame["usable"].sum() >= frame.height - 2
    assert frame.filter(pl.col("usable"))["speed_kph"].mean() == pytest.approx(61.4, abs=1.0)
    report = json.loads(out.with_suffix(".nrms.json").read_text())
    assert out.with_suffix(".png").stat().st_size > 10_000

    # the batch pipeline: the lake's windows and labels of the same run through the same champions
    models = load_models(n_points=71)
    lake = lake_revolutions.filter((pl.col("run") == RUN) & pl.col("usable")).sort("revolution")
    windows = np.stack([np.stack(lake[c].to_numpy()) for c in ("ax_win", "ay_win", "az_win")], axis=1)
    batch = models.predict_windows(windows.astype(np.float32))
    joined = frame.join(lake.select("revolution", "fz_n"), on="revolution", suffix="_lake")
    assert (joined["fz_n_measured"] - joined["fz_n_lake"]).abs().median() < 1.0  # the same clock fit
    for force, column in (("Fy", "fy_n"), ("Fz", "fz_n")):
        batch_nrms = nrms(lake[column].to_numpy(), batch[force])
        stream_nrms = report["nrms"][force]["nrms_pct"]
        assert abs(stream_nrms - batch_nrms) <= 0.12 * batch_nrms + 0.05, (force, batch_nrms, stream_nrms)
        assert report["nrms"][force]["revolutions"] >= lake.height - 2


def test_estimate_writes_csv_and_takes_the_rig_numbers_as_options(app, runner, champions, raw_runs, tmp_path):
    run = raw_runs("d1_fr_v090_step")
    lonely = tmp_path / "lonely" / run.tdms.name  # no campaign.yaml anywhere above it
    lonely.parent.mkdir()
    shutil.copy(run.tdms, lonely)
    out = tmp_path / "est.csv"
    args = ["estimate", str(lonely), "--out", str(out), "--force", "Fz", "-q"]
    refused = runner.invoke(app, args)
    assert refused.exit_code == 2 and "--counts-per-rev" in refused.output
    result = runner.invoke(app, [*args, "--counts-per-rev", "2048", "--range-g", "500", "--radius", "0.3106"])
    assert result.exit_code == 0, result.output
    frame = pl.read_csv(out)
    assert frame.height >= 55 and frame["fz_n"].drop_nulls().len() >= 55
    assert frame["fx_n"].null_count() == frame.height  # only the chosen force is estimated


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "does not exist"),
        ("suffix", ".parquet or .csv"),
        ("bad-dat", "clocks cannot be aligned"),
        ("uri", "no Fx model at models:/nowhere-fx@champion"),
    ],
)
def test_estimate_exits_2_with_one_line_on_bad_input(
    app, runner, champions, raw_runs, tmp_path, case, message
):
    run = raw_runs("d1_fr_v090_step")
    args = ["estimate", str(run.tdms), "--out", str(tmp_path / "e.parquet")]
    if case == "missing":
        args[1] = str(tmp_path / "nowhere.tdms")
    elif case == "suffix":
        args[-1] = str(tmp_path / "e.xlsx")
    elif case == "bad-dat":
        dat = tmp_path / "broken.dat"
        lines = run.dat.read_text().splitlines()
        dat.write_text("\n".join(lines[:2] + [ln.rsplit("\t", 1)[0] + "\t0.00" for ln in lines[2:]]) + "\n")
        args += ["--dat", str(dat)]
    else:
        args += ["--model-uri", "models:/nowhere-{force}@champion"]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("tirelake: error:") and message in lines[0]
    assert not (tmp_path / "e.parquet").exists()


def test_estimate_without_a_registered_champion_says_what_to_do(
    app, runner, raw_runs, mlflow_store, tmp_path
):
    from mlflow.tracking import MlflowClient

    MlflowClient(mlflow_store).search_experiments()  # a store that exists, with no model in it
    run = raw_runs("d1_fr_v090_step")
    result = runner.invoke(app, ["estimate", str(run.tdms), "--out", str(tmp_path / "e.parquet")])
    assert result.exit_code == 2
    assert "no Fx model at models:/tire-fx@champion" in result.output and "tirelake train" in result.output


def test_estimate_outside_a_project_writes_nothing_where_it_runs(
    app, runner, raw_runs, tmp_path, monkeypatch
):
    """Issue 20: it created ./mlflow.db in whatever folder it ran in, then said no model was found."""
    run = raw_runs("d1_fr_v090_step")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("TIRELAKE_ROOT", raising=False)
    result = runner.invoke(app, ["estimate", str(run.tdms), "--no-plot"])
    assert result.exit_code == 2
    assert f"no MLflow store at {elsewhere / 'mlflow.db'}" in result.output
    assert list(elsewhere.iterdir()) == []


def test_a_damaged_input_is_named_before_the_model_store_is_asked(app, runner, tmp_path, monkeypatch):
    """Issue 20: estimate-forces checked the registry before the input file."""
    bad = tmp_path / "run.tdms"
    bad.write_bytes(b"not a TDMS file at all" * 10)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("TIRELAKE_ROOT", str(tmp_path))
    result = runner.invoke(app, ["estimate-forces", str(bad), "--sample-rate", "10000", "--counts-per-rev",
                                 "2048", "--range-g", "500", "--radius", "0.31"])  # fmt: skip
    assert result.exit_code == 2
    assert "run.tdms" in result.output and "MLflow" not in result.output and "model" not in result.output


def test_export_onnx_writes_checks_and_logs_the_champions(app, runner, champions, tmp_path):
    from mlflow.tracking import MlflowClient

    result = runner.invoke(app, ["export-onnx", "--out", str(tmp_path / "onnx")])
    assert result.exit_code == 0, result.output
    client = MlflowClient(champions.uri, registry_uri=champions.uri)
    for force in ("fx", "fy", "fz"):
        assert (tmp_path / "onnx" / force / "model.onnx").is_file()
        doc = json.loads((tmp_path / "onnx" / force / "model.json").read_text())
        assert doc["exported"] and doc["max_scaled_diff"] <= 1e-5
        version = client.get_model_version_by_alias(f"tire-{force}", "champion")
        logged = {a.path for a in client.list_artifacts(version.run_id, "onnx")}
        assert logged == {"onnx/model.onnx", "onnx/model.json"}
        assert version.tags["onnx_artifact"] == "onnx/model.onnx"
    assert "logged to run" in result.output


def test_estimate_forces_is_the_same_command_under_the_flows_name(app, runner, tmp_path):
    result = runner.invoke(app, ["estimate-forces", "--help"])
    assert result.exit_code == 0 and "Same as `tirelake estimate`" in " ".join(result.output.split())
    missing = runner.invoke(app, ["estimate-forces", str(tmp_path / "nowhere.tdms")])
    assert missing.exit_code == 2 and "does not exist" in missing.output
