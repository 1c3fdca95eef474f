"""The Prefect flow ``train-models``: the training step (``tirelake.steps.train``) as one task per
(force, method), under one parent MLflow run per flow run, the summary as a table artifact.

Alone (the ``train-models/local`` deployment) and as the pipeline's training subflow it is the
same flow. The (force, method) tasks run one after another in the flow's process, each with its
fits side by side in a ``FitPool`` (params.yaml ``train.workers``; 0 = one per core), and each logs
its progress (fit i of n, elapsed, left) through the run's logger every ten seconds, so the UI's
log tab and ``prefect deployment run … --watch`` follow it. With ``fan_out`` each task is
submitted to the flow's task runner instead (the pipeline gives it a Dask cluster: more
machines, one fit at a time per task there: ``workers=1``), and the champion alias of each force
is set once more at the end, in this process, over everything registered (fits that finish
concurrently on a cluster could otherwise race for it).
"""

from __future__ import annotations

from typing import Any

from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed

from tirelake import tracking
from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError
from tirelake.features.params import window_points
from tirelake.flows.progress import Progress
from tirelake.lake.location import as_lake, resolve_lake
from tirelake.models import METHODS
from tirelake.models.dataset import FORCES
from tirelake.models.fitting import FitPool, FitProgress, default_workers, every
from tirelake.steps.train import revolutions_for, train_force_method
from tirelake.steps.train_params import TrainParams

SUMMARY_KEY = "train-summary"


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

    from prefect.logging.loggers import flow_run_logger

    loggers = [get_run_logger()]
    if watched_run:
        loggers.append(flow_run_logger(flow_run_id=UUID(watched_run)))
    params = load_params()
    count = default_workers(TrainParams.from_params(params).workers if workers is None else workers)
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


@flow(
    name="train-models",
    description="Every (force, method) under every protocol, one MLflow parent run, the models registered.",
    log_prints=True,
)
def train_models(
    lake: str | None = None,
    campaign: str | None = None,
    forces: list[str] | None = None,
    methods: list[str] | None = None,
    models: str | None = None,
    fan_out: bool = False,
    pipeline_run: str = "",
    progress_id: str | None = None,
    progress_span: tuple[float, float] = (0.0, 100.0),
) -> dict[str, Any]:
    """Train ``forces`` × ``methods`` (default params.yaml ``train.forces`` / ``train.methods``) under
    every protocol, in MLflow, from ``lake`` (default ``flows.lake``) into ``models`` (default
    ``<flows.models>/<campaign id>/``: the flows' own area, never what DVC versions). ``fan_out``:
    each (force, method) a task of the flow's task runner (see the module). ``pipeline_run``,
    ``progress_id``, ``progress_span``: the calling pipeline's run, whose log and progress
    artifact follow the training."""
    from prefect.artifacts import create_table_artifact
    from prefect.runtime import flow_run

    logger = get_run_logger()
    params = load_params()
    train = TrainParams.from_params(params)
    lake_dir = as_lake(lake) if lake else resolve_lake(params["flows"]["lake"])
    forces = list(forces or train.forces or FORCES)
    methods = list(methods or train.methods)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise BadInputError(f"unknown method(s) {', '.join(bad)}")
    _, campaign, data_hash = revolutions_for(lake_dir, campaign, window_points(params))
    out = models or str(resolve(params["flows"]["models"]) / campaign)
    progress = Progress.of(progress_id, progress_span, "train-models: (force, method) pairs done")
    tracking.setup(train.mlflow_uri)
    experiment_id = tracking.ensure_experiment(campaign)  # once, here, before any fan-out (view included)
    session = f"{campaign}:{data_hash}"
    this_run = str(flow_run.get_id() or "")
    tags = {
        "campaign": campaign,
        "git_commit": tracking.git_commit(),
        "data_hash": data_hash,
        "prefect_flow_run": pipeline_run or this_run,
        "task_runner": "dask" if fan_out else "in-process",
    }
    caller = "tire-force-pipeline" if pipeline_run else "train-models"
    parent = tracking.new_parent(
        experiment_id, session, tags, f"{caller} {flow_run.get_name() or ''}".strip()
    )
    watched = pipeline_run or this_run
    pairs = [(f, m) for f in forces for m in methods]
    done: dict[tuple[str, str], dict[str, Any]] = {}
    failed = False
    try:
        if fan_out:
            futures = [
                train_task.with_options(task_run_name=f"train-{force}-{method}").submit(
                    str(lake_dir), force, method, campaign, parent, workers=1, watched_run=watched, out=out
                )
                for force, method in pairs
            ]
            pair_of = {future.task_run_id: pair for future, pair in zip(futures, pairs, strict=True)}
            errors: list[BaseException] = []
            for finished, future in enumerate(as_completed(futures), start=1):
                try:
                    done[pair_of[future.task_run_id]] = future.result()
                except Exception as exc:  # wait for the others, then fail
                    errors.append(exc)
                    logger.error("%s-%s failed: %s", *pair_of[future.task_run_id], exc)
                progress.at(finished / len(pairs))
            if errors:
                raise errors[0]
        else:
            for force, method in pairs:
                done[(force, method)] = train_task.with_options(task_run_name=f"train-{force}-{method}")(
                    str(lake_dir), force, method, campaign, parent, watched_run=watched, out=out
                )
                progress.at(len(done) / len(pairs))
    except BaseException:
        failed = True
        raise
    finally:
        tracking.finish(parent, failed=failed)
    protocol = train.champion
    champions = {force: tracking.set_champion(force, session, protocol) for force in forces}
    rows = [done[p] for p in pairs]
    create_table_artifact(
        key=SUMMARY_KEY,
        table=[{k: v for k, v in r.items() if k != "champion"} for r in rows],
        description=f"{campaign}: NRMS (%) per protocol, training seconds, data size",
    )
    for force, champion in champions.items():
        if champion:
            logger.info(
                "%s champion (%s protocol): %s, NRMS %.2f %%", force, protocol, champion[1], champion[2]
            )
    return {
        "campaign": campaign,
        "experiment_id": experiment_id,
        "parent_run_id": parent,
        "session": session,
        "models": out,
        "rows": rows,
        "champions": {f: list(c) if c else None for f, c in champions.items()},
    }


__all__ = ["SUMMARY_KEY", "train_models", "train_task"]
