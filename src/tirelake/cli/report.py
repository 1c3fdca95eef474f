"""``tirelake report``: the NRMS table, metrics for DVC, the paper's figures."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tirelake.config import load_params, resolve


def register(app: typer.Typer) -> None:
    @app.command("report")
    def report_command(
        models: Annotated[
            Path | None, typer.Option(help="Training outputs (default: params.yaml train.out)")
        ] = None,
        lake: Annotated[
            str | None, typer.Option(help="The lake (a folder or s3://…), for test conditions in the figures")
        ] = None,
        out: Annotated[
            Path | None, typer.Option(help="Folder to write (default: params.yaml report.out)")
        ] = None,
        campaign: Annotated[
            str | None,
            typer.Option(help="Only this campaign's outputs (id or folder; dvc.yaml passes ingest.campaign)"),
        ] = None,
        show: Annotated[
            bool,
            typer.Option(
                "--print/--no-print", help="Print the table (make demo prints it once, at the end)."
            ),
        ] = True,
    ) -> None:
        """Write <out>/nrms_table.md (the paper's Table 2 and our protocols), <out>/metrics.json
        (for `dvc metrics show`), <out>/figures/*.png and <out>/plots/*.csv (for `dvc plots show`),
        from the training step's <models>/<force>-<method>/ outputs; print the table."""
        from tirelake.rig.campaign import named_campaign
        from tirelake.steps.report import ReportParams, report

        settings = ReportParams.from_params(load_params()).choose(models=models, out=out, lake=lake)
        result = report(settings, campaign=named_campaign(campaign) if campaign else None)
        if show:
            typer.echo(result.markdown)
        typer.echo(
            f"written: {result.table_path}, {result.metrics_path}, {len(result.figures)} figures, "
            f"{len(result.plots)} plot data files"
        )

    @app.command("calibration-effect")
    def calibration_effect_command(
        lake: Annotated[str | None, typer.Option(help="The lake (default: params.yaml train.lake)")] = None,
        campaign: Annotated[
            str | None,
            typer.Option(help="The campaign (id or folder), if the lake holds several (dvc.yaml passes it)"),
        ] = None,
        out: Annotated[
            Path | None, typer.Option(help="JSON to write (default: <report.out>/calibration_effect.json)")
        ] = None,
        models: Annotated[
            Path | None,
            typer.Option(help="Trained models whose corrected numbers to reuse (default: train.out)"),
        ] = None,
    ) -> None:
        """Train the fast methods of train.methods (all but the RNN) on corrected and on uncorrected
        windows (the paper's split and the day held out) and write what the sensor's
        self-calibration changes; print it as a table. The corrected side is read from the
        training stage's metrics where they come from the same revolutions, seed and parameters."""
        from tirelake.cli import fail
        from tirelake.cli.progress import ProgressLine
        from tirelake.errors import TirelakeError
        from tirelake.report import calibration_effect
        from tirelake.steps.calibration_effect import default_target, measure_campaign

        params = load_params()
        target = resolve(out) if out else default_target(params)
        try:
            progress = ProgressLine("calibration-effect")
            try:
                document = measure_campaign(
                    params, lake=lake, campaign=campaign, models=models, on_progress=progress
                )
            finally:
                progress.close()
        except TirelakeError as exc:
            fail(str(exc), exc.exit_code)
            return
        calibration_effect.write(document, target)
        typer.echo(calibration_effect.markdown(document))
        typer.echo(f"written: {target}")
