"""``tirelake estimate RUN.tdms`` (alias ``estimate-forces``) and ``tirelake export-onnx``.

``estimate`` streams one raw run through the online estimator with the registered champions and
writes one row per revolution (time, revolution, speed, Fx, Fy, Fz, their 90 % intervals and
domain checks, quality flags); with its Flat-Trac ``.dat`` also NRMS, interval coverage and
out-of-domain share against it and a measured-vs-estimated PNG
(``tirelake.steps.estimate.estimate_run``, the function the Prefect flow ``estimate-forces``
runs). ``export-onnx`` writes the champions to ONNX with their scaling in the graph, checks each
against the original and logs it next to the model in MLflow (``tirelake.online.export``).

Exit status 0 on success, 2 on bad input (a missing file, no campaign.yaml and no options, no
registered champion, clocks that cannot be aligned), 1 on an internal failure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tirelake.errors import BadInputError, TirelakeError

ESTIMATE_HELP = (
    "Estimate Fx, Fy, Fz for every revolution of one raw run with the online (streaming) estimator. "
    "Reads RUN.tdms (and --dat RUN.dat), the campaign.yaml beside or above it for the DAQ rate, encoder "
    "counts and sensor range (or the options), params.yaml's featurize knobs, and the models "
    "models:/tire-{force}@champion from MLflow. Writes --out (Parquet or CSV, default "
    "reports/estimates/<run>.parquet), each force with its 90 % interval (fx_lo_n, fx_hi_n …) and domain "
    "check (fx_domain_score, fx_out_of_domain …, out_of_domain: still estimated); with --dat also "
    "<out>.nrms.json "
    "(NRMS against the Flat-Trac, aligned with the ingest's clock fit, interval coverage and width, "
    "out-of-domain share) and <out>.png (measured vs estimated, the interval as a band)."
)
EXPORT_HELP = (
    "Export the force models (default: the registered champions) to ONNX with the min-max scaling in the "
    "graph (raw windows in g in, newtons out), check each against the original with onnxruntime (within "
    "1e-5 of the force's range) and log it to the model's MLflow run as onnx/model.onnx. The NN and the "
    "RNN are exported; tree ensembles need skl2onnx (not installed) and the physics baseline has no graph."
)

ModelUriOption = Annotated[
    str | None,
    typer.Option(
        "--model-uri",
        help="Model URI template; {force} becomes fx, fy, fz (e.g. models:/tire-{force}/3). "
        "Default: the registered champions, models:/tire-{force}@champion.",
    ),
]
ForceUriOptions = Annotated[
    list[str] | None,
    typer.Option("--model", help="FORCE=URI for one force, e.g. Fz=runs:/<id>/model (repeatable)."),
]
ForcesOption = Annotated[
    list[str] | None, typer.Option("--force", help="Only these forces: Fx, Fy, Fz (repeatable).")
]


def _force_uris(pairs: list[str] | None) -> dict[str, str]:
    out = {}
    for pair in pairs or []:
        force, sep, uri = pair.partition("=")
        if not sep or force not in ("Fx", "Fy", "Fz") or not uri:
            raise BadInputError(f"--model {pair!r}: write FORCE=URI with FORCE one of Fx, Fy, Fz")
        out[force] = uri
    return out


def _out_of_domain(result) -> str:
    """ "3 of the usable out of domain (Fy 3)": the usable revolutions some model never saw the like of."""
    counts = result.out_of_domain
    per_force = ", ".join(f"{force} {n}" for force, n in counts.items() if force != "any" and n)
    return f"{counts['any']} of the usable out of domain" + (f" ({per_force})" if per_force else "")


def _run_estimate(progress, name: str, run):
    """Run the estimate with a progress bar over the recording's samples."""
    with progress:
        job = progress.add_task(f"streaming {name}", total=1.0)
        return run(lambda done, total: progress.update(job, completed=done / max(total, 1)))


def _model_uri(given: str | None) -> str:
    """The URI template given, or the registered champions' (imported here: the online package
    costs seconds to import, which every other command would pay at start-up)."""
    from tirelake.online.models import DEFAULT_MODEL_URI

    return given or DEFAULT_MODEL_URI


