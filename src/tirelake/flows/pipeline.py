"""The Prefect flow ``tire-force-pipeline``: a campaign folder in, force estimators and the NRMS table out.

What a lab engineer starts with ``prefect deployment run 'tire-force-pipeline/local' -p campaign=<folder>
--watch``. The stages are the product's own steps, one subflow run or task run each in the UI:

1. ``ingest-campaign`` (subflow) — the ingest flow of flows/ingest.py as it is: the campaign
   folder into the lake, one mapped task per run;
2. ``build-features`` (subflow) — the featurize flow of flows/featurize.py as it is: one mapped
   task per committed run;
3. ``train-models`` (subflow) — the training flow of flows/train.py as it is, fanned out to the
   cluster when there is one: every (force, method) as a task ``train-force-method``, under one
   MLflow parent run per pipeline run;
4. ``build-report`` (task of this flow run) — the report task of flows/report.py, restricted to
   the (force, method) pairs this run trained.

The pipeline writes no stage of its own: each subflow is the flow a person can also run alone
(its deployment), so the two cannot disagree.

The pipeline's own flow run carries the artifacts a person looks at: ``pipeline-progress`` (a
progress artifact, advanced stage by stage and run by run), ``ingest-summary`` (one row per run:
what the ingest did and why) and ``nrms-table`` (the report's markdown), and, when the MLflow UI
runs beside it (``tirelake serve``), ``mlflow-nrms-view``, a link to the campaign's runs with the
NRMS columns shown.

Task runners: the ``task_runner`` parameter
-------------------------------------------
A flow's task runner is fixed before its run starts, so a per-run choice cannot change the
pipeline's own. The pipeline therefore hands the runner to its subflows:
``stage.with_options(task_runner=DaskTaskRunner(address=...))(...)``, where ``stage`` is
``ingest-campaign``, ``build-features`` or ``train-models``.

* not given (or ``default``): ingest and featurize map their per-run tasks onto threads (their
  flows' ``ThreadPoolTaskRunner``), and training runs the (force, method) fits one after another
  in the flow's process — never as threads of one process, because the estimators set
  process-wide torch / BLAS / OpenMP thread counts;
* ``dask``: the pipeline starts a ``distributed.LocalCluster`` on 127.0.0.1 (one single-threaded
  worker process per core) for the length of its run, and every stage connects to it; the per-run
  tasks and the (force, method) fits run in the worker processes, one at a time per worker;
* a scheduler address (``tcp://host:8786`` or ``host:8786``): the same on a cluster someone
  started (``dask scheduler`` + ``dask worker tcp://host:8786 --nthreads 1``). The workers need the
  project (``TIRELAKE_ROOT`` with its params.yaml), the lake at the same path, and the MLflow
  store (``MLFLOW_TRACKING_URI``); the Prefect API URL travels with each task.

One cluster serves all the stages of a run: a ``DaskTaskRunner`` given an ``address`` only
connects (and does not tear the cluster down), where one without would start a cluster per subflow.

A wrong parameter (a folder that does not exist, an unknown force or method, a runner that is not
one of the above, a scheduler that does not answer) fails the run before any work, with one
sentence saying what is wrong, logged and as the run's state message.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger

from tirelake import tracking
from tirelake.config import load_params, project_root, resolve
from tirelake.errors import BadInputError
from tirelake.flows.featurize import build_features
from tirelake.flows.ingest import SUMMARY_KEY as INGEST_SUMMARY_KEY
from tirelake.flows.ingest import ingest_campaign_flow
from tirelake.flows.progress import Progress
from tirelake.flows.report import NRMS_KEY, report_task
from tirelake.flows.train import SUMMARY_KEY as TRAIN_SUMMARY_KEY
from tirelake.flows.train import train_models
from tirelake.ingest.discover import open_campaign
from tirelake.lake.location import Lake, check_reachable, resolve_lake
from tirelake.models import METHODS
from tirelake.models.dataset import FORCES
from tirelake.steps.train_params import TrainParams

PIPELINE = "tire-force-pipeline"
PROGRESS_KEY = "pipeline-progress"
MLFLOW_LINK_KEY = "mlflow-nrms-view"
NRMS_VIEW = tracking.NRMS_VIEW  # the MLflow experiment-page view: .../runs?viewStateShareKey=nrms
nrms_view_url = tracking.nrms_view_url
MLFLOW_UI_ENV = "TIRELAKE_MLFLOW_UI_URL"  # set by `tirelake serve` for the serving process

RUNNER_DEFAULT = "default"
RUNNER_DASK = "dask"

# Stage spans of the progress artifact, in percent.
SPAN_INGEST = (0.0, 20.0)
SPAN_FEATURES = (20.0, 40.0)
SPAN_TRAIN = (40.0, 95.0)

_ADDRESS = re.compile(r"^(?:(?:tcp|tls|ucx|ws|wss)://)?\[?[A-Za-z0-9_.:-]+\]?:\d{1,5}$")


# ------------------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class RunnerChoice:
    """What the ``task_runner`` parameter asked for."""

    kind: str  # "default" | "local" (a LocalCluster the pipeline starts) | "address"
    address: str | None = None
    workers: int = 0

    @property
    def label(self) -> str:
        return {"default": RUNNER_DEFAULT, "local": RUNNER_DASK}.get(self.kind, self.address or "")


@dataclass(frozen=True)
class PipelineInputs:
    """The pipeline's parameters, checked and resolved (absolute paths, known names)."""

    campaign_dir: Path
    campaign_id: str
    lake: Lake  # a folder or an s3:// lake
    forces: list[str]
    methods: list[str]
    runner: RunnerChoice
    report_out: Path
    models: Path  # the training outputs: <flows.models>/<campaign id>/<force>-<method>/


