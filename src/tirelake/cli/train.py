"""``tirelake train``: train (force, method) pairs under every protocol, tracked in MLflow.

One DVC stage per method calls ``tirelake train --method nn`` (every force of params.yaml's
``train.forces``); without options every pair of the ``train`` section is trained. All the fits of
the chosen pairs share one pool (``models.fitting``), so a stage keeps both cores busy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tirelake.config import load_params, resolve
from tirelake.lake.location import resolve_lake


def register(app: typer.Typer) -> None:
    @app.command("train")
    def train_command(
        lake: Annotated[
            str | None,
            typer.Option(help="The lake: a folder or s3://bucket/prefix (default: params.yaml train.lake)"),
        ] = None,
        campaign: Annotated[
            str | None,
            typer.Option(
                help="The campaign: its id, or its folder (the id from its campaign.yaml); "
                "default: the lake's only one (dvc.yaml passes params.yaml ingest.campaign)"
            ),
        ] = None,
        targets: Annotated[
            list[str] | None, typer.Option("--target", help="Fx, Fy or Fz (repeatable)")
        ] = None,
        methods: Annotated[
            list[str] | None, typer.Option("--method", help="nn, rf, rnn, gbm or physics (repeatable)")
        ] = None,
        out: Annotated[Path | None, typer.Option(help="Folder for <force>-<method>/ outputs")] = None,
        track: Annotated[bool, typer.Option("--track/--no-track", help="Log and register in MLflow")] = True,
        workers: Annotated[
            int | None,
            typer.Option(help="Fits side by side (default: params.yaml train.workers; 0 = one per core)"),
        ] = None,
    ) -> None:
        """Train and evaluate estimators on the lake's `revolutions` table.

        Reads the revolutions of one campaign; writes, per (force, method), <out>/<force>-<method>/
        with metrics.json (every protocol's NRMS, RMSE, times, sizes), folds.json, predictions.parquet
        and model.skops; logs a child run to MLflow (params.yaml train.mlflow_uri, default
        sqlite:///<project>/mlflow.db), registers the whole-range model (every labelled
        revolution, with its out-of-domain check and 90 % interval) as tire-fx|fy|fz and moves the
        `champion` alias to the session's best method on runs held out. Every fit of the chosen
        pairs runs in one pool, on every core; the outputs are the same for any --workers.
        """
        from rich.console import Console
        from rich.table import Table

        from tirelake.cli.progress import ProgressLine
        from tirelake.steps.train import train_all
        from tirelake.steps.train_params import TrainParams

        params = load_params()
        train = TrainParams.from_params(params)
        lake_dir = resolve_lake(lake or train.lake)
        forces = list(targets or train.forces)
        chosen = list(methods or train.methods)
        console = Console(stderr=True)

        def show(result) -> None:
            s = result.summary
            protocols = "  ".join(f"{p} {v['nrms_mean']:.2f}" for p, v in s["protocols"].items())
            champion = f"  champion: {result.champion[1]}" if result.champion else ""
            reg = s["registered"]
            held = reg["protocols"]["grouped"]
            console.print(
                f"{result.force}-{result.method}: n={s['data_size']}  NRMS % {protocols}  "
                f"({result.seconds:.1f} s){champion}\n"
                f"  registered (whole range, n={reg['data_size']}): runs held out NRMS "
                f"{held['nrms_pooled']:.2f} %, 90 % interval ±{reg['interval']['half_width_n']:.0f} N "
                f"covering {100 * held['interval']['coverage']:.1f} % of held-out revolutions"
            )

        progress = ProgressLine(f"train {', '.join(chosen)}", console)
        try:
            results = train_all(
                lake_dir,
                forces,
                chosen,
                campaign=campaign,
                out_root=resolve(out) if out else None,
                params=params,
                track=track,
                on_result=show,
                on_progress=progress,
                workers=workers,
            )
        finally:
            progress.close()
        table = Table(
            title="NRMS (%) by protocol (paper's role); paper split's training time; registered model: "
            "NRMS (%) on runs held out, 90 % interval ± N (its coverage %)"
        )
        for column in (
            "force", "method", "n", "paper", "kfold mean", "grouped mean", "lodo mean", "train s",
            "registered", "± N (cov %)",
        ):  # fmt: skip
            table.add_column(column)
        for r in results:
            p = r.summary["protocols"]
            cells = [
                f"{p[name]['nrms_mean']:.2f}" if name in p else "—" for name in ("kfold", "grouped", "lodo")
            ]
            table.add_row(
                r.force,
                r.method,
                str(r.summary["data_size"]),
                f"{r.summary.get('test_nrms', float('nan')):.2f}",
                *cells,
                f"{r.summary.get('train_seconds', float('nan')):.1f}",
                f"{r.summary['registered']['protocols']['grouped']['nrms_pooled']:.2f}",
                f"{r.summary['registered']['interval']['half_width_n']:.0f} "
                f"({100 * r.summary['registered']['protocols']['grouped']['interval']['coverage']:.1f})",
            )
        Console().print(table)
