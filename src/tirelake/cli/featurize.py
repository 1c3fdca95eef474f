"""``tirelake featurize [--lake DIR] [--campaign ID]`` and ``tirelake plot-window RUN``: the featurize step.

``featurize`` calls the same ``tirelake.steps.featurize.featurize_campaign`` the Prefect flow
``build-features`` is made of (per-run function, atomic partition writes, skip of unchanged
runs), prints how many revolutions were flagged and why, and exits 0 even when revolutions or runs
were flagged (they are in the table with their flags); 2 on bad input (no lake, unknown campaign,
a bad ``featurize:`` key in params.yaml); 1 if a run failed with an internal error.

``plot-window`` draws the paper's Figure 6 for one revolution of one run from the lake: its three
processed windows with A, B, C, D, E marked, over the raw and low-passed samples around them.

Also runnable as ``python -m tirelake.cli.featurize``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError, TirelakeError

if TYPE_CHECKING:
    from tirelake.features.params import FeatureParams
    from tirelake.steps.featurize import FeaturizeSummary, RunResult

FEATURIZE_HELP = (
    "Contact-patch features: revolutions from the encoder, the patch from two witnesses that must agree "
    "(the 400 Hz low-passed radial dip, and the circumferential peaks B and D at its edges), one value per "
    "0.5° over the 35° window on C for ax, ay, az, Fx/Fy/Fz labels from the Flat-Trac, quality flags; a run "
    "whose patch cannot be trusted is printed with the reason and left unusable. Reads the lake's "
    "signals, forces, runs and campaigns tables; writes its revolutions table (one partition per run, "
    "atomically). LAKE defaults to params.yaml featurize.lake (else ingest.lake); knobs come from "
    "params.yaml's featurize section. Unchanged runs are skipped."
)
PLOT_HELP = (
    "Draw the paper's Figure 6 for one revolution of RUN: the processed ax, ay, az windows with "
    "A, B, C, D, E marked, over the raw and low-passed samples. Reads the lake's revolutions and "
    "signals tables; writes "
    "one PNG (default reports/figures/window_<run>_rev<N>.png)."
)


LakeOption = Annotated[
    str | None,
    typer.Option("--lake", help="The lake: a folder, or s3://bucket/prefix (default: params.yaml)."),
]
CampaignOption = Annotated[
    str | None,
    typer.Option(
        "--campaign",
        help="Only this campaign: its id, or its folder (the id from its campaign.yaml). Default: all.",
    ),
]
WorkersOption = Annotated[
    int | None, typer.Option("--workers", help="Runs in parallel (default: one per core).")
]
ForceOption = Annotated[bool, typer.Option("--force", help="Recompute runs whose inputs did not change.")]
JsonOption = Annotated[
    Path | None, typer.Option("--summary-json", help="Also write the summary as JSON here.")
]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="Print only the one-line summaries.")]
RevolutionOption = Annotated[
    int | None, typer.Option("--revolution", "-r", help="Revolution number (default: the middle usable one).")
]
OutOption = Annotated[Path | None, typer.Option("--out", help="The PNG to write.")]


def featurize_command(
    lake: LakeOption = None,
    campaign: CampaignOption = None,
    workers: WorkersOption = None,
    force: ForceOption = False,
    summary_json: JsonOption = None,
    quiet: QuietOption = False,
) -> None:
    from tirelake.cli import fail
    from tirelake.rig.campaign import named_campaign
    from tirelake.steps.featurize import lake_campaigns, resolve_defaults

    console = Console(soft_wrap=True)
    summaries: list[FeaturizeSummary] = []
    try:
        lake_dir, params = resolve_defaults(lake)
        campaigns = [named_campaign(campaign)] if campaign else lake_campaigns(lake_dir)
        if not campaigns:
            raise BadInputError(
                f"the lake {lake_dir} holds no campaign: run `tirelake ingest CAMPAIGN_DIR` first"
            )
        summaries = [_featurize_one(lake_dir, name, params, workers, force, quiet) for name in campaigns]
    except TirelakeError as exc:
        fail(str(exc), exc.exit_code)
        return
    for summary in summaries:
        print_summary(console, summary, quiet)
    if summary_json is not None:
        summary_json.parent.mkdir(parents=True, exist_ok=True)
        payload = {"campaigns": [s.to_dict() for s in summaries]}
        summary_json.write_text(json.dumps(payload, indent=2, default=str) + "\n", encoding="utf-8")
    if any(s.exit_code for s in summaries):
        raise typer.Exit(1)


def _featurize_one(
    lake: Path, campaign: str, params: FeatureParams, workers: int | None, force: bool, quiet: bool
) -> FeaturizeSummary:
    """One campaign, with a progress bar on a terminal."""
    from tirelake.steps.featurize import featurize_campaign

    progress = _progress(quiet)
    task = None

    def advance(result: RunResult, done: int, total: int) -> None:
        nonlocal task
        if task is None:
            task = progress.add_task("featurize", total=total)
        progress.update(task, completed=done, description=f"{result.day}/{result.run}")

    with progress:
        return featurize_campaign(lake, campaign, params, workers=workers, force=force, on_result=advance)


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


def print_summary(console: Console, summary: FeaturizeSummary, quiet: bool = False) -> None:
    """The headline, then how many revolutions each flag (and each cause) took out, then the runs
    whose patch cannot be trusted, then failed runs."""
    console.print(summary.headline())
    if quiet:
        return
    table = Table(title="flagged revolutions (kept in the table, usable = false)", expand=False)
    for column in ("flag", "revolutions", "meaning"):
        table.add_column(column, overflow="fold")
    for row in summary.flag_rows():
        table.add_row(row["flag"], str(row["revolutions"]), row["meaning"])
    console.print(table)
    for r in summary.doubtful():
        console.print(f"doubtful patch, not used: {r.day}/{r.run}: {r.patch_doubt}")
    for line in summary.installation_lines():
        console.print(line, markup=False, highlight=False)
    failed = [r for r in summary.results if r.action == "failed"]
    for r in failed:
        console.print(f"failed: {r.day}/{r.run}: {r.reason}")


def plot_window_command(
    run: Annotated[str, typer.Argument(help="The run id.")],
    revolution: RevolutionOption = None,
    lake: LakeOption = None,
    campaign: Annotated[
        str | None, typer.Option("--campaign", help="The campaign, if several hold the run.")
    ] = None,
    out: OutOption = None,
) -> None:
    from tirelake.cli import fail

    try:
        path = draw_window(run, revolution, lake, campaign, out)
    except TirelakeError as exc:
        fail(str(exc), exc.exit_code)
        return
    typer.echo(str(path))


def draw_window(
    run: str, revolution: int | None, lake: Path | None, campaign: str | None, out: Path | None
) -> Path:
    """Read one revolution and the samples around it from the lake and draw Figure 6."""
    import numpy as np
    import polars as pl

    from tirelake.features.filters import zero_phase_lowpass
    from tirelake.features.plots import plot_window
    from tirelake.features.table import TABLE, register_revolutions
    from tirelake.lake.scan import read_campaign, scan_table
    from tirelake.steps.featurize import resolve_defaults

    lake_dir, params = resolve_defaults(lake)
    register_revolutions(params.n_points)
    rows = scan_table(lake_dir, TABLE, campaign=campaign, runs=run).collect()
    if rows.height == 0:
        where = f"campaign {campaign}" if campaign else "any campaign"
        raise BadInputError(
            f"run {run} has no revolutions in {where} of the lake {lake_dir}: run `tirelake featurize`"
        )
    if rows["campaign"].n_unique() > 1:
        raise BadInputError(f"run {run} is in campaigns {sorted(rows['campaign'].unique())}: pass --campaign")
    found = rows.filter(pl.col("ax_win").is_not_null()).sort("revolution")
    if revolution is None:
        usable = found.filter(pl.col("usable"))
        pick = usable if usable.height else found
        if pick.height == 0:
            raise BadInputError(f"run {run}: no revolution has a window (no contact patch was found)")
        row = pick.row(pick.height // 2, named=True)
    else:
        chosen = rows.filter(pl.col("revolution") == revolution)
        if chosen.height == 0:
            first, last = rows["revolution"].min(), rows["revolution"].max()
            raise BadInputError(f"run {run} has no revolution {revolution} (it has {first} to {last})")
        row = chosen.row(0, named=True)
        if row["ax_win"] is None:
            raise BadInputError(f"run {run}, revolution {revolution}: no window ({row['patch_problem']})")
    row["step_deg"] = params.step_deg
    spec = read_campaign(lake_dir, row["campaign"])
    fs = float(spec["daq_rate_hz"])
    deg_per_sample = np.degrees(row["omega_rad_s"]) / fs
    half = (params.half_window_deg + 8.0) / deg_per_sample
    margin = int(0.02 * fs)  # filter a little more than is drawn
    lo, hi = int(row["c_sample"] - half) - margin, int(row["c_sample"] + half) + margin
    samples = (
        scan_table(
            lake_dir,
            "signals",
            campaign=row["campaign"],
            days=row["day"],
            runs=run,
            columns=["sample", "ax_g", "ay_g", "az_g"],
        )
        .filter(pl.col("sample").is_between(lo, hi))
        .collect()
        .sort("sample")
    )
    context = None
    if samples.height > 2 * margin:
        angle = (samples["sample"].to_numpy() - row["c_sample"]) * deg_per_sample
        keep = slice(margin, samples.height - margin)
        context = {"angle_deg": angle[keep]}
        for name in ("ax", "ay", "az"):
            raw = samples[f"{name}_g"].to_numpy()
            context[name] = raw[keep]
            if np.isfinite(raw).all():
                context[f"{name}_filtered"] = zero_phase_lowpass(
                    raw, fs, params.cutoff_hz, params.filter_order
                )[keep]
    figures = resolve(load_params()["report"]["out"]) / "figures"
    target = out or figures / f"window_{run}_rev{row['revolution']}.png"
    title = (
        f"{row['campaign']} / {run}: revolution {row['revolution']}, "
        f"{row['speed_kph']:.0f} km/h, Fz {row['fz_n'] if row['fz_n'] is None else round(row['fz_n'])} N"
        f"{'' if row['usable'] else '  (flagged)'}"
    )
    return plot_window(row, target, context=context, title=title)


def register(app: typer.Typer) -> None:
    app.command("featurize", help=FEATURIZE_HELP)(featurize_command)
    app.command("plot-window", help=PLOT_HELP)(plot_window_command)


if __name__ == "__main__":
    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    standalone = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(standalone)
    standalone()