def parse_task_runner(value: str | None) -> RunnerChoice:
    """``None``/``default`` → the flows' own runners; ``dask`` → a local cluster; else a scheduler address."""
    text = (value or "").strip()
    if text.lower() in ("", RUNNER_DEFAULT):
        return RunnerChoice("default")
    if text.lower() == RUNNER_DASK:
        return RunnerChoice("local", workers=os.cpu_count() or 1)
    if _ADDRESS.match(text):
        return RunnerChoice("address", text if "://" in text else f"tcp://{text}")
    raise BadInputError(
        f"task_runner {value!r} is neither 'dask' (a local Dask cluster) nor the address of a Dask "
        "scheduler (tcp://host:8786); leave it out to run on this process's threads"
    )


def _names(
    value: Sequence[str] | str | None, default: Sequence[str], known: Sequence[str], what: str
) -> list[str]:
    if value is None or (not isinstance(value, str) and len(value) == 0) or value == "":
        names = [str(v) for v in default]
    elif isinstance(value, str):  # `-p methods=nn,physics` arrives as one string
        names = [part.strip() for part in value.split(",") if part.strip()]
    else:
        names = [str(v).strip() for v in value]
    bad = [n for n in names if n not in known]
    if bad:
        plural = "s" if len(bad) > 1 else ""
        raise BadInputError(
            f"unknown {what}{plural} {', '.join(repr(b) for b in bad)}: choose from {', '.join(known)}"
        )
    if not names:
        raise BadInputError(f"no {what} to train: pass at least one of {', '.join(known)}")
    return list(dict.fromkeys(names))


def _local_path(value: str, what: str) -> Path:
    if value.startswith("file://"):
        return Path(value.removeprefix("file://"))
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]*://", value):
        raise BadInputError(
            f"the {what} {value!r} is a URL: tirelake reads and writes the {what} on a file system "
            "(object storage is not supported yet); use a shared folder mounted at the same path on "
            "every machine (NFS) and pass that path (docs/serve.md)"
        )
    return resolve(value)


