"""``tirelake ingest CAMPAIGN_DIR [--lake DIR]``: the ingest step without Prefect (fast, for DVC).

Calls the same ``tirelake.steps.ingest.ingest_campaign`` the Prefect flow calls, prints
the summary, and exits 0 even when runs were quarantined (they are in the runs table with their
reason); 2 on bad input (no campaign folder, no campaign.yaml, a read-only lake); 1 if a run
failed with an internal error. ``--strict`` also exits 2 when any run is not cleanly ingested, or
a plan row could not become a run, or a stored part is damaged (the notes that say so).

Also runnable as ``python -m tirelake.cli.ingest``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from tirelake.config import load_params, project_root, resolve
from tirelake.errors import TirelakeError
from tirelake.lake.location import resolve_lake

if TYPE_CHECKING:
    from tirelake.ingest import RunOutcome
    from tirelake.steps.ingest import IngestSummary

HELP = (
    "Ingest a campaign folder into the lake: validate every run, align the Flat-Trac's clock to the DAQ's, "
    "write the runs, signals, forces and campaigns tables. Reads CAMPAIGN_DIR (default: params.yaml "
    "ingest.campaign); writes LAKE (default: params.yaml ingest.lake). Re-running skips unchanged runs."
)


def ingest_command(
    campaign_dir: Annotated[
        Path | None, typer.Argument(help="The campaign folder (campaign.yaml, test_plan.csv, day folders).")
    ] = None,
    lake: Annotated[
        str | None,
        typer.Option(
            "--lake", help="The lake: a folder, or s3://bucket/prefix (default: params.yaml ingest.lake)."
        ),
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Runs processed in parallel (default: one per core).")
    ] = None,
    summary_json: Annotated[
        Path | None, typer.Option("--summary-json", help="Also write the summary as JSON here.")
    ] = None,
    strict: Annotated[
        bool,
        typer.Option(
            "--strict",
            help="Exit 2 if any run is quarantined, unlabelled or kept, a plan row is no run, "
            "or a stored part is damaged.",
        ),
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print only the one-line summary.")] = False,
) -> None:
    from tirelake.cli import fail
    from tirelake.ingest import IngestParams
    from tirelake.steps.ingest import ingest_campaign

    console = Console(stderr=False, soft_wrap=True)
    try:
        root = project_root()
        params = load_params(root)
        section = params.get("ingest", {})
        campaign = resolve(campaign_dir or section["campaign"], root)
        lake_dir = resolve_lake(lake or section["lake"], root)
        ingest_params = IngestParams.from_mapping(section)
        warning = _outside_the_pipeline(root, params, campaign, lake_dir)
        if warning:
            typer.echo(f"tirelake: note: {warning}", err=True)
        progress = _progress(quiet)
        task = None
        with progress:

            def advance(outcome: RunOutcome, done: int, total: int) -> None:
                nonlocal task
                if task is None:
                    task = progress.add_task("ingest", total=total)
                progress.update(task, completed=done, description=f"{outcome.day}/{outcome.run}")

            summary = ingest_campaign(campaign, lake_dir, ingest_params, workers=workers, on_outcome=advance)
    except TirelakeError as exc:
        fail(str(exc), exc.exit_code)
        return
    if summary_json is not None:
        summary_json.parent.mkdir(parents=True, exist_ok=True)
        summary_json.write_text(json.dumps(summary.to_dict(), indent=2) + "\n", encoding="utf-8")
    print_summary(console, summary, quiet)
    if summary.exit_code:
        raise typer.Exit(summary.exit_code)
    unclean = any(o.status != "ingested" or o.action == "kept" for o in summary.outcomes)
    if strict and (unclean or any(n.lost for n in summary.notes)):
        raise typer.Exit(2)


def _outside_the_pipeline(root: Path, params: dict, campaign: Path, lake: object) -> str | None:
    """Why ingesting ``campaign`` into ``lake`` is not what it looks like, or None.

    The lake dvc.yaml's pipeline versions (params.yaml ``ingest.lake``) holds the pipeline's campaign
    (``ingest.campaign``); DVC removes a stage's outputs before it reruns it, so another campaign
    ingested there by hand makes `dvc status` list the pipeline changed and is gone at the next
    `dvc repro` of ingest. Not said inside the DVC stage itself (DVC sets ``DVC_STAGE``).
    """
    if os.environ.get("DVC_STAGE") or not (root / "dvc.yaml").is_file():
        return None
    section = params["ingest"]
    pipeline_lake = resolve_lake(section["lake"], root)
    pipeline_campaign = resolve(section["campaign"], root)
    if str(lake) != str(pipeline_lake) or campaign.resolve() == pipeline_campaign.resolve():
        return None
    return (
        f"{lake} is the lake dvc.yaml's pipeline versions, and {campaign} is not its campaign "
        "(params.yaml ingest.campaign): `dvc status` will list the pipeline changed, and the next "
        "`dvc repro` of ingest removes this campaign from the lake. For a lake of your own pass "
        f"--lake (the Prefect flows' is {params['flows']['lake']}); to make it the pipeline's campaign, set "
        "ingest.campaign to it and run `dvc repro`."
    )


def _progress(quiet: bool) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
        disable=quiet or not sys.stderr.isatty(),
    )


def print_summary(console: Console, summary: IngestSummary, quiet: bool = False) -> None:
    """The counts, then every run that is not cleanly in the lake, with its reason."""
    console.print(summary.headline())
    if quiet:
        return
    problems = summary.problems()
    if problems:
        table = Table(title="runs that need attention", show_lines=False, expand=False)
        for column in ("day", "run", "action", "status", "reason"):
            table.add_column(column, overflow="fold")
        for o in problems:
            table.add_row(o.day.isoformat(), o.run, o.action, o.status or "", o.reason or "")
        console.print(table)
    flagged = [o for o in summary.outcomes if o.flags and not o.reason]
    if flagged:
        table = Table(title="ingested with flags (see signals.quality)", expand=False)
        for column in ("day", "run", "flags"):
            table.add_column(column)
        for o in flagged:
            table.add_row(o.day.isoformat(), o.run, ", ".join(o.flags))
        console.print(table)
    for note in summary.notes:
        console.print(f"note: {note.where}: {note.problem}")
    if summary.repaired:
        console.print(f"removed {summary.repaired} leftover file(s) of an interrupted ingest")


def register(app: typer.Typer) -> None:
    app.command("ingest", help=HELP)(ingest_command)


def _main() -> None:
    """``python -m tirelake.cli.ingest …``: the same command outside the console script."""
    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(app)  # a one-command app: `python -m tirelake.cli.ingest CAMPAIGN_DIR --lake DIR`
    app()


if __name__ == "__main__":
    _main()
