"""``tirelake serve`` / ``tirelake stop`` / ``tirelake status``: the local Prefect server, the served
deployments and the MLflow UI (tirelake.flows.services)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

PrefectPort = Annotated[
    int | None,
    typer.Option(help="Prefect server port (default: $TIRELAKE_PREFECT_PORT, else 4200)", min=1, max=65535),
]
MlflowPort = Annotated[
    int | None,
    typer.Option(help="MLflow UI port (default: $TIRELAKE_MLFLOW_PORT, else 5000)", min=1, max=65535),
]
Root = Annotated[
    Path | None,
    typer.Option(
        "--project", help="Project folder (default: the one holding params.yaml, or $TIRELAKE_ROOT)"
    ),
]


def register(app: typer.Typer) -> None:
    @app.command("serve")
    def serve_command(
        prefect_port: PrefectPort = None,
        mlflow_port: MlflowPort = None,
        project: Root = None,
        timeout: Annotated[float, typer.Option(help="Seconds to wait for each health check")] = 120.0,
        no_mlflow: Annotated[bool, typer.Option("--no-mlflow", help="Do not start the MLflow UI")] = False,
    ) -> None:
        """Start, on 127.0.0.1, a Prefect server (SQLite in <project>/.prefect), the process serving
        tire-force-pipeline/local, ingest-campaign/local, build-features/local, train-models/local
        and report/local, and the MLflow UI on the store the pipeline writes; wait until each
        answers, print the URLs. Logs: .prefect/logs/; pid files: .prefect/run/; .prefect/env.sh
        holds the variables a shell needs (PREFECT_API_URL, …). Already running services are kept."""
        from tirelake.flows import services

        s = services.settings(project, prefect_port=prefect_port, mlflow_port=mlflow_port, timeout_s=timeout)
        only = [n for n in services.SERVICES if not (no_mlflow and n == "mlflow")]
        services.start(s, only, echo=typer.echo)

    @app.command("stop")
    def stop_command(project: Root = None) -> None:
        """Stop exactly the processes `tirelake serve` started, by the process ids in .prefect/run/
        (and what they started themselves: the UI's workers, flow runs in progress)."""
        from tirelake.flows import services

        services.stop(services.settings(project), echo=typer.echo)

    @app.command("status")
    def status_command(project: Root = None) -> None:
        """Per service: is its process running, does it answer its health check (exit 1 if not all)."""
        from tirelake.flows import services

        s = services.settings(project)
        states = services.status(s)
        for st in states:
            typer.echo(st.line())
        if not all(st.running and st.healthy for st in states):
            raise typer.Exit(1)


__all__ = ["register"]