def check_inputs(
    campaign: str | None = None,
    lake: str | None = None,
    forces: Sequence[str] | str | None = None,
    methods: Sequence[str] | str | None = None,
    task_runner: str | None = None,
    report_out: str | None = None,
    params: dict[str, Any] | None = None,
) -> PipelineInputs:
    """Every parameter checked before any work; a ``BadInputError`` says which one is wrong and why."""
    params = params if params is not None else load_params()
    ingest = params.get("ingest", {})
    train = TrainParams.from_params(params)
    campaign_dir = _local_path(str(campaign or ingest["campaign"]), "campaign")
    spec, _ = open_campaign(campaign_dir)  # the ingest's own messages: missing folder, no campaign.yaml…
    area = params["flows"]  # the flows' own lake, models and reports: never what DVC versions
    lake_dir = resolve_lake(str(lake or area["lake"]))
    if isinstance(lake_dir, Path):
        if lake_dir.exists() and not lake_dir.is_dir():
            raise BadInputError(f"the lake {lake_dir} is a file, not a folder: pass -p lake=<folder>")
        lake_dir = lake_dir.resolve()
    else:
        check_reachable(lake_dir)  # the bucket answers to these credentials, before any work
    force_names = _names(forces, train.forces or FORCES, FORCES, "force")
    method_names = _names(methods, train.methods, list(METHODS), "method")
    runner = parse_task_runner(task_runner)
    out = (
        _local_path(report_out, "report folder")
        if report_out
        else resolve(area["reports"]) / spec.campaign_id
    )
    models = resolve(area["models"]) / spec.campaign_id
    return PipelineInputs(
        campaign_dir.resolve(), spec.campaign_id, lake_dir, force_names, method_names, runner, out, models
    )


# ------------------------------------------------------------------------------------- Dask


@contextlib.contextmanager
def dask_scheduler(choice: RunnerChoice) -> Iterator[str | None]:
    """The scheduler address the stages connect to for one pipeline run (None: no Dask)."""
    if choice.kind == "default":
        yield None
        return
    if choice.kind == "address":
        yield choice.address
        return
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=max(1, choice.workers),
        threads_per_worker=1,  # one fit per process: the estimators set process-wide thread counts
        processes=True,
        host="127.0.0.1",
        scheduler_port=0,
        dashboard_address=None,
    ) as cluster:
        yield cluster.scheduler_address


def check_scheduler(address: str, timeout_s: float = 10.0) -> dict[str, int]:
    """Connect once to the scheduler: its workers' thread counts, or a BadInputError if it does not answer."""
    from distributed import Client

    try:
        with Client(address, timeout=f"{timeout_s}s", set_as_default=False) as client:
            info = client.scheduler_info(n_workers=-1)
    except (OSError, TimeoutError) as exc:
        raise BadInputError(
            f"the Dask scheduler at {address} does not answer ({type(exc).__name__}: {exc}); start it "
            "(`dask scheduler`, then `dask worker <address> --nthreads 1`) or pass task_runner=dask "
            "for a local cluster"
        ) from None
    return {worker: int(meta.get("nthreads", 1)) for worker, meta in info.get("workers", {}).items()}


def publish_nrms_view(experiment_id: str) -> None:
    """The experiment's 'nrms' view and kind (``tracking.describe_experiment``; kept for callers)."""
    from mlflow.tracking import MlflowClient

    tracking.describe_experiment(MlflowClient(), experiment_id)


# ------------------------------------------------------------------------------------- the pipeline


