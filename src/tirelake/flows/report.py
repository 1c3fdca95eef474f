"""The Prefect flow ``report``: the report step with the NRMS table as the markdown artifact ``nrms-table``.

It calls the report step ``tirelake report`` (and so the DVC stage ``report``) calls,
``tirelake.steps.report``, with the flows' own defaults (``ReportParams.from_params(flows=True)``).
Prefect adds the NRMS table as a markdown artifact of the flow run (and of the pipeline's run,
when ``tire-force-pipeline`` calls :func:`report_task`). ``forces`` / ``methods`` restrict the
report to the training outputs a run made (``steps.report.report_pairs``).
"""

from __future__ import annotations

from typing import Any

from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE

from tirelake.steps.report import ReportParams, campaign_models, report_pairs

NRMS_KEY = "nrms-table"


@task(name="build-report", cache_policy=NO_CACHE)
def report_task(
    models: str | None = None,
    out: str | None = None,
    lake: str | None = None,
    forces: list[str] | None = None,
    methods: list[str] | None = None,
) -> dict[str, Any]:
    """Write the report (nrms_table.md, metrics.json, figures/, plots/) and publish the NRMS table."""
    from pathlib import Path

    from prefect.artifacts import create_markdown_artifact

    from tirelake.config import resolve

    logger = get_run_logger()
    settings = ReportParams.from_params(flows=True).choose(models=Path(models) if models else None, lake=lake)
    report = report_pairs(settings, forces, methods, out=resolve(out) if out else None)
    create_markdown_artifact(
        key=NRMS_KEY,
        markdown=report.markdown,
        description=f"NRMS table (the paper's Table 2 and our protocols), also in {report.table_path}",
    )
    logger.info(
        "report: %s, %s, %d figures, %d plot data files",
        report.table_path,
        report.metrics_path,
        len(report.figures),
        len(report.plots),
    )
    return {
        "markdown": report.markdown,
        "table": str(report.table_path),
        "metrics": str(report.metrics_path),
        "figures": [str(p) for p in report.figures],
        "plots": [str(p) for p in report.plots],
    }


@flow(
    name="report",
    description="The NRMS table (the paper's Table 2), metrics for DVC and figures, from training outputs.",
    log_prints=False,
)
def report_flow(
    models: str | None = None,
    out: str | None = None,
    lake: str | None = None,
    forces: list[str] | None = None,
    methods: list[str] | None = None,
    campaign: str | None = None,
) -> dict[str, Any]:
    """Report the training outputs in ``models`` (default ``<flows.models>/<campaign>``, the
    campaign's outputs of the train-models flow and the pipeline; ``campaign`` may be left out when
    they hold one) into ``out`` (default ``<flows.reports>/<campaign id>``); ``forces`` /
    ``methods`` restrict it to those (force, method) pairs."""
    return report_task(models or str(campaign_models(campaign)), out, lake, forces, methods)


if __name__ == "__main__":
    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    report_flow()


__all__ = ["NRMS_KEY", "report_flow", "report_task"]
