"""The Prefect flow ``build-features``: the featurize step, one mapped task per committed run.

It calls the very function ``tirelake featurize`` (and so the DVC stage) calls,
``tirelake.steps.featurize.featurize_campaign``, handing it a run map that makes each run a task
run (``featurize-run``) of the flow's task runner (threads, or the pipeline's Dask cluster). The
flag counts become the table artifact ``build-features-flags``, the runs ``build-features-runs``.
Task caching is off (``NO_CACHE``): the input key stored with each partition decides what to
skip, not Prefect's cache.
"""

from __future__ import annotations

import os
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_table_artifact
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import ThreadPoolTaskRunner

from tirelake.errors import BadInputError
from tirelake.flows.mapping import task_map
from tirelake.rig.campaign import named_campaign
from tirelake.steps.featurize import (
    ACTION_FAILED,
    FeaturizeContext,
    RunJob,
    RunResult,
    featurize_campaign,
    featurize_job,
    lake_campaigns,
    resolve_defaults,
)

FLAGS_KEY = "build-features-flags"
RUNS_KEY = "build-features-runs"


@task(name="featurize-run", cache_policy=NO_CACHE, task_run_name="featurize-{job.run}", retries=0)
def featurize_run_task(job: RunJob, ctx: FeaturizeContext) -> RunResult:
    """One run's revolutions into the lake (a run that cannot be featurized ends 'failed', with a reason)."""
    return featurize_job(job, ctx)


@flow(
    name="build-features",
    description="Contact-patch features of a campaign: revolutions, B/C/D, 0.5° windows, labels and flags.",
    task_runner=ThreadPoolTaskRunner(max_workers=os.cpu_count() or 1),
    log_prints=False,
)
def build_features(lake: str | None = None, campaign: str | None = None) -> dict[str, Any]:
    """Featurize ``campaign`` (an id or a campaign folder; default: every campaign in the lake) of
    ``lake`` (default: params.yaml ``flows.lake``)."""
    logger = get_run_logger()
    lake_dir, params = resolve_defaults(lake, flows=True)
    campaigns = [named_campaign(campaign)] if campaign else lake_campaigns(lake_dir)
    if not campaigns:
        raise BadInputError(f"the lake {lake_dir} holds no campaign: run the ingest first")
    summaries = []
    for name in campaigns:

        def planned(jobs: list[RunJob], name: str = name) -> None:
            logger.info("campaign %s: %d committed runs in %s", name, len(jobs), lake_dir)

        summary = featurize_campaign(
            lake_dir, name, params, on_start=planned, run_map=task_map(featurize_run_task)
        )
        logger.info(summary.headline())
        for line in summary.installation_lines():
            logger.info(line)
        for r in summary.results:
            if r.action == ACTION_FAILED:
                logger.warning("%s/%s: %s", r.day, r.run, r.reason)
        create_table_artifact(key=FLAGS_KEY, table=summary.flag_rows(), description=summary.headline())
        create_table_artifact(
            key=RUNS_KEY, table=[r.row() for r in summary.results], description=f"campaign {name}: per run"
        )
        summaries.append(summary)
    if any(s.exit_code for s in summaries):
        raise RuntimeError("some runs failed with an internal error (see the build-features-runs artifact)")
    return {"campaigns": [s.to_dict() for s in summaries]}


if __name__ == "__main__":
    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    build_features()


__all__ = ["FLAGS_KEY", "RUNS_KEY", "build_features", "featurize_run_task"]
