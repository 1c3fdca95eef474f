"""The ``tirelake`` console script: one sub-command per step, each a thin wrapper over the same
function a Prefect task calls and a DVC stage runs.

Exit status: 0 on success, 2 on bad input or usage, 1 on an internal failure (3: ``verify``
found damage). Each sub-command lives in its own module with a ``register(app)`` function.
"""

from __future__ import annotations

import importlib
import sys

import typer

from tirelake.config import quiet_telemetry
from tirelake.errors import TirelakeError

# One module per sub-command (or group of closely related ones), in the order --help lists them.
COMMAND_MODULES = (
    "simulate",
    "ingest",
    "query",
    "verify",
    "featurize",
    "train",
    "report",
    "estimate",
    "serve",
)

app = typer.Typer(
    name="tirelake",
    help="Intelligent-tire campaigns to force estimators: simulate, ingest, featurize, train, report, query.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _register_commands() -> None:
    for name in COMMAND_MODULES:
        importlib.import_module(f"tirelake.cli.{name}").register(app)


def fail(message: str, code: int = 2) -> None:
    """Print one line to stderr and exit: what the lab engineer reads instead of a traceback."""
    typer.echo(f"tirelake: error: {message}", err=True)
    raise typer.Exit(code)


def main(argv: list[str] | None = None) -> None:
    quiet_telemetry()
    _register_commands()
    try:
        app(args=argv, standalone_mode=True)
    except TirelakeError as exc:
        typer.echo(f"tirelake: error: {exc}", err=True)
        sys.exit(exc.exit_code)
