"""``tirelake query "SQL" [--lake DIR] [--format table|csv|json]``: ad-hoc SQL over the lake.

The views are those of ``tirelake.lake.catalog``: ``runs`` (quarantined runs and their reasons
included), ``campaigns``, ``signals`` and ``forces`` over committed runs, later ``revolutions``;
``<table>_all`` for every file. Reads only the lake (``lake.catalog``: a locked connection, reading
statements only); exit 2 for a bad or writing query, a damaged part or a missing lake.

Also runnable as ``python -m tirelake.cli.query``.
"""

from __future__ import annotations

import sys
from enum import StrEnum
from typing import Annotated

import polars as pl
import typer

from tirelake.config import load_params, project_root
from tirelake.errors import BadInputError, TirelakeError, first_line
from tirelake.lake.location import Lake, lake_exists, resolve_lake

HELP = (
    "Run SQL over the lake's DuckDB views: runs, campaigns, signals, forces (committed runs only; "
    "<table>_all for every file) and later revolutions. "
    "Reads LAKE (default: params.yaml ingest.lake) and nothing else; writes nothing: "
    "statements other than SELECT/WITH/DESCRIBE/SHOW/EXPLAIN are refused."
)


class Format(StrEnum):
    table = "table"
    csv = "csv"
    json = "json"


def run_query(sql: str, lake: Lake) -> pl.DataFrame | None:
    """The query's result as a polars frame; BadInputError for SQL DuckDB refuses."""
    import duckdb

    from tirelake.lake.catalog import PART_FILE, DamagedPartError, connect, read_only, views

    if not lake_exists(lake):
        raise BadInputError(
            f"the lake {lake} does not exist; run `tirelake ingest CAMPAIGN_DIR --lake {lake}` first"
        )
    con = connect(lake)
    try:
        relation = read_only(con, sql)  # None for statements without a result
        return relation.pl() if relation is not None else None
    except duckdb.Error as exc:
        first = first_line(exc)
        if PART_FILE in first:
            raise DamagedPartError(f"the query met a part it cannot read: {first}") from None
        raise BadInputError(f"the query failed: {first} (views: {', '.join(views(con))})") from None
    finally:
        con.close()


def query_command(
    sql: Annotated[str, typer.Argument(help='The SQL to run, e.g. "SELECT run, status, reason FROM runs".')],
    lake: Annotated[
        str | None,
        typer.Option(
            "--lake", help="The lake: a folder, or s3://bucket/prefix (default: params.yaml ingest.lake)."
        ),
    ] = None,
    fmt: Annotated[Format, typer.Option("--format", "-f", help="Output format.")] = Format.table,
    max_rows: Annotated[int, typer.Option("--max-rows", help="Rows shown in table format (-1: all).")] = 50,
) -> None:
    from tirelake.cli import fail

    try:
        root = project_root()
        lake_dir = resolve_lake(lake or load_params(root)["ingest"]["lake"], root)
        frame = run_query(sql, lake_dir)
    except TirelakeError as exc:
        fail(str(exc), exc.exit_code)
        return
    if frame is None:
        return
    if fmt is Format.csv:
        sys.stdout.write(_flatten(frame).write_csv())
    elif fmt is Format.json:
        sys.stdout.write(frame.write_json() + "\n")
    else:
        _print_table(frame, max_rows)


def _flatten(frame: pl.DataFrame) -> pl.DataFrame:
    """CSV has no lists: join them with ';'."""
    lists = [name for name, dtype in frame.schema.items() if isinstance(dtype, pl.List)]
    return frame.with_columns(pl.col(c).cast(pl.List(pl.String)).list.join(";") for c in lists)


def _print_table(frame: pl.DataFrame, max_rows: int) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(show_lines=False)
    for name in frame.columns:
        table.add_column(name, overflow="fold")
    shown = frame if max_rows < 0 else frame.head(max_rows)
    for row in shown.iter_rows():
        table.add_row(
            *("" if v is None else ", ".join(map(str, v)) if isinstance(v, list) else str(v) for v in row)
        )
    console = Console(soft_wrap=False)
    console.print(table)
    if shown.height < frame.height:
        console.print(f"{frame.height} rows, {shown.height} shown (--max-rows -1 for all, or --format csv)")


def register(app: typer.Typer) -> None:
    app.command("query", help=HELP)(query_command)


if __name__ == "__main__":
    from tirelake.config import quiet_telemetry

    quiet_telemetry()
    _app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    register(_app)
    _app()
