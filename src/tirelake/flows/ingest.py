"""The Prefect flow ``ingest-campaign``: the ingest step, with the per-run work as a mapped task.

It composes the very functions ``tirelake ingest`` calls (``open_session`` → ``IngestSession.run``
per run → ``IngestSession.finish``), so the flow and the CLI (and the DVC stage behind it) cannot
disagree. Prefect adds what it is good at: a task run per run in the UI, a progress artifact, and
the summary as the table artifact ``ingest-summary``.

Task caching is off (``NO_CACHE``): Prefect's INPUTS cache keys on the *path*, not the file's
content, so it would skip a re-exported run. The lake's own content hashes decide what to skip.
"""

from __future__ import annotations

import os
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_progress_artifact, create_table_artifact, update_progress_artifact
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner
from prefect.utilities.annotations import quote, unmapped

from tirelake.config import load_params, project_root, resolve
from tirelake.ingest import IngestParams, IngestSession, RunOutcome, open_session
from tirelake.ingest.discover import RunJob
from tirelake.lake.location import resolve_lake

SUMMARY_KEY = "ingest-summary"


@task(name="ingest-run", cache_policy=NO_CACHE, task_run_name="ingest-{job.run_id}", retries=0)
def ingest_run_task(job: RunJob, session: IngestSession) -> RunOutcome:
    """One run into the lake (a bad run ends quarantined, never as a failed task)."""
    return session.run(job)


@flow(
    name="ingest-campaign",
    description="Validate a campaign folder, align its clocks and write it into the Parquet lake.",
    task_runner=ThreadPoolTaskRunner(max_workers=os.cpu_count() or 1),
    log_prints=False,
)
def ingest_campaign_flow(campaign: str | None = None, lake: str | None = None) -> dict[str, Any]:
    """Ingest ``campaign`` (a folder; default params.yaml ``ingest.campaign``) into ``lake`` (default
    ``flows.lake``, the flows' own lake: never the one DVC versions unless named)."""
    logger = get_run_logger()
    root = project_root()
    params = load_params(root)
    section = params["ingest"]
    campaign_dir = resolve(campaign or section["campaign"], root)
    lake_dir = resolve_lake(lake or params["flows"]["lake"], root)
    session = open_session(campaign_dir, lake_dir, IngestParams.from_mapping(section))
    outcomes: list[RunOutcome] = []
    try:
        jobs = session.jobs
        logger.info(
            "campaign %s: %d runs from %s into %s",
            session.ctx.spec.campaign_id,
            len(jobs),
            campaign_dir,
            lake_dir,
        )
        progress = create_progress_artifact(
            progress=0.0, description=f"ingest of {session.ctx.spec.campaign_id}"
        )
        futures = ingest_run_task.map(jobs, session=unmapped(quote(session)))
        for future in as_completed(futures):
            outcomes.append(future.result())
            if progress is not None:
                update_progress_artifact(
                    artifact_id=progress, progress=100.0 * len(outcomes) / max(len(jobs), 1)
                )
    finally:
        summary = session.finish(outcomes)
    logger.info(summary.headline())
    for problem in summary.problems():
        logger.warning("%s/%s %s: %s", problem.day, problem.run, problem.action, problem.reason)
    create_table_artifact(key=SUMMARY_KEY, table=summary.rows(), description=summary.headline())
    if summary.exit_code:
        raise RuntimeError(f"{summary.headline()}: some runs failed with an internal error (see the summary)")
    return summary.to_dict()


if __name__ == "__main__":
    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    ingest_campaign_flow()
