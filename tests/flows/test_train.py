"""Training shell: real MLflow on a temporary SQLite store, the smoke campaign's revolutions."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from tirelake.config import load_params
from tirelake.errors import BadInputError
from tirelake.models import dataset_for
from tirelake.steps.train import revolutions_for, train_all, train_force_method

# Cheaper hyperparameters than params.yaml's: the test is of the shell, not of the models' accuracy.
QUICK = {
    "rf": {"n_estimators": 20},
    "rnn": {"max_epochs": 40, "patience": 5},
    "gbm": {"max_iter": 60},
    "nn": {"max_epochs": 400},
}


def _params(methods: list[str]) -> dict:
    params = load_params(Path(__file__).resolve().parents[2])
    train = dict(params["train"])
    for method, overrides in QUICK.items():
        train[method] = {**(train.get(method) or {}), **overrides}
    train["methods"] = methods
    return {**params, "train": train}


@pytest.mark.slow
def test_every_force_and_method_is_tracked_registered_and_reproducible(
    smoke_lake: Path, mlflow_store: str, tmp_path: Path
) -> None:
    import mlflow
    from mlflow.tracking import MlflowClient

    methods = ["nn", "rf", "rnn", "gbm", "physics"]
    params = _params(methods)
    params["train"]["n_splits"] = 5  # every protocol still runs; 14 fits per model instead of 24
    results = train_all(smoke_lake, ["Fx", "Fy", "Fz"], methods, out_root=tmp_path / "models", params=params)
    assert len(results) == 15
    client = MlflowClient(mlflow_store, registry_uri=mlflow_store)
    campaign = results[0].campaign
    experiment = client.get_experiment_by_name(f"tirelake/{campaign}")
    assert experiment is not None
    runs = client.search_runs([experiment.experiment_id], max_results=100)
    parents = [r for r in runs if r.data.tags.get("tirelake.role") == "parent"]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId")]
    assert len(parents) == 1
    assert len(children) == 15
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parents[0].info.run_id}
    for run in children:
        metrics = run.data.metrics
        for key in (
            "test_nrms",
            "val_nrms",
            "train_seconds",
            "n_train",
            "n_test",
            "kfold.nrms_min",
            "kfold.nrms_mean",
            "kfold.nrms_max",
            "grouped.nrms_mean",
            "lodo.nrms_mean",
            "paper.test_rmse_n",
            "registered.grouped.nrms_pooled",
            "registered.grouped.interval_coverage",
            "registered.lodo.interval_coverage",
            "registered.grouped.out_of_domain_share",
            "registered.interval_half_width_n",
            "registered.domain_threshold",
        ):
            assert key in metrics, (run.info.run_name, key)
        assert run.data.tags["git_commit"] and run.data.tags["data_hash"]
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"plots", "scaler.json", "trust.json", "predictions"} <= artifacts
        plots = {a.path for a in client.list_artifacts(run.info.run_id, "plots")}
        assert plots == {
            "plots/measured_vs_estimated.png", "plots/residuals.png", "plots/registered_runs_held_out.png"
        }  # fmt: skip
        assert run.data.params["registered.maneuvers"] == "all"
        # the logged model carries the run's metrics (logged after it: MLflow links them itself)
        (output,) = run.outputs.model_outputs
        linked = {m.key for m in client.get_logged_model(output.model_id).metrics}
        assert {k for k in metrics if not k.startswith("history/")} <= linked, run.info.run_name
    nn_run = next(r for r in children if r.info.run_name == "Fz-nn")
    history = client.get_metric_history(nn_run.info.run_id, "history/val_mse_scaled")
    assert len(history) > 10 and [m.step for m in history[:3]] == [0, 1, 2]

    import skops.io as sio

    from tirelake.models import SKOPS_TRUSTED_TYPES

    table, _, _ = revolutions_for(smoke_lake, campaign, 71)
    by_name = {(r.force, r.method): r for r in results}
    for force, name in (("Fx", "tire-fx"), ("Fy", "tire-fy"), ("Fz", "tire-fz")):
        champion = client.get_model_version_by_alias(name, "champion")
        versions = [v for v in client.search_model_versions(f"name = '{name}'")]
        # the champion is the best *registered* (whole-range) model on runs held out
        held_out = {v.version: float(v.tags["registered.grouped_nrms"]) for v in versions}
        assert float(champion.tags["registered.grouped_nrms"]) == min(held_out.values())
        result = by_name[(force, champion.tags["method"])]
        assert held_out[champion.version] == pytest.approx(
            result.summary["registered"]["protocols"]["grouped"]["nrms_pooled"], abs=1e-6
        )
        # The registered model learnt from every labelled revolution, free rolling included.
        whole = dataset_for(table, force, champion.tags["method"], maneuvers=None)
        run = client.get_run(champion.run_id)
        assert int(run.data.params["registered.data_size"]) == len(whole)
        assert result.summary["registered"]["by_maneuver"]["free_rolling"] > 0
        # Reloaded from the registry, it is the stage's model.skops, with its domain and interval.
        pyfunc = mlflow.pyfunc.load_model(f"models:/{name}@champion")
        loaded = mlflow.sklearn.load_model(f"models:/{name}@champion")
        saved = sio.load(result.out_dir / "model.skops", trusted=SKOPS_TRUSTED_TYPES)
        X = whole.X[:200]
        assert np.allclose(np.asarray(pyfunc.predict(X)).ravel(), saved.predict(X))
        trust = loaded.predict_with_trust(X)
        assert np.array_equal(trust["out_of_domain"], saved.predict_with_trust(X)["out_of_domain"])
        assert np.allclose(trust["hi_n"] - trust["lo_n"], 2 * saved.interval_.half_width(trust["estimate_n"]))
        assert run.data.metrics["registered.domain_threshold"] == pytest.approx(loaded.domain_.threshold_)
        assert run.data.metrics["registered.interval_half_width_n"] == pytest.approx(
            loaded.interval_.half_width_n
        )

    for result in results:
        metrics = json.loads((result.out_dir / "metrics.json").read_text())
        assert metrics["protocols"].keys() == {"paper", "kfold", "grouped", "lodo"}
        assert metrics["registered"]["protocols"].keys() == {"grouped", "lodo"}
        assert (result.out_dir / "model.skops").is_file()
        predictions = pl.read_parquet(result.out_dir / "predictions.parquet")
        registered = predictions.filter(pl.col("protocol") == "registered/grouped")
        assert registered.height == metrics["registered"]["data_size"]
        assert registered.select(pl.col("lo_n") <= pl.col("estimated_n")).to_series().all()
        assert predictions.filter(pl.col("protocol") == "paper")["lo_n"].is_null().all()


def test_a_lake_without_revolutions_says_which_step_is_missing(smoke_lake: Path, tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    with pytest.raises(BadInputError, match=r"holds no runs; run `tirelake ingest"):
        revolutions_for(tmp_path / "empty", None, 71)
    ingested = tmp_path / "ingested"
    shutil.copytree(smoke_lake, ingested, ignore=shutil.ignore_patterns("revolutions", "sensor_calibration"))
    with pytest.raises(BadInputError, match=r"no revolutions table; run `tirelake featurize` first"):
        revolutions_for(ingested, None, 71)
    # every run quarantined: featurize ran and had nothing to do (issue 20: it said "run featurize")
    for part in (ingested / "runs").rglob("part-0.parquet"):
        table = pq.read_table(part)
        i = table.schema.get_field_index("status")
        pq.write_table(table.set_column(i, "status", pa.array(["quarantined"] * table.num_rows)), part)
    with pytest.raises(BadInputError, match=r"no run of the lake can be featurized \(46 quarantined\)"):
        revolutions_for(ingested, None, 71)


def test_unknown_force_or_method(smoke_lake: Path) -> None:
    with pytest.raises(BadInputError, match="unknown force"):
        train_force_method(smoke_lake, "Mz", "nn", track=False)
    with pytest.raises(BadInputError, match="unknown method"):
        train_force_method(smoke_lake, "Fz", "svm", track=False)


def test_too_few_revolutions_for_ten_folds(smoke_lake: Path, tmp_path: Path) -> None:
    """Six driving revolutions of one run: the 10-fold CV is n/a there (the table says why; see
    the one-driving-run test below), but the registered model needs two runs to calibrate its
    interval on a run held out, and the paper split seven revolutions: each says so, by name."""
    lake = tmp_path / "lake"
    shutil.copytree(smoke_lake, lake)
    folder = lake / "revolutions"
    keep = {p for p in folder.rglob("*.parquet") if "dr_v030" in str(p) and "d2_" in str(p)}
    for path in folder.rglob("*.parquet"):
        if path not in keep:
            path.unlink()
        else:
            frame = pl.read_parquet(path)
            frame.head(6).write_parquet(path)
    params = _params(["physics"])
    params["train"]["protocols"] = ["kfold"]
    with pytest.raises(BadInputError, match=r"only 1 run, so no run can be held out"):
        train_force_method(lake, "Fx", "physics", track=False, out_root=tmp_path / "m", params=params)
    params["train"]["protocols"] = ["paper"]
    with pytest.raises(BadInputError, match=r"only 6 revolutions, too few for a 70/15/15 split"):
        train_force_method(lake, "Fx", "physics", track=False, out_root=tmp_path / "m", params=params)


def test_cli_bad_input_exits_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tirelake.cli.__main__",
            "train",
            "--lake",
            str(tmp_path / "nolake"),
            "--no-track",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2 and "holds no runs" in proc.stderr


def test_a_champion_that_knows_how_far_to_trust_it_never_loses_to_an_older_model(mlflow_store: str) -> None:
    """The same data trained by older code (the paper's model, no registered NRMS) is the same
    session, and its per-fold NRMS is lower: it must not take the alias from a registered model."""
    from mlflow.tracking import MlflowClient

    from tirelake import tracking

    tracking.setup()
    client = MlflowClient()
    client.create_registered_model("tire-fz")
    session = "campaign:abc"

    def version(tags: dict[str, str]) -> str:
        mv = client.create_model_version(
            "tire-fz", source="file:///nowhere", tags={tracking.TAG_SESSION: session, **tags}
        )
        return mv.version

    old = version({"method": "nn", "grouped_nrms_mean": "0.620"})  # before the two roles
    new_nn = version({"method": "nn", "grouped_nrms_mean": "0.620", "registered.grouped_nrms": "0.630"})
    version({"method": "rf", "grouped_nrms_mean": "0.750", "registered.grouped_nrms": "0.780"})
    version({"method": "nn", "registered.grouped_nrms": "0.1", tracking.TAG_SESSION: "other:session"})
    assert tracking.set_champion("Fz", session, "grouped") == (new_nn, "nn", pytest.approx(0.63))
    assert client.get_model_version_by_alias("tire-fz", "champion").version == new_nn != old
    # a session of older models only: their paper-role tags still choose
    client.create_registered_model("tire-fx")
    first = client.create_model_version(
        "tire-fx",
        source="file:///a",
        tags={tracking.TAG_SESSION: "s", "method": "rf", "grouped_nrms_mean": "3"},
    )
    client.create_model_version(
        "tire-fx",
        source="file:///b",
        tags={tracking.TAG_SESSION: "s", "method": "nn", "grouped_nrms_mean": "4"},
    )
    assert tracking.set_champion("Fx", "s", "grouped") == (first.version, "rf", 3.0)


def test_the_cli_reports_progress_as_plain_lines_when_not_a_terminal(
    smoke_lake: Path, tmp_path: Path
) -> None:
    """Piped (CI, a DVC log): one line per few seconds and one at the end, never a bar's carriage returns."""
    proc = subprocess.run(
        [sys.executable, "-m", "tirelake.cli.__main__", "train", "--lake", str(smoke_lake),
         "--method", "physics", "--no-track", "--out", str(tmp_path / "models"), "--workers", "2"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("train physics: fits ")]
    assert lines, proc.stderr
    done, total = (int(v) for v in re.match(r"train physics: fits (\d+) of (\d+)", lines[-1]).groups())
    # every fit of both roles for the three forces: 4 protocols, then runs and days held out, fit on all
    assert done == total and total > 3 * 20
    assert lines[-1].endswith("about 0:00 left") and "\r" not in proc.stderr
    for force in ("Fx", "Fy", "Fz"):
        assert (tmp_path / "models" / f"{force}-physics" / "metrics.json").is_file()


def test_a_campaign_with_one_driving_run_trains_fx_and_reports_the_protocols_it_cannot_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One driving run on one day: Fx's runs-held-out and day-held-out protocols cannot run. The
    stage succeeds (so `dvc repro` does), with n/a and the reason in metrics.json and the table;
    the registered role, on every maneuver, has runs and days enough."""
    from typer.testing import CliRunner

    from tirelake.cli import report as report_cli
    from tirelake.cli import train as train_cli
    from tirelake.features.params import FeatureParams
    from tirelake.rig.simulator import simulate
    from tirelake.steps.featurize import featurize_campaign, lake_campaigns
    from tirelake.steps.ingest import ingest_campaign
    from tirelake.steps.report import build_report

    runs = ["d1_fr_v060_step", "d2_fr_v060_step", "d3_dr_v060_step"]
    campaign = simulate("smoke", seed=5, out=tmp_path / "campaign", runs=runs).campaign_dir
    lake = tmp_path / "lake"
    ingest_campaign(campaign, lake)
    (name,) = lake_campaigns(lake)
    featurize_campaign(lake, name, FeatureParams())
    monkeypatch.setenv("TIRELAKE_ROOT", str(tmp_path))  # no params.yaml there: the defaults
    import typer

    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    for module in (train_cli, report_cli):
        module.register(app)
    out = tmp_path / "models"
    args = [
        "train",
        "--lake",
        str(lake),
        "--target",
        "Fx",
        "--method",
        "physics",
        "--no-track",
        "--out",
        str(out),
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, (result.output, result.exception)
    metrics = json.loads((out / "Fx-physics" / "metrics.json").read_text())
    protocols = metrics["protocols"]
    assert protocols["paper"]["n_folds"] == 1 and np.isfinite(metrics["test_nrms"])
    for protocol, reason in (("grouped", "only 1 run"), ("lodo", "one day")):
        assert protocols[protocol]["n_folds"] == 0 and np.isnan(protocols[protocol]["nrms_mean"])
        assert protocols[protocol]["note"].startswith("n/a: ") and reason in protocols[protocol]["note"]
    registered = metrics["registered"]["protocols"]
    assert np.isfinite(registered["grouped"]["nrms_pooled"]) and np.isfinite(
        registered["lodo"]["nrms_pooled"]
    )
    table = build_report(out, tmp_path / "reports").markdown
    row = next(line for line in table.splitlines() if line.startswith("| Fx | Physics"))  # the first table
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[5] == "—" and cells[6] == "—"  # runs held out, day held out
    assert "Fx, runs held out: n/a: " in table and "Fx, day held out: n/a: " in table
