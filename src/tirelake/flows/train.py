"""The Prefect flow ``train-models``: the training step (flows/training.py) as tasks, one parent
MLflow run per flow run, the summary as a table artifact.

The (force, method) tasks run one after another in the flow's process, each with its fits side
by side in a ``FitPool`` (params.yaml ``train.workers``; 0 = one per core), and each logs its
progress (fit i of n, elapsed, left) through the run's logger every ten seconds, so the UI's log
tab and ``prefect deployment run … --watch`` follow it. Fanning the tasks out to a Dask cluster
is the way to use more machines (one fit at a time per task there: ``workers=1``).
"""

from __future__ import annotations

from typing import Any

from prefect import flow, task
from prefect.cache_policies import NO_CACHE

from tirelake import tracking
from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError
from tirelake.flows.training import _train_params, _window_points, revolutions_for, train_force_method
from tirelake.lake.location import as_lake, resolve_lake
from tirelake.models import METHODS
from tirelake.models.dataset import FORCES
from tirelake.models.fitting import FitPool, FitProgress, default_workers, every


@task(name="train-force-method", cache_policy=NO_CACHE)
def train_task(
    lake: str,
    force: str,
    method: str,
    campaign: str,
    parent_run_id: str,
    workers: int | None = None,
    watched_run: str = "",
    out: str | None = None,
) -> dict[str, Any]:
    """One (force, method), its outputs into ``out`` (default ``<flows.models>/<campaign>``: the flows'
    own folder, not the one DVC versions); its progress logged every 10 s to this task's run and, given
    ``watched_run`` (a flow run id), to that run too: ``prefect deployment run … --watch`` shows
    the logs of the run it started only, not of its subflows (Prefect's FlowRunSubscriber)."""
    from uuid import UUID

    from prefect import get_run_logger
    from prefect.logging.loggers import flow_run_logger

    loggers = [get_run_logger()]
    if watched_run:
        loggers.append(flow_run_logger(flow_run_id=UUID(watched_run)))
    params = load_params()
    train = _train_params(params)
    count = default_workers(train.get("workers", 0) if workers is None else workers)
    out_root = resolve(out) if out else resolve(params["flows"]["models"]) / campaign

    def log(progress: FitProgress) -> None:
        for logger in loggers:
            logger.info("train %s-%s: %s", force, method, progress.line())

    report = every(10.0, log)
    with FitPool(count, report) as pool:
        result = train_force_method(
            as_lake(lake),
            force,
            method,
            campaign=campaign,
            out_root=out_root,
            params=params,
            parent_run_id=parent_run_id,
            pool=pool,
        )
    return {
        "force": force,
        "method": method,
        "test_nrms": result.summary.get("test_nrms"),
        **{f"{p}_nrms_mean": s["nrms_mean"] for p, s in result.summary["protocols"].items()},
        **_registered_row(result.summary["registered"]),
        "train_seconds": result.summary.get("train_seconds"),
        "data_size": result.summary["data_size"],
        "model_version": result.model_version,
        "champion": result.champion,
    }


def _registered_row(registered: dict[str, Any]) -> dict[str, Any]:
    """The registered (whole-range) model's numbers: pooled NRMS, interval coverage, out-of-domain share."""
    row: dict[str, Any] = {"registered_data_size": registered["data_size"]}
    for name, p in registered["protocols"].items():
        row[f"registered_{name}_nrms"] = p["nrms_pooled"]
        if p.get("interval"):
            row[f"registered_{name}_coverage"] = p["interval"]["coverage"]
    row["interval_half_width_n"] = registered["interval"]["half_width_n"]
    return row


@flow(name="train-models", log_prints=True)
def train_models(
    lake: str | None = None,
    campaign: str | None = None,
    forces: list[str] | None = None,
    methods: list[str] | None = None,
) -> list[dict[str, Any]]:
    """Train every (force, method) of params.yaml's `train` section under every protocol, in MLflow,
    from ``lake`` (default ``flows.lake``) into ``<flows.models>/<campaign id>/`` (the flows' own
    area: never the lake and models DVC versions)."""
    from prefect.artifacts import create_progress_artifact, create_table_artifact, update_progress_artifact
    from prefect.runtime import flow_run

    params = load_params()
    train = _train_params(params)
    lake_dir = resolve_lake(lake or params["flows"]["lake"])
    forces = list(forces or train.get("forces") or FORCES)
    methods = list(methods or train.get("methods") or ["nn", "rf", "rnn"])
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise BadInputError(f"unknown method(s) {', '.join(bad)}")
    _, campaign, data_hash = revolutions_for(lake_dir, campaign, _window_points(params))
    tracking.setup(train.get("mlflow_uri"))
    experiment_id = tracking.ensure_experiment(campaign)
    session = f"{campaign}:{data_hash}"
    tags = {
        "campaign": campaign,
        "git_commit": tracking.git_commit(),
        "data_hash": data_hash,
        "prefect_flow_run": str(flow_run.get_id() or ""),
    }
    parent = tracking.new_parent(
        experiment_id, session, tags, f"train-models {flow_run.get_name() or ''}".strip()
    )
    progress = create_progress_artifact(progress=0.0, description="train-models: (force, method) pairs done")
    rows: list[dict[str, Any]] = []
    total = len(forces) * len(methods)
    failed = False
    try:
        for force in forces:
            for method in methods:
                rows.append(train_task(str(lake_dir), force, method, campaign, parent))
                update_progress_artifact(artifact_id=progress, progress=100.0 * len(rows) / total)
    except BaseException:
        failed = True
        raise
    finally:
        tracking.finish(parent, failed=failed)
    create_table_artifact(
        key="train-summary",
        table=[{k: v for k, v in r.items() if k != "champion"} for r in rows],
        description=f"{campaign}: NRMS (%) per protocol, training seconds, data size",
    )
    return rows


__all__ = ["train_models", "train_task"]
