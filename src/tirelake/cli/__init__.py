"""The ``tirelake`` console script: one sub-command per step, each a thin wrapper over the same
function a Prefect task calls and a DVC stage runs.

Exit status: 0 on success, 2 on bad input or usage, 1 on an internal failure (3: ``verify``
found damage). Each sub-command lives in its own module with a ``register(app)`` function.
"""

from __future__ import annotations

import importlib
import sys

import typer

from tirelake.cli.exit import exit_code, leave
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
    """The console script. Run as a process (no ``argv``), it ends without the interpreter's
    teardown (``cli.exit``: 1.5–2.4 s a step, which a DVC stage waits for); given ``argv``, it
    exits the ordinary way."""
    quiet_telemetry()
    _register_commands()
    try:
        app(args=argv, standalone_mode=True)
        code = 0
    except TirelakeError as exc:
        typer.echo(f"tirelake: error: {exc}", err=True)
        code = exc.exit_code
    except SystemExit as exc:
        if argv is not None:
            raise
        code = exit_code(exc)
    if argv is not None:
        sys.exit(code)
    leave(code)
