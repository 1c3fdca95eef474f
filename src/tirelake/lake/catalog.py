"""The DuckDB catalog: SQL views over the lake, for ``tirelake query`` and ad-hoc questions.

Views: ``runs`` (every commit record, quarantined runs included, so ``query`` can list them and
why; once featurized, with its revolution counts and featurize's doubt about its patch, if any),
``campaigns``, and ``signals`` / ``forces`` over *committed* runs only (the same rule as
``lake.scan``: a run's data counts once its runs row says so). Tables a later step adds (e.g.
``revolutions``) get a view too, as soon as their folder holds files. ``<table>_all`` views show
every file, committed or not, for debugging an interrupted ingest.

The partition keys are typed VARCHAR / DATE / VARCHAR, exactly as polars reads them.

**Read-only and lake-only.** Once the views exist the connection is locked (``lock``): DuckDB's
external access is limited to the lake's own folder, extensions are neither installed nor
loaded, and the configuration cannot be changed back. ``read_only`` then runs only statements
that read (SELECT, with WITH / DESCRIBE / SHOW / SUMMARIZE, and EXPLAIN): ``COPY … TO`` (which
could overwrite a part inside the lake), ``ATTACH``, ``CREATE``, ``INSTALL``, ``SET`` are refused
with a sentence before anything runs. A part DuckDB cannot read (truncated, not Parquet) is a
``DamagedPartError`` naming the file.

On object storage (an ``s3://`` lake) nothing is downloaded at run time: DuckDB's ``httpfs``
extension is not used (autoloading and autoinstalling extensions are switched off). Each view
reads an Arrow dataset of the table's parts, built from one listing of the lake (object sizes
known, partition keys from the keys, typed as above) and scanned by pyarrow's S3 filesystem in
parallel, with DuckDB's filters and projections pushed down. Measured on the smoke lake against
a local S3 server: ``read_parquet('s3://…/*/*/*/part-0.parquet', union_by_name = true)`` through
a registered fsspec filesystem (pyarrow's behind ``ArrowFSWrapper``) took 13 s to create the views
and 4 to 7 s per query (every bind lists the glob and HEADs and reads every file's footer from
Python, one at a time); the datasets take 0.1 s and well under a second. The fsspec filesystem is
still registered, so an ad-hoc ``read_parquet('s3://…')`` in a query works too.
"""

from __future__ import annotations

from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from tirelake.errors import BadInputError, first_line
from tirelake.lake.location import Lake, S3Lake, as_lake
from tirelake.lake.schemas import ARROW_KEY_TYPES, DUCKDB_KEY_TYPES, PART_FILE, RUNS, TABLES, TableSpec


