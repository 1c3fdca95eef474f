"""``tirelake verify [--lake DIR]``: every part of the lake reads, every committed part is the one recorded.

Exit 0 when the lake is whole, 3 when a part is damaged (one line per part, naming its file and
run), 2 for a lake that does not exist. Writes nothing (``lake.verify``).
"""

from __future__ import annotations

from typing import Annotated

import typer

from tirelake.config import load_params, project_root
from tirelake.errors import BadInputError, TirelakeError
from tirelake.lake.location import lake_exists, resolve_lake

DAMAGED = 3  # not 1 (an internal failure) nor 2 (bad input): the lake was read and is damaged
HELP = (
    "Check every part of the lake: each reads in full, and each committed signals/forces part has "
    "the content hash its runs row records. Exit 3 naming every damaged file; writes nothing."
)


def verify_command(
    lake: Annotated[
        str | None,
        typer.Option(
            "--lake", help="The lake: a folder, or s3://bucket/prefix (default: params.yaml ingest.lake)."
        ),
    ] = None,
) -> None:
    from tirelake.cli import fail
    from tirelake.lake.verify import verify_lake

    try:
        root = project_root()
        lake_dir = resolve_lake(lake or load_params(root)["ingest"]["lake"], root)
        if not lake_exists(lake_dir):
            raise BadInputError(f"the lake {lake_dir} does not exist")
        result = verify_lake(lake_dir)
    except TirelakeError as exc:
        fail(str(exc), exc.exit_code)
        return
    for damage in result.damage:
        typer.echo(f"damaged: {damage.sentence()}")
    summary = f"{result.parts} parts read, {result.hashed} checked against their recorded hash"
    if result.clean:
        typer.echo(f"{lake_dir}: whole ({summary})")
        return
    typer.echo(
        f"{lake_dir}: {len(result.damage)} damaged part(s) ({summary}); "
        "`tirelake ingest CAMPAIGN_DIR --lake …` rebuilds a run from its raw files",
        err=True,
    )
    raise typer.Exit(DAMAGED)


def register(app: typer.Typer) -> None:
    app.command("verify", help=HELP)(verify_command)
