"""The Prefect flow ``ingest-campaign``: the ingest step, with the per-run work as a mapped task.

It calls the very function ``tirelake ingest`` (and so the DVC stage) calls,
``tirelake.steps.ingest.ingest_campaign``, handing it a run map that makes each run a task run
(``ingest-run``) of this flow's task runner: threads by default, a Dask cluster when the pipeline
gives the flow one (``with_options(task_runner=…)``). Prefect adds what it is good at: a task run
per run in the UI, a progress artifact, and the summary as the table artifact ``ingest-summary``.

Task caching is off (``NO_CACHE``): Prefect's INPUTS cache keys on the *path*, not the file's
content, so it would skip a re-exported run. The lake's own content hashes decide what to skip.
"""

from __future__ import annotations

import os
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_table_artifact
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import ThreadPoolTaskRunner

from tirelake.config import load_params, project_root, resolve
from tirelake.flows.mapping import task_map
from tirelake.flows.progress import Progress
from tirelake.ingest import IngestParams, RunOutcome
from tirelake.ingest.discover import RunJob
from tirelake.ingest.run import IngestContext
from tirelake.lake.location import resolve_lake
from tirelake.steps.ingest import IngestSession, ingest_campaign, ingest_job

SUMMARY_KEY = "ingest-summary"


@task(name="ingest-run", cache_policy=NO_CACHE, task_run_name="ingest-{job.run_id}", retries=0)
def ingest_run_task(job: RunJob, ctx: IngestContext) -> RunOutcome:
    """One run into the lake, in whichever process the runner picks (a bad run ends quarantined,
    an internal error 'failed': never a failed task)."""
    return ingest_job(job, ctx)


@flow(
    name="ingest-campaign",
    description="Validate a campaign folder, align its clocks and write it into the Parquet lake.",
    task_runner=ThreadPoolTaskRunner(max_workers=os.cpu_count() or 1),
    log_prints=False,
)
def ingest_campaign_flow(
    campaign: str | None = None,
    lake: str | None = None,
    progress_id: str | None = None,
    progress_span: tuple[float, float] = (0.0, 100.0),
) -> dict[str, Any]:
    """Ingest ``campaign`` (a folder; default params.yaml ``ingest.campaign``) into ``lake`` (default
    ``flows.lake``, the flows' own lake: never the one DVC versions unless named). A caller's
    progress artifact (``progress_id``, the pipeline's) is advanced over ``progress_span`` instead
    of one of the flow's own."""
    logger = get_run_logger()
    root = project_root()
    params = load_params(root)
    section = params["ingest"]
    campaign_dir = resolve(campaign or section["campaign"], root)
    lake_dir = resolve_lake(lake or params["flows"]["lake"], root)
    progress = Progress.of(progress_id, progress_span, "ingest of the campaign")

    def started(session: IngestSession) -> None:
        logger.info(
            "campaign %s: %d runs from %s into %s",
            session.ctx.spec.campaign_id,
            len(session.jobs),
            campaign_dir,
            lake_dir,
        )

    summary = ingest_campaign(
        campaign_dir,
        lake_dir,
        IngestParams.from_mapping(section),
        on_start=started,
        on_outcome=lambda _outcome, done, total: progress.at(done / max(total, 1)),
        run_map=task_map(ingest_run_task),  # the session, with its lock, stays here
    )
    logger.info(summary.headline())
    for problem in summary.problems():
        logger.warning("%s/%s %s: %s", problem.day, problem.run, problem.action, problem.reason)
    create_table_artifact(key=SUMMARY_KEY, table=summary.rows(), description=summary.headline())
    if summary.exit_code:
        raise RuntimeError(f"{summary.headline()}: some runs failed with an internal error (see the summary)")
    return {**summary.to_dict(), "headline": summary.headline()}


if __name__ == "__main__":
    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    ingest_campaign_flow()