@flow(
    name=PIPELINE,
    description=(
        "A campaign folder to force estimators: ingest → features → training (MLflow) → NRMS report. "
        "task_runner: leave out, 'dask' (local cluster) or a Dask scheduler address."
    ),
    log_prints=False,
)
def tire_force_pipeline(
    campaign: str | None = None,
    lake: str | None = None,
    forces: list[str] | str | None = None,
    methods: list[str] | str | None = None,
    task_runner: str | None = None,
    report_out: str | None = None,
) -> dict[str, Any]:
    """Ingest ``campaign`` (a folder; default params.yaml ``ingest.campaign``) into ``lake`` (default
    ``flows.lake``: the flows' own lake, not the one DVC versions), featurize it, train ``forces`` ×
    ``methods`` (default ``train.forces`` / ``train.methods``) into MLflow and
    ``<flows.models>/<campaign id>/``, and write the NRMS report into ``report_out`` (default
    ``<flows.reports>/<campaign id>``). ``task_runner``: see the module's docstring."""
    from prefect.artifacts import create_link_artifact, create_progress_artifact, create_table_artifact
    from prefect.runtime import flow_run
    from prefect.states import Failed

    logger = get_run_logger()
    try:
        inputs = check_inputs(campaign, lake, forces, methods, task_runner, report_out)
    except BadInputError as exc:
        logger.error("%s: %s", PIPELINE, exc)
        return Failed(message=str(exc))  # type: ignore[return-value]
    logger.info(
        "campaign %s (%s) into the lake %s; forces %s, methods %s; task runner %s; project %s",
        inputs.campaign_id, inputs.campaign_dir, inputs.lake, ", ".join(inputs.forces),
        ", ".join(inputs.methods), inputs.runner.label, project_root(),
    )  # fmt: skip
    progress_id = str(
        create_progress_artifact(
            progress=0.0, key=PROGRESS_KEY, description=f"{PIPELINE}: {inputs.campaign_id}"
        )
    )
    overall = Progress(progress_id)
    try:
        with dask_scheduler(inputs.runner) as address:
            runner = None
            if address:
                from prefect_dask import DaskTaskRunner

                threads = check_scheduler(address)
                logger.info(
                    "Dask scheduler %s: %d workers %s", address, len(threads), sorted(threads.values())
                )
                if any(n > 1 for n in threads.values()):
                    logger.warning(
                        "some Dask workers run several threads: two fits in one process fight over the "
                        "process-wide thread counts; start workers with --nthreads 1"
                    )
                runner = DaskTaskRunner(address=address)

            def staged(stage: Any) -> Any:
                return stage.with_options(task_runner=runner) if runner is not None else stage

            ingest = staged(ingest_campaign_flow)(
                str(inputs.campaign_dir), str(inputs.lake), progress_id=progress_id, progress_span=SPAN_INGEST
            )
            create_table_artifact(  # on the pipeline's own run too: the page a person opens
                key=INGEST_SUMMARY_KEY, table=ingest["runs"], description=ingest["headline"]
            )
            overall.at(SPAN_INGEST[1] / 100)
            features = staged(build_features)(lake=str(inputs.lake), campaign=inputs.campaign_id)
            overall.at(SPAN_FEATURES[1] / 100)
            training = staged(train_models)(
                str(inputs.lake),
                inputs.campaign_id,
                inputs.forces,
                inputs.methods,
                models=str(inputs.models),
                fan_out=runner is not None,
                pipeline_run=str(flow_run.get_id() or ""),
                progress_id=progress_id,
                progress_span=SPAN_TRAIN,
            )
        overall.at(SPAN_TRAIN[1] / 100)
        report = report_task(
            models=str(inputs.models),
            out=str(inputs.report_out),
            lake=str(inputs.lake),
            forces=inputs.forces,
            methods=inputs.methods,
        )
    except BadInputError as exc:
        logger.error("%s: %s", PIPELINE, exc)
        return Failed(message=str(exc))  # type: ignore[return-value]
    overall.at(1.0)
    ui = os.environ.get(MLFLOW_UI_ENV)
    if ui:
        link = nrms_view_url(ui, training["experiment_id"])
        create_link_artifact(
            key=MLFLOW_LINK_KEY,
            link=link,
            link_text=f"MLflow: tirelake/{inputs.campaign_id}, runs by test NRMS",
            description="The campaign's experiment in the MLflow UI, the NRMS columns shown",
        )
        logger.info("MLflow: %s", link)
    logger.info("NRMS table: %s", report["table"])
    return {
        "campaign": inputs.campaign_id,
        "campaign_dir": str(inputs.campaign_dir),
        "lake": str(inputs.lake),
        "task_runner": inputs.runner.label,
        "ingest": {k: ingest[k] for k in ("counts", "headline")},
        "features": [
            {k: c[k] for k in ("campaign", "actions", "revolutions", "usable")} for c in features["campaigns"]
        ],
        "training": training,
        "models": str(inputs.models),
        "report": {k: report[k] for k in ("table", "metrics")},
        "nrms_key": NRMS_KEY,
    }


if __name__ == "__main__":
    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    tire_force_pipeline()


__all__ = [
    "INGEST_SUMMARY_KEY",
    "MLFLOW_LINK_KEY",
    "MLFLOW_UI_ENV",
    "NRMS_VIEW",
    "PIPELINE",
    "PROGRESS_KEY",
    "TRAIN_SUMMARY_KEY",
    "PipelineInputs",
    "RunnerChoice",
    "check_inputs",
    "check_scheduler",
    "dask_scheduler",
    "nrms_view_url",
    "parse_task_runner",
    "publish_nrms_view",
    "tire_force_pipeline",
]
