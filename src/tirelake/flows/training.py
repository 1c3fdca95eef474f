"""Training, the step: every (force, method) under every protocol, tracked in MLflow, registered, and the
champion of each force chosen by the grouped protocol.

``train_force_method`` is the one step: the CLI (what a DVC stage runs) and the Prefect task call
it alike. It reads the ``revolutions`` table from the lake, runs the protocols side by side
(tirelake.models.protocols), writes the stage's outputs (metrics JSON for ``dvc metrics``, fold
NRMS and predictions for the report, the fitted model), and logs one MLflow child run under the
session's parent with params, metrics, per-epoch histories (``log_batch``), the scaler, plots and
the model (skops, with signature and input example), registered as ``tire-fx|fy|fz``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from tirelake import tracking
from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError
from tirelake.lake import store
from tirelake.lake.location import Lake, S3Lake, as_lake
from tirelake.models import SKOPS_TRUSTED_TYPES, dataset_for, evaluate, make_estimator
from tirelake.models.dataset import FORCES

PROTOCOLS = ("paper", "kfold", "grouped", "lodo")
PIP_REQUIREMENTS = ["numpy==2.4.6", "scikit-learn==1.9.1", "skops==0.16.0", "torch==2.13.0", "polars==2.2.0"]


@dataclass
class TrainResult:
    force: str
    method: str
    campaign: str
    summary: dict[str, Any]
    out_dir: Path
    run_id: str | None = None
    model_version: str | None = None
    champion: tuple[str, str, float] | None = None
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


def _train_params(params: dict[str, Any] | None = None) -> dict[str, Any]:
    return (params or load_params()).get("train", {})


def revolutions_for(lake: Lake, campaign: str | None, n_points: int) -> tuple[pl.DataFrame, str, str]:
    """The campaign's revolutions table, its id, and the content hash of its files (the session).

    The hash is the same for the same files in a folder or in an ``s3://`` lake.
    """
    from tirelake.features.table import register_revolutions
    from tirelake.lake.scan import scan_table

    lake = as_lake(lake)
    campaign = _pick_campaign(lake, _revolution_campaigns(lake), campaign)
    register_revolutions(n_points)
    table = scan_table(lake, "revolutions", campaign=campaign).collect()
    return table, campaign, store.campaign_hash(lake, "revolutions", campaign)[:16]


def _revolution_campaigns(lake: Lake) -> list[str]:
    """The campaigns with a revolutions partition, sorted."""
    if isinstance(lake, S3Lake):
        from tirelake.lake.location import check_reachable

        check_reachable(lake)
        folders = lake.list_folders("revolutions")
    else:
        folder = lake / "revolutions"
        folders = [p.name for p in folder.glob("campaign=*")] if folder.is_dir() else []
    return sorted(f.split("=", 1)[1] for f in folders if f.startswith("campaign="))


def _pick_campaign(lake: Lake, campaigns: list[str], campaign: str | None) -> str:
    if not campaigns:
        raise BadInputError(f"{lake}: the lake has no revolutions table; run `tirelake featurize` first")
    if campaign is None:
        if len(campaigns) > 1:
            raise BadInputError(
                f"{lake}: the lake holds campaigns {', '.join(campaigns)}; choose one with --campaign"
            )
        return campaigns[0]
    if campaign not in campaigns:
        raise BadInputError(
            f"{lake}: no revolutions of campaign '{campaign}' (there are: {', '.join(campaigns)})"
        )
    return campaign


def _window_points(params: dict[str, Any]) -> int:
    feat = params.get("featurize", {})
    return round(float(feat.get("window_deg", 35.0)) / float(feat.get("step_deg", 0.5))) + 1


def _protocol_options(train: dict[str, Any]) -> dict[str, dict[str, Any]]:
    seed = int(train.get("random_state", 0))
    k = int(train.get("n_splits", 10))
    return {
        "paper": {"random_state": seed},
        "kfold": {"n_splits": k, "random_state": seed},
        "grouped": {"n_splits": k, "random_state": seed},
        "lodo": {"random_state": seed},
    }


def _plain(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def train_force_method(
    lake: Lake,
    force: str,
    method: str,
    *,
    campaign: str | None = None,
    out_root: Path | None = None,
    params: dict[str, Any] | None = None,
    track: bool = True,
    parent_run_id: str | None = None,
    table: tuple[pl.DataFrame, str, str] | None = None,
) -> TrainResult:
    """Train and evaluate one (force, method); write its outputs; log and register it in MLflow."""
    started = time.perf_counter()
    all_params = params or load_params()
    train = _train_params(all_params)
    if force not in FORCES:
        raise BadInputError(f"unknown force {force!r}: choose one of {', '.join(FORCES)}")
    frame, campaign, data_hash = table or revolutions_for(lake, campaign, _window_points(all_params))
    axes = (train.get("axes") or {}).get(force)
    dataset = dataset_for(frame, force, method, **({"axes": axes} if axes else {}))
    estimator = make_estimator(method, train.get(method) or {}, dataset=dataset)
    protocols = tuple(train.get("protocols") or PROTOCOLS)
    results = evaluate(dataset, estimator, protocols, _protocol_options(train))
    model = results["paper"].model if "paper" in results else None
    out_dir = (out_root or resolve(train.get("out", "data/models"))) / f"{force}-{method}"
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = _summary(force, method, campaign, data_hash, dataset, estimator, results)
    _write_outputs(out_dir, summary, results, dataset, model)
    result = TrainResult(
        force, method, campaign, summary, out_dir, notes=[r.note for r in results.values() if r.note]
    )
    if track:
        _track(result, results, dataset, model, all_params, data_hash, parent_run_id)
    result.seconds = time.perf_counter() - started
    return result


def _summary(force, method, campaign, data_hash, dataset, estimator, results) -> dict[str, Any]:
    protocols = {
        name: {**r.summary(), "n_splits_requested": r.n_splits_requested, "note": r.note}
        for name, r in results.items()
    }
    out: dict[str, Any] = {
        "force": force,
        "method": method,
        "campaign": campaign,
        "data_hash": data_hash,
        "data_size": len(dataset),
        "axes": list(dataset.axes),
        "params": {k: _plain(v) for k, v in estimator.get_params().items()},
        "protocols": protocols,
    }
    if "paper" in results:
        fold = results["paper"].folds[0]
        out |= {
            "test_nrms": fold.test_nrms,
            "val_nrms": fold.val_nrms,
            "test_rmse_n": fold.test_rmse,
            "train_seconds": fold.train_seconds,
            "n_train": fold.n_train,
            "n_val": fold.n_val,
            "n_test": fold.n_test,
        }
    return _plain(out)


def _write_outputs(out_dir: Path, summary: dict[str, Any], results, dataset, model) -> None:
    """What the DVC stage declares: metrics.json (small, diffable), folds.json, predictions, model."""
    import skops.io as sio

    (out_dir / "metrics.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    folds = {name: [float(v) for v in r.nrms_values] for name, r in results.items()}
    (out_dir / "folds.json").write_text(json.dumps(folds, indent=2) + "\n")
    frames = [
        r.predictions(dataset).with_columns(pl.lit(name).alias("protocol")) for name, r in results.items()
    ]
    pl.concat(frames, how="vertical_relaxed").write_parquet(out_dir / "predictions.parquet")
    if model is not None:
        sio.dump(model, out_dir / "model.skops")


def _track(result: TrainResult, results, dataset, model, all_params, data_hash, parent_run_id) -> None:
    import matplotlib.pyplot as plt
    import mlflow
    from mlflow.models import infer_signature
    from mlflow.tracking import MlflowClient

    from tirelake.models.plots import measured_vs_estimated, residuals

    train = _train_params(all_params)
    tracking.setup(train.get("mlflow_uri"))
    experiment_id = tracking.ensure_experiment(result.campaign)
    session = f"{result.campaign}:{data_hash}"
    tags = {
        "campaign": result.campaign,
        "git_commit": tracking.git_commit(),
        "data_hash": data_hash,
        "dvc_stage": os.environ.get("DVC_STAGE", ""),
    }
    parent = parent_run_id or tracking.session_parent(experiment_id, session, tags, f"training on {session}")
    name = f"{result.force}-{result.method}"
    with mlflow.start_run(
        experiment_id=experiment_id,
        run_name=name,
        parent_run_id=parent,
        tags={**tags, "force": result.force, "method": result.method, tracking.TAG_SESSION: session},
    ) as run:
        result.run_id = run.info.run_id
        mlflow.log_params(
            {f"model.{k}": v for k, v in result.summary["params"].items()}
            | {
                "force": result.force,
                "method": result.method,
                "axes": ",".join(dataset.axes),
                "data_size": len(dataset),
                "protocols": ",".join(results),
            }
        )
        metrics: dict[str, float] = {}
        for r in results.values():
            metrics |= {k.replace("/", "."): float(v) for k, v in r.metrics().items()}
        if "paper" in results:
            fold = results["paper"].folds[0]
            metrics |= {
                "test_nrms": fold.test_nrms,
                "test_rmse_n": fold.test_rmse,
                "train_seconds": fold.train_seconds,
                "n_train": fold.n_train,
                "n_test": fold.n_test,
            }
            if fold.val_nrms is not None:
                metrics["val_nrms"] = fold.val_nrms
        mlflow.log_metrics(metrics)
        if model is not None and getattr(model, "history_", None):
            tracking.log_metric_history(run.info.run_id, model.history_)
        paper = results.get("paper")
        if paper is not None and model is not None:
            preds = paper.predictions(dataset)
            for figure, path in (
                (
                    measured_vs_estimated(preds, f"{name} (paper split, test)"),
                    "plots/measured_vs_estimated.png",
                ),
                (residuals(preds, f"{name} (paper split, test)"), "plots/residuals.png"),
            ):
                mlflow.log_figure(figure, path)
                plt.close(figure)
            mlflow.log_dict(model.scaler_.to_dict(), "scaler.json")
            mlflow.log_artifact(str(result.out_dir / "predictions.parquet"), "predictions")
            keys = dataset.keys[paper.folds[0].test_index]
            keys_path = result.out_dir / "paper_test_keys.parquet"
            keys.write_parquet(keys_path)
            mlflow.log_artifact(str(keys_path), "predictions")
            example = dataset.X[:3]
            info = mlflow.sklearn.log_model(
                model,
                name="model",
                signature=infer_signature(example, model.predict(example)),
                input_example=example,
                registered_model_name=tracking.REGISTERED_MODEL[result.force],
                skops_trusted_types=SKOPS_TRUSTED_TYPES,
                pip_requirements=PIP_REQUIREMENTS,
            )
            result.model_version = str(info.registered_model_version)
    if result.model_version is not None:
        client = MlflowClient()
        model_name = tracking.REGISTERED_MODEL[result.force]
        version_tags = {
            "method": result.method,
            tracking.TAG_SESSION: session,
            "data_hash": data_hash,
            "run_id": result.run_id or "",
        }
        for protocol, summary in result.summary["protocols"].items():
            version_tags[f"{protocol}_nrms_mean"] = f"{summary['nrms_mean']:.6f}"
        for key, value in version_tags.items():
            client.set_model_version_tag(model_name, result.model_version, key, value)
        protocol = train.get("champion_protocol", "grouped")
        if protocol not in result.summary["protocols"]:
            protocol = next(iter(result.summary["protocols"]))
        result.champion = tracking.set_champion(result.force, session, protocol)


def train_all(
    lake: Lake,
    forces: Sequence[str],
    methods: Sequence[str],
    *,
    campaign: str | None = None,
    out_root: Path | None = None,
    params: dict[str, Any] | None = None,
    track: bool = True,
    parent_run_id: str | None = None,
    on_result: Callable[[TrainResult], None] | None = None,
) -> list[TrainResult]:
    """Every (force, method) in turn, in this process (the estimators set process-wide thread counts)."""
    all_params = params or load_params()
    table = revolutions_for(lake, campaign, _window_points(all_params))
    out: list[TrainResult] = []
    for force in forces:
        for method in methods:
            out.append(
                train_force_method(
                    lake,
                    force,
                    method,
                    out_root=out_root,
                    params=all_params,
                    track=track,
                    parent_run_id=parent_run_id,
                    table=table,
                )
            )
            if on_result:
                on_result(out[-1])
    return out


__all__ = ["TrainResult", "revolutions_for", "train_all", "train_force_method"]
