"""The Prefect flow ``report``: the report step with the NRMS table as the markdown artifact ``nrms-table``.

It calls the very function ``tirelake report`` (and so the DVC stage ``report``) calls,
``tirelake.report.step.build_report``, with the same defaults from params.yaml. Prefect adds the
NRMS table as a markdown artifact of the flow run (and of the pipeline's run, when
``tire-force-pipeline`` calls :func:`report_task`).

``forces`` / ``methods`` restrict the report to the training outputs a run made: the models folder
may also hold (force, method) outputs of an earlier, wider training, which a report of this run
must not mix in. The selection is a temporary folder of links to the chosen ``<force>-<method>/``
folders, so ``build_report`` reads exactly those.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE

from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError
from tirelake.lake.location import resolve_lake

NRMS_KEY = "nrms-table"


def report_defaults(params: dict[str, Any] | None = None) -> dict[str, Any]:
    """What ``build_report`` is called with when nothing is passed: the flows' own area of
    params.yaml (``flows``: never the models and reports DVC versions) and the report's knobs.
    ``out`` is the folder of the campaigns' reports: each is written to ``<out>/<campaign id>/``."""
    from tirelake.features.params import FeatureParams

    params = params if params is not None else load_params()
    train = params["train"]
    report = params["report"]
    area = params["flows"]
    feat = {k: v for k, v in (params.get("featurize", {}) or {}).items() if k != "lake"}
    return {
        "models": resolve(area["models"]),
        "out": resolve(area["reports"]),
        "lake": resolve_lake(area["lake"]),
        "champion_protocol": train.get("champion_protocol", "grouped"),
        "n_points": FeatureParams.from_mapping(feat).n_points,
        "figure_method": report.get("figure_method", "nn"),
    }


def select_models(models: Path, pairs: Sequence[tuple[str, str]], into: Path) -> Path:
    """A folder of links to the ``<force>-<method>/`` outputs of ``pairs`` (each must exist)."""
    into.mkdir(parents=True, exist_ok=True)
    missing = [f"{f}-{m}" for f, m in pairs if not (models / f"{f}-{m}" / "metrics.json").is_file()]
    if missing:
        raise BadInputError(
            f"{models}: no training output for {', '.join(missing)}; train it first "
            "(`tirelake train` or the train-models flow)"
        )
    for force, method in pairs:
        (into / f"{force}-{method}").symlink_to((models / f"{force}-{method}").resolve())
    return into


def wanted_pairs(
    models: Path, forces: Sequence[str] | None, methods: Sequence[str] | None
) -> list[tuple[str, str]]:
    """The (force, method) pairs a restricted report covers.

    Both given: every combination (each must have been trained). One given: the trained pairs
    of those forces (or methods).
    """
    if forces and methods:
        return [(f, m) for f in forces for m in methods]
    from tirelake.report.table import load_rows

    pairs = [
        (r.force, r.method)
        for r in load_rows(models)
        if (not forces or r.force in forces) and (not methods or r.method in methods)
    ]
    if not pairs:
        raise BadInputError(
            f"{models}: no training output for forces {list(forces or [])} / methods {list(methods or [])}"
        )
    return pairs


def campaign_models(campaign: str | None, params: dict[str, Any] | None = None) -> Path:
    """The flows' training outputs of ``campaign`` (an id or a campaign folder), or of the only
    campaign they hold: ``<flows.models>/<campaign id>/``."""
    from tirelake.rig.campaign import named_campaign

    params = params if params is not None else load_params()
    root = resolve(params["flows"]["models"])
    if campaign:
        return root / named_campaign(campaign)
    found = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
    if len(found) != 1:
        raise BadInputError(
            f"{root}: the flows' training outputs hold {', '.join(found) or 'no campaign yet'}; "
            "name one with -p campaign=… (or -p models=…)"
        )
    return root / found[0]


@task(name="build-report", cache_policy=NO_CACHE)
def report_task(
    models: str | None = None,
    out: str | None = None,
    lake: str | None = None,
    forces: list[str] | None = None,
    methods: list[str] | None = None,
) -> dict[str, Any]:
    """Write the report (nrms_table.md, metrics.json, figures/, plots/) and publish the NRMS table."""
    from prefect.artifacts import create_markdown_artifact

    from tirelake.report.step import build_report, campaign_rows

    logger = get_run_logger()
    defaults = report_defaults()
    models_dir = resolve(models) if models else defaults["models"]
    lake_dir = resolve_lake(lake) if lake else defaults["lake"]
    with tempfile.TemporaryDirectory(prefix="tirelake-report-") as scratch:
        source = models_dir
        if forces or methods:
            source = select_models(models_dir, wanted_pairs(models_dir, forces, methods), Path(scratch) / "m")
        out_dir = resolve(out) if out else defaults["out"] / campaign_rows(source)[1]
        report = build_report(
            source,
            out_dir,
            lake_dir,
            champion_protocol=defaults["champion_protocol"],
            n_points=defaults["n_points"],
            figure_method=defaults["figure_method"],
        )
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


__all__ = [
    "NRMS_KEY",
    "campaign_models",
    "report_defaults",
    "report_flow",
    "report_task",
    "select_models",
    "wanted_pairs",
]