def _quote(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _files_glob(lake: Path, depth: int) -> str:
    return str(lake.joinpath(*(["*"] * depth), PART_FILE))


def _has_files(folder: Path, depth: int) -> bool:
    return (
        folder.is_dir() and next(iter(folder.glob("/".join(["*"] * depth + [PART_FILE]))), None) is not None
    )


def _key_depth(folder: Path) -> list[str]:
    """Partition key names of an undeclared table, read off its first file's path."""
    first = next(iter(folder.rglob(PART_FILE)), None)
    if first is None:
        return []
    parts = first.relative_to(folder).parts[:-1]
    return [p.split("=", 1)[0] for p in parts if "=" in p]


class _Listing:
    """The lake's part objects and their sizes, from one listing of an ``s3://`` lake."""

    def __init__(self, lake: S3Lake):
        self.lake = lake
        self.parts: dict[str, list[tuple[list[str], int]]] = {}
        for key, size in lake.list_objects():
            segments = key.split("/")
            if len(segments) > 1 and segments[-1] == PART_FILE and not segments[0].startswith((".", "_")):
                self.parts.setdefault(segments[0], []).append((segments, size))

    def files(self, name: str, depth: int) -> list[tuple[list[str], int]]:
        return [(s, n) for s, n in self.parts.get(name, []) if len(s) == depth + 2]

    def key_names(self, name: str) -> list[str]:
        found = self.parts.get(name)
        return [] if not found else [p.split("=", 1)[0] for p in found[0][0][1:-1] if "=" in p]

    def dataset(self, name: str, keys: list[str], schema: pa.Schema | None) -> pads.Dataset:
        """An Arrow dataset of one table's parts: sizes known (no HEAD per file), keys from the paths."""
        fs = self.lake.arrow_fs()
        files = self.files(name, len(keys))
        paths = [f"{self.lake.bucket}/{self.lake.key(*segments)}" for segments, _ in files]
        if schema is None:  # a table no step declared: its first file's columns
            schema = pq.read_schema(paths[0], filesystem=fs)
        types = {k: ARROW_KEY_TYPES.get(k, pa.string()) for k in keys}
        full = pa.schema([pa.field(k, types[k]) for k in keys] + [f for f in schema if f.name not in types])
        fmt = pads.ParquetFileFormat()
        fragments = []
        for path, (segments, size) in zip(paths, files, strict=True):
            values = dict(p.split("=", 1) for p in segments[1:-1])
            expression = None
            for k in keys:
                term = pads.field(k) == pa.scalar(values[k]).cast(types[k])
                expression = term if expression is None else expression & term
            fragments.append(fmt.make_fragment(path, fs, partition_expression=expression, file_size=size))
        return pads.FileSystemDataset(fragments, full, fmt, fs)


def _raw_view_sql(lake: Path, name: str, keys: list[str], columns: list[str] | None) -> str:
    hive_types = ", ".join(f"{_quote(k)}: {_quote(DUCKDB_KEY_TYPES.get(k, 'VARCHAR'))}" for k in keys)
    source = (
        f"read_parquet({_quote(_files_glob(lake / name, len(keys)))}, hive_partitioning = true, "
        f"hive_types = {{{hive_types}}}, union_by_name = true)"
    )
    select = (
        ", ".join(_ident(c) for c in [*keys, *columns])
        if columns
        else (", ".join(_ident(k) for k in keys) + ", * EXCLUDE (" + ", ".join(_ident(k) for k in keys) + ")")
    )
    return f"SELECT {select} FROM {source}"


READING_STATEMENTS = frozenset({duckdb.StatementType.SELECT, duckdb.StatementType.EXPLAIN})


class DamagedPartError(BadInputError):
    """A part of the lake DuckDB cannot read: the file is named, the lake is not touched."""


class WritingQueryError(BadInputError):
    """A query that would write, attach, install or reconfigure: refused before it runs."""


def connect(lake: str | Lake) -> duckdb.DuckDBPyConnection:
    """An in-memory, locked DuckDB connection with one view per lake table (empty, typed, if it has no files).

    ``DamagedPartError`` where a part cannot be read while the views are made.
    """
    lake = as_lake(lake)
    try:
        con = _connect_object_store(lake) if isinstance(lake, S3Lake) else _connect_folder(lake)
    except duckdb.Error as exc:
        raise _damaged(exc, lake) from None
    lock(con, lake)
    return con


def lock(con: duckdb.DuckDBPyConnection, lake: Lake) -> None:
    """No file outside the lake, no extension, no change of configuration from here on."""
    root = lake.url if isinstance(lake, S3Lake) else str(lake)
    con.execute(f"SET allowed_directories = [{_quote(root.rstrip('/') + '/')}]")
    con.execute("SET enable_external_access = false")
    con.execute("SET autoinstall_known_extensions = false")
    con.execute("SET autoload_known_extensions = false")
    con.execute("SET lock_configuration = true")


def read_only(con: duckdb.DuckDBPyConnection, sql: str) -> duckdb.DuckDBPyRelation | None:
    """The last statement's result; ``WritingQueryError`` if any statement is not a reading one."""
    statements = con.extract_statements(sql)
    refused = [s for s in statements if s.type not in READING_STATEMENTS]
    if refused:
        kind = str(refused[0].type).rsplit(".", 1)[-1]
        raise WritingQueryError(
            f"the query contains a {kind} statement; `tirelake query` only reads the lake "
            "(SELECT, WITH, DESCRIBE, SHOW, SUMMARIZE, EXPLAIN)"
        )
    return con.sql(sql) if statements else None


def _damaged(exc: duckdb.Error, lake: Lake) -> BadInputError:
    first = first_line(exc)
    path = next((w.strip("'\"") for w in first.split() if PART_FILE in w), None)
    if path is None:
        return BadInputError(f"the lake {lake} cannot be read: {first}")
    return DamagedPartError(
        f"the lake's part {path} cannot be read ({first}); re-ingest its run from the campaign "
        "folder (`tirelake ingest CAMPAIGN_DIR --lake …`) or remove it"
    )


def _connect_folder(lake: Path) -> duckdb.DuckDBPyConnection:
    con = duckdb.connect(":memory:")
    declared: dict[str, TableSpec] = dict(TABLES)
    for name, spec in declared.items():
        raw = f"{name}_all"
        if _has_files(lake / name, len(spec.keys)):
            con.execute(
                f"CREATE VIEW {_ident(raw)} AS "
                f"{_raw_view_sql(lake, name, list(spec.keys), spec.schema.names)}"
            )
        else:
            con.register(f"_empty_{name}", spec.full_schema.empty_table())
            con.execute(f"CREATE VIEW {_ident(raw)} AS SELECT * FROM {_ident('_empty_' + name)}")
    _committed_views(con, declared)
    # tables a later step writes without declaring them here
    if lake.is_dir():
        for folder in sorted(p for p in lake.iterdir() if p.is_dir() and not p.name.startswith((".", "_"))):
            if folder.name in declared:
                continue
            keys = _key_depth(folder)
            if keys and _has_files(folder, len(keys)):
                con.execute(
                    f"CREATE VIEW {_ident(folder.name)} AS {_raw_view_sql(lake, folder.name, keys, None)}"
                )
    _runs_with_features(con)
    return con


def _connect_object_store(lake: S3Lake) -> duckdb.DuckDBPyConnection:
    """``connect`` for an ``s3://`` lake: the same views, over Arrow datasets of the listed parts."""
    listing = _Listing(lake)
    con = duckdb.connect(
        ":memory:", config={"autoinstall_known_extensions": False, "autoload_known_extensions": False}
    )
    con.register_filesystem(lake.fsspec())  # ad-hoc read_parquet('s3://…') in a query
    declared: dict[str, TableSpec] = dict(TABLES)
    for name, spec in declared.items():
        raw = f"{name}_all"
        if listing.files(name, len(spec.keys)):
            con.register(f"_arrow_{name}", listing.dataset(name, list(spec.keys), spec.schema))
            columns = ", ".join(_ident(c) for c in [*spec.keys, *spec.schema.names])
            con.execute(f"CREATE VIEW {_ident(raw)} AS SELECT {columns} FROM {_ident('_arrow_' + name)}")
        else:
            con.register(f"_empty_{name}", spec.full_schema.empty_table())
            con.execute(f"CREATE VIEW {_ident(raw)} AS SELECT * FROM {_ident('_empty_' + name)}")
    _committed_views(con, declared)
    for name in sorted(listing.parts):
        keys = listing.key_names(name)
        if name not in declared and keys and listing.files(name, len(keys)):
            con.register(f"_arrow_{name}", listing.dataset(name, keys, None))
            con.execute(f"CREATE VIEW {_ident(name)} AS SELECT * FROM {_ident('_arrow_' + name)}")
    _runs_with_features(con)
    return con


def _committed_views(con: duckdb.DuckDBPyConnection, declared: dict[str, TableSpec]) -> None:
    """Each declared table's view over its committed partitions (the runs table's statuses)."""
    for name, spec in declared.items():
        raw = f"{name}_all"
        if spec.visible_statuses is None:
            con.execute(f"CREATE VIEW {_ident(name)} AS SELECT * FROM {_ident(raw)}")
            continue
        keys = ", ".join(_ident(k) for k in spec.keys)
        statuses = ", ".join(_quote(s) for s in spec.visible_statuses)
        con.execute(
            f"CREATE VIEW {_ident(name)} AS SELECT t.* FROM {_ident(raw)} AS t SEMI JOIN "
            f"(SELECT {keys} FROM {_ident(RUNS.name + '_all')} WHERE status IN ({statuses})) AS c "
            f"USING ({keys})"
        )


def _runs_with_features(con: duckdb.DuckDBPyConnection) -> None:
    """Once the lake holds revolutions, ``runs`` also says what featurize made of each run.

    Three columns are added: ``revolutions`` and ``usable_revolutions`` (counts), and
    ``patch_doubt``, featurize's sentence on why the run's contact patch as a whole cannot be
    trusted (null when it can, or before the run was featurized). The ingest's ``runs`` table is
    not changed: featurize's verdict lives in its own table and is joined here.
    """
    if "revolutions" not in views(con) or not con.execute("SELECT 1 FROM revolutions LIMIT 1").fetchall():
        return  # not featurized yet: ``runs`` is the ingest's table as it is
    columns = {row[0] for row in con.execute("DESCRIBE revolutions").fetchall()}
    if not {"campaign", "day", "run", "usable"} <= columns:
        return
    doubt = "any_value(run_patch_problem)" if "run_patch_problem" in columns else "CAST(NULL AS VARCHAR)"
    con.execute(
        "CREATE OR REPLACE VIEW runs AS SELECT r.*, f.revolutions, f.usable_revolutions, f.patch_doubt "
        "FROM runs_all AS r LEFT JOIN (SELECT campaign, day, run, count(*) AS revolutions, "
        f"count(*) FILTER (WHERE usable) AS usable_revolutions, {doubt} AS patch_doubt "
        "FROM revolutions GROUP BY campaign, day, run) AS f USING (campaign, day, run)"
    )


def views(con: duckdb.DuckDBPyConnection) -> list[str]:
    rows = con.execute(
        "SELECT view_name FROM duckdb_views() WHERE NOT internal ORDER BY view_name"
    ).fetchall()
    return [r[0] for r in rows if not r[0].startswith("_")]
