"""Training, the step: every (force, method) in two roles, tracked in MLflow, registered, and the
champion of each force chosen by runs held out.

``train_force_method`` is the one step: the CLI (what a DVC stage runs) and the Prefect task call
it alike. It reads the ``revolutions`` table from the lake and trains two roles
(``tirelake.models.registered``):

* **the paper's**: its maneuver filters and its four protocols side by side
  (``tirelake.models.protocols``), for the NRMS table;
* **the registered**: every labelled revolution (``train.registered.maneuvers``), evaluated by
  runs and the day held out, fitted on all of them, with its out-of-domain check and its 90 %
  conformal interval calibrated by run. This is the model saved (``model.skops``) and registered
  as ``tire-fx|fy|fz``; ``@champion`` goes to the method with the best runs-held-out NRMS of
  this role.

It writes the stage's outputs (metrics JSON for ``dvc metrics``, fold NRMS and predictions of both
roles for the report, the registered model), and logs one MLflow child run under the session's
parent with params, metrics of both roles, per-epoch histories (``log_batch``), the scaler, the
domain and interval descriptions, plots and the model (skops, with signature and input example).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from tirelake import tracking
from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError
from tirelake.features.params import window_points
from tirelake.lake import store
from tirelake.lake.location import Lake, S3Lake, as_lake
from tirelake.models import SKOPS_TRUSTED_TYPES, dataset_for, make_estimator, skops_io
from tirelake.models.dataset import FORCES
from tirelake.models.fitting import FitPool, FitProgress, default_workers
from tirelake.models.protocols import submit_protocols
from tirelake.models.registered import RegisteredRole, same_samples, submit_registered
from tirelake.steps.train_params import TrainParams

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
    registered: RegisteredRole | None = field(default=None, repr=False)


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


def _no_revolutions(lake: Lake) -> str:
    """Why the lake has nothing to train on, as the next step to take."""
    from tirelake.lake.scan import scan_raw

    try:
        statuses = scan_raw(lake, "runs").select("status").collect()["status"].value_counts()
    except Exception:  # an unreadable runs table: featurize says which part
        statuses = pl.DataFrame({"status": [], "count": []})
    counts = dict(zip(statuses["status"].to_list(), statuses["count"].to_list(), strict=True))
    if not counts:
        return f"{lake}: the lake holds no runs; run `tirelake ingest CAMPAIGN_DIR --lake {lake}` first"
    usable = counts.get("ingested", 0) + counts.get("unlabelled", 0)
    if not usable:
        detail = ", ".join(f"{n} {status}" for status, n in sorted(counts.items()))
        return (
            f"{lake}: no run of the lake can be featurized ({detail}); see why with "
            '`tirelake query "SELECT day, run, status, reason FROM runs"`'
        )
    return f"{lake}: the lake has no revolutions table; run `tirelake featurize` first"


def _pick_campaign(lake: Lake, campaigns: list[str], campaign: str | None) -> str:
    """The campaign to train: ``campaign`` (an id, or a campaign folder: its campaign.yaml's id), or
    the lake's only one."""
    from tirelake.rig.campaign import named_campaign

    if not campaigns:
        raise BadInputError(_no_revolutions(lake))
    if campaign is not None:
        campaign = named_campaign(campaign)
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


def _plain(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


@dataclass
class PendingTraining:
    """One (force, method) whose fits are queued in a pool: both roles, waiting to be finished."""

    force: str
    method: str
    campaign: str
    data_hash: str
    dataset: Any  # the paper role's ForceDataset
    whole: Any  # the registered role's
    estimator: Any
    protocols: dict[str, Any]  # name -> PendingProtocol
    role: Any  # PendingRole
    options: dict[str, Any]
    started: float


def submit_force_method(
    force: str,
    method: str,
    table: tuple[pl.DataFrame, str, str],
    params: dict[str, Any],
    pool: FitPool | None = None,
) -> PendingTraining:
    """Build one (force, method)'s datasets and queue every fit of both roles in ``pool``."""
    started = time.perf_counter()
    train = TrainParams.from_params(params)
    if force not in FORCES:
        raise BadInputError(f"unknown force {force!r}: choose one of {', '.join(FORCES)}")
    frame, campaign, data_hash = table
    layout = train.layout(force)
    dataset = dataset_for(frame, force, method, **layout)
    estimator = make_estimator(method, train.estimator(method), dataset=dataset)
    protocols = train.protocols or PROTOCOLS
    pending = submit_protocols(dataset, estimator, protocols, train.protocol_options(), pool)
    options = train.registered.options()
    whole = dataset_for(frame, force, method, maneuvers=options["maneuvers"], **layout)
    role = submit_registered(
        whole,
        estimator,
        n_splits=options["n_splits"],
        random_state=train.random_state,
        confidence=options["confidence"],
        adaptive=options["adaptive"],
        domain=options["domain"],
        reuse=pending if same_samples(dataset, whole) else None,
        pool=pool,
    )
    return PendingTraining(
        force, method, campaign, data_hash, dataset, whole, estimator, pending, role, options, started
    )


def finish_force_method(
    pending: PendingTraining,
    *,
    out_root: Path | None = None,
    params: dict[str, Any] | None = None,
    track: bool = True,
    parent_run_id: str | None = None,
) -> TrainResult:
    """Wait for one (force, method)'s fits; write its outputs; log and register it in MLflow."""
    all_params = params or load_params()
    train = TrainParams.from_params(all_params)
    force, method, dataset, whole = pending.force, pending.method, pending.dataset, pending.whole
    results = {name: p.result() for name, p in pending.protocols.items()}
    role = pending.role.result()
    model = role.model
    out_dir = (out_root or resolve(train.out)) / f"{force}-{method}"
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = _summary(
        force, method, pending.campaign, pending.data_hash, dataset, pending.estimator, results
    )
    summary["random_state"] = train.random_state  # the folds' seed (calibration-effect)
    summary["registered"] = _plain(role.summary(whole, pending.options["maneuvers"]))
    _write_outputs(out_dir, summary, results, dataset, model, role)
    result = TrainResult(
        force, method, pending.campaign, summary, out_dir, notes=[r.note for r in results.values() if r.note],
        registered=role,
    )  # fmt: skip
    if track:
        _track(result, results, dataset, whole, model, all_params, pending.data_hash, parent_run_id)
    result.seconds = time.perf_counter() - pending.started
    return result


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
    pool: FitPool | None = None,
) -> TrainResult:
    """Train and evaluate one (force, method); write its outputs; log and register it in MLflow."""
    all_params = params or load_params()
    table = table or revolutions_for(lake, campaign, window_points(all_params))
    pending = submit_force_method(force, method, table, all_params, pool)
    return finish_force_method(
        pending, out_root=out_root, params=all_params, track=track, parent_run_id=parent_run_id
    )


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
        out |= _paper_fold(fold) | {"val_nrms": fold.val_nrms, "n_val": fold.n_val}
    return _plain(out)


def _paper_fold(fold: Any) -> dict[str, Any]:
    """The paper split's numbers, as metrics.json and the MLflow run both carry them."""
    return {
        "test_nrms": fold.test_nrms,
        "test_rmse_n": fold.test_rmse,
        "train_seconds": fold.train_seconds,
        "n_train": fold.n_train,
        "n_test": fold.n_test,
    }


def _write_outputs(out_dir: Path, summary: dict[str, Any], results, dataset, model, role) -> None:
    """What the DVC stage declares: metrics.json (small, diffable), folds.json, predictions, model.

    ``predictions.parquet`` holds the held-out predictions of both roles: the paper's protocols
    (``protocol`` = paper, kfold, grouped, lodo) and the registered role's (``registered/grouped``,
    ``registered/lodo``) with their interval (``lo_n``, ``hi_n``) and domain check
    (``domain_score``, ``out_of_domain``), each from a calibration that never saw the revolution.
    """
    sio = skops_io()
    (out_dir / "metrics.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    folds = {name: [float(v) for v in r.nrms_values] for name, r in results.items()}
    folds |= {f"registered/{name}": [float(v) for v in r.nrms_values] for name, r in role.results.items()}
    (out_dir / "folds.json").write_text(json.dumps(folds, indent=2) + "\n")
    frames = [
        r.predictions(dataset).with_columns(pl.lit(name).alias("protocol")) for name, r in results.items()
    ]
    frames.append(role.predictions())
    pl.concat(frames, how="diagonal_relaxed").write_parquet(out_dir / "predictions.parquet")
    sio.dump(model, out_dir / "model.skops")


def _track(
    result: TrainResult, results, paper_data, dataset, model, all_params, data_hash, parent_run_id
) -> None:
    """One child run: both roles' params and metrics, plots, the registered model and its trust."""
    import matplotlib.pyplot as plt
    import mlflow
    from mlflow.models import infer_signature
    from mlflow.tracking import MlflowClient

    from tirelake.models.plots import measured_vs_estimated, residuals

    role = result.registered
    assert role is not None
    train = TrainParams.from_params(all_params)
    tracking.setup(train.mlflow_uri)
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
    registered = result.summary["registered"]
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
                "data_size": result.summary["data_size"],
                "protocols": ",".join(results),
                "registered.maneuvers": ",".join(registered["maneuvers"])
                if isinstance(registered["maneuvers"], list)
                else registered["maneuvers"],
                "registered.data_size": registered["data_size"],
                "registered.confidence": role.interval.confidence,
            }
        )
        metrics: dict[str, float] = {}
        for r in results.values():
            metrics |= {k.replace("/", "."): float(v) for k, v in r.metrics().items()}
        metrics |= role.metrics()
        if "paper" in results:
            fold = results["paper"].folds[0]
            metrics |= _paper_fold(fold)
            if fold.val_nrms is not None:
                metrics["val_nrms"] = fold.val_nrms
        figures = [
            (
                measured_vs_estimated(
                    role.frames["grouped"], f"{name}, registered (whole range): runs held out"
                ),
                "plots/registered_runs_held_out.png",
            )
        ]
        paper = results.get("paper")
        if paper is not None:
            preds = paper.predictions(paper_data)
            figures += [
                (
                    measured_vs_estimated(preds, f"{name} (paper split, test)"),
                    "plots/measured_vs_estimated.png",
                ),
                (residuals(preds, f"{name} (paper split, test)"), "plots/residuals.png"),
            ]
            keys = preds.select("campaign", "day", "run", "revolution")
            keys_path = result.out_dir / "paper_test_keys.parquet"
            keys.write_parquet(keys_path)
            mlflow.log_artifact(str(keys_path), "predictions")
        for figure, path in figures:
            mlflow.log_figure(figure, path)
            plt.close(figure)
        mlflow.log_dict(model.scaler_.to_dict(), "scaler.json")
        mlflow.log_dict(
            {"interval": role.interval.describe(), "domain": role.domain.describe()}, "trust.json"
        )
        mlflow.log_artifact(str(result.out_dir / "predictions.parquet"), "predictions")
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
        # After the model, not before: MLflow 3's log_model copies every metric the run already
        # has onto the logged model, one history query per metric (0.25 s a log_model on a
        # scratch SQLite store with 90 metrics and two 1500-epoch curves, 0.05 s after); a metric
        # logged after it is linked to the model by MLflow itself (the run's model output at
        # step 0), so the run and the model show the same.
        mlflow.log_metrics(metrics)
        if getattr(model, "history_", None):
            tracking.log_metric_history(run.info.run_id, model.history_)
    client = MlflowClient()
    model_name = tracking.REGISTERED_MODEL[result.force]
    version_tags = {
        "method": result.method,
        tracking.TAG_SESSION: session,
        "data_hash": data_hash,
        "run_id": result.run_id or "",
        "role": "registered: every labelled revolution (whole operating range)",
        "interval_half_width_n": f"{role.interval.half_width_n:.3f}",
        "domain_threshold": f"{role.domain.threshold_:.4f}",
    }
    # Paper-role numbers keep their tag names; the champion is chosen on the registered role's
    # pooled NRMS of runs held out (``registered.<protocol>_nrms``, see tracking.set_champion).
    for protocol, summary in result.summary["protocols"].items():
        version_tags[f"{protocol}_nrms_mean"] = f"{summary['nrms_mean']:.6f}"
    for protocol, summary in registered["protocols"].items():
        version_tags[f"registered.{protocol}_nrms"] = f"{summary['nrms_pooled']:.6f}"
        if summary.get("interval"):
            version_tags[f"registered.{protocol}_interval_coverage"] = (
                f"{summary['interval']['coverage']:.4f}"
            )
    for key, value in version_tags.items():
        client.set_model_version_tag(model_name, result.model_version, key, value)
    protocol = train.champion_protocol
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
    on_progress: Callable[[FitProgress], None] | None = None,
    workers: int | None = None,
) -> list[TrainResult]:
    """Every (force, method): all their fits queued at once in one ``FitPool``, finished in turn.

    The pool starts them longest first (``FitPool.held``: the costliest pair first), and this
    thread finishes the pairs in that order; ``on_result`` sees them so, the list returned is in
    ``forces`` × ``methods`` order. ``workers`` (default params.yaml ``train.workers``; 0 = one
    per core) fits run side by side; while the pool fits the later pairs, this thread writes, logs
    and registers the earlier ones. The outputs are the same for any number of workers (``models.fitting``).
    """
    all_params = params or load_params()
    train = TrainParams.from_params(all_params)
    table = revolutions_for(lake, campaign, window_points(all_params))
    count = default_workers(train.workers if workers is None else workers)
    out: list[TrainResult] = []
    pairs = [(force, method) for force in forces for method in methods]
    with FitPool(count, on_progress) as pool:
        with pool.held() as held:  # every fit queued before the first starts: longest first
            pending = []
            for pair in pairs:
                held.group(pair)
                pending.append(submit_force_method(*pair, table, all_params, pool))
        by_pair = dict(zip(pairs, pending, strict=True))
        started = held.order + [p for p in pairs if p not in held.order]  # (a pair with no fit: last)
        for pair in started:  # the order they started in, so each is done about when reached
            wait(held.futures(pair))
            with pool.caller_busy():  # writing and logging beside the later pairs' fits
                finished = finish_force_method(
                    by_pair[pair],
                    out_root=out_root,
                    params=all_params,
                    track=track,
                    parent_run_id=parent_run_id,
                )
            out.append(finished)
            if on_result:
                on_result(out[-1])
    rank = {pair: i for i, pair in enumerate(pairs)}
    return sorted(out, key=lambda r: rank[(r.force, r.method)])


__all__ = [
    "PendingTraining",
    "TrainResult",
    "finish_force_method",
    "revolutions_for",
    "submit_force_method",
    "train_all",
    "train_force_method",
]