def register(app: typer.Typer) -> None:
    @app.command("estimate", help=ESTIMATE_HELP)
    def estimate_command(
        tdms: Annotated[Path, typer.Argument(help="The run's DAQ recording (.tdms).")],
        dat: Annotated[Path | None, typer.Option("--dat", help="Its Flat-Trac export, for NRMS.")] = None,
        out: Annotated[Path | None, typer.Option("--out", help="FILE.parquet or FILE.csv.")] = None,
        model_uri: ModelUriOption = None,
        model: ForceUriOptions = None,
        forces: ForcesOption = None,
        campaign_yaml: Annotated[
            Path | None, typer.Option("--campaign-yaml", help="campaign.yaml (default: found beside/above).")
        ] = None,
        sample_rate: Annotated[float | None, typer.Option("--sample-rate", help="DAQ rate, Hz.")] = None,
        counts_per_rev: Annotated[
            int | None, typer.Option("--counts-per-rev", help="Encoder counts.")
        ] = None,
        range_g: Annotated[float | None, typer.Option("--range-g", help="Sensor range, g.")] = None,
        radius: Annotated[float | None, typer.Option("--radius", help="Unloaded radius, m (speed).")] = None,
        chunk: Annotated[int, typer.Option("--chunk", help="Samples fed to the estimator at a time.")] = 1000,
        plot: Annotated[bool, typer.Option("--plot/--no-plot", help="Write the PNG (with --dat).")] = True,
        quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Only the one-line summary.")] = False,
    ) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
        from rich.table import Table

        from tirelake.cli import fail
        from tirelake.models.dataset import FORCES
        from tirelake.steps.estimate import estimate_run

        console = Console(stderr=True)
        chosen = tuple(forces or FORCES)
        try:
            result = _run_estimate(
                Progress(
                    TextColumn("{task.description}"),
                    BarColumn(),
                    TimeElapsedColumn(),
                    console=console,
                    disable=quiet,
                    transient=True,
                ),
                tdms.name,
                lambda on_progress: estimate_run(
                    tdms,
                    dat=dat,
                    out=out,
                    campaign_yaml=campaign_yaml,
                    model_uri=_model_uri(model_uri),
                    model_uris=_force_uris(model),
                    forces=chosen,
                    chunk_samples=chunk,
                    sample_rate_hz=sample_rate,
                    counts_per_rev=counts_per_rev,
                    range_g=range_g,
                    unloaded_radius_m=radius,
                    plot=plot,
                    on_progress=on_progress,
                ),
            )
        except TirelakeError as exc:
            fail(str(exc), exc.exit_code)
            return
        if not quiet and result.scores:
            table = Table(title=f"{result.run}: online estimates vs Flat-Trac (NRMS = rms error / max|F|)")
            columns = ("force", "method", "revolutions", "NRMS %", "RMSE N", "max|F| N",
                       "90 % interval covers", "± N", "out of domain")  # fmt: skip
            for column in columns:
                table.add_column(column)
            methods = {m["force"]: m["method"] for m in result.models}
            for force, s in result.scores.items():
                table.add_row(
                    force, methods.get(force, "?"), str(s["revolutions"]), f"{s['nrms_pct']:.2f}",
                    f"{s['rmse_n']:.1f}", f"{s['max_abs_n']:.0f}", f"{s['coverage']:.0%}",
                    f"{s['width_mean_n'] / 2:.0f}", str(s["out_of_domain"]),
                )  # fmt: skip
            Console().print(table)
        extra = f"; NRMS in {result.scores_path}, figure {result.plot}" if result.scores_path else ""
        typer.echo(
            f"{result.run}: {result.revolutions} revolutions, {result.usable} usable, "
            f"{result.revolutions - result.usable} flagged, {_out_of_domain(result)} "
            f"in {result.seconds:.1f} s → {result.out}{extra}"
        )

    # The and the Prefect flow's name for the same command.
    app.command("estimate-forces", help=ESTIMATE_HELP + " Same as `tirelake estimate`.")(estimate_command)

    @app.command("export-onnx", help=EXPORT_HELP)
    def export_command(
        out: Annotated[Path, typer.Option("--out", help="Folder for <force>/model.onnx.")] = Path(
            "reports/onnx"
        ),
        model_uri: ModelUriOption = None,
        model: ForceUriOptions = None,
        forces: ForcesOption = None,
        log: Annotated[bool, typer.Option("--log/--no-log", help="Log to the models' MLflow runs.")] = True,
    ) -> None:
        from tirelake.cli import fail
        from tirelake.config import resolve
        from tirelake.model_store import load_models, log_export
        from tirelake.models.dataset import FORCES
        from tirelake.online.export import export_models
        from tirelake.steps.estimate import feature_params

        try:
            n_points = feature_params().n_points
            models = load_models(_model_uri(model_uri), tuple(forces or FORCES), _force_uris(model), n_points)
            results = export_models(models, resolve(out), on_exported=log_export if log else None)
        except TirelakeError as exc:
            fail(str(exc), exc.exit_code)
            return
        for r in results:
            if r.exported:
                where = f", logged to run {r.logged_run_id}" if r.logged_run_id else ""
                typer.echo(
                    f"{r.force} {r.method}: {r.path} (max |ONNX − model| {r.max_abs_diff_n:.2g} N, "
                    f"{r.max_scaled_diff:.1g} of its range{where})"
                )
            else:
                typer.echo(f"{r.force} {r.method}: not exported ({r.reason})")


__all__ = ["register"]
