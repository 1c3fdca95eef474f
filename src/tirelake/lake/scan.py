"""Reading the lake with polars: the helpers every later step (featurize, train, report) uses.

``scan_table`` returns a lazy frame with the partition keys first (campaign String, day Date, run
String: pinned, never inferred), then the table's declared columns, so predicate and projection
push-down prune folders and columns. By default it shows only *committed* partitions: a run's
``signals`` only once its ``runs`` row says ``ingested`` or ``unlabelled``, its ``forces`` only once
it says ``ingested``. A run being (re)written, or left half-written by a killed ingest, is
invisible.

``lake`` is a folder or an ``s3://`` lake (``lake.location``): polars reads object storage
natively, with the same globs and hive keys, given the lake's ``storage_options``.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable, Sequence
from pathlib import Path

import polars as pl

from tirelake.lake.location import Lake, S3Lake, as_lake, storage_options
from tirelake.lake.schemas import PART_FILE, POLARS_KEY_TYPES, RUNS, TableSpec, table_spec


def _object_glob(
    lake: S3Lake, spec: TableSpec, campaign: str | None, fixed: dict[str, str] | None = None
) -> str | None:
    """The same glob as ``_glob``, as an ``s3://`` URL, if at least one object matches it.

    ``fixed`` (a single day and run) narrows it to one partition: on object storage every listed
    and opened file is a request, and featurize reads one run at a time (measured on the smoke
    campaign against a local S3 server: 13 s for the featurize without it).
    """
    folder = [spec.name]
    for name in spec.keys:
        value = campaign if name == "campaign" else (fixed or {}).get(name)
        if value is None:
            break
        folder.append(f"{name}={value}")
    depth = len(spec.keys) - (len(folder) - 1)
    for key in lake.list_keys(*folder):
        parts = key.split("/")[len(folder) :]
        if len(parts) == depth + 1 and parts[-1] == PART_FILE:
            return lake.url_of(*folder, *(["*"] * depth), PART_FILE)
    return None


def _glob(lake: Path, spec: TableSpec, campaign: str | None) -> str | None:
    root = Path(lake) / spec.name
    if campaign is not None:
        root = root / f"campaign={campaign}"
    if not root.is_dir():
        return None
    depth = len(spec.keys) - (1 if campaign is not None else 0)
    pattern = "/".join(["*"] * depth + [PART_FILE]) if depth else PART_FILE
    if next(iter(root.glob(pattern)), None) is None:
        return None
    return str(root / pattern)


def _as_list(value: object | Iterable[object] | None) -> list[object] | None:
    if value is None:
        return None
    if isinstance(value, str | dt.date):
        return [value]
    return list(value)  # type: ignore[call-overload]


def scan_raw(
    lake: str | Lake, table: str, campaign: str | None = None, *, _fixed: dict[str, str] | None = None
) -> pl.LazyFrame:
    """Every file of a table, committed or not (for the ingest itself and for repairs)."""
    spec = table_spec(table)
    lake = as_lake(lake)
    if isinstance(lake, S3Lake):
        pattern = _object_glob(lake, spec, campaign, _fixed)
    else:
        pattern = _glob(lake, spec, campaign)
    if pattern is None:
        return pl.LazyFrame(schema=spec.polars_schema)
    keys = {k: POLARS_KEY_TYPES[k] for k in spec.keys}
    # Note: polars 2.2 ignores hive_schema's Date when try_parse_hive_dates=False; keep the default.
    frame = pl.scan_parquet(
        pattern,
        hive_partitioning=True,
        hive_schema=keys,
        missing_columns="insert",
        extra_columns="ignore",
        schema=spec.file_polars_schema,
        storage_options=storage_options(lake),
    )
    return frame.select([*spec.keys, *spec.schema.names])


def _filter(
    frame: pl.LazyFrame,
    spec: TableSpec,
    campaign: str | None,
    days: list[object] | None,
    runs: list[object] | None,
) -> pl.LazyFrame:
    if campaign is not None:
        frame = frame.filter(pl.col("campaign") == campaign)
    if days is not None and "day" in spec.keys:
        parsed = [d if isinstance(d, dt.date) else dt.date.fromisoformat(str(d)) for d in days]
        frame = frame.filter(pl.col("day").is_in(parsed))
    if runs is not None and "run" in spec.keys:
        frame = frame.filter(pl.col("run").is_in([str(r) for r in runs]))
    return frame


def committed_runs(
    lake: str | Lake,
    statuses: Sequence[str],
    campaign: str | None = None,
    *,
    _fixed: dict[str, str] | None = None,
) -> pl.LazyFrame:
    """Keys (campaign, day, run) of the runs whose commit record has one of ``statuses``."""
    runs = scan_raw(lake, RUNS.name, campaign, _fixed=_fixed)
    return runs.filter(pl.col("status").is_in(list(statuses))).select(RUNS.keys)


def scan_table(
    lake: str | Lake,
    table: str,
    *,
    campaign: str | None = None,
    days: object | Iterable[object] | None = None,
    runs: str | Iterable[str] | None = None,
    columns: Sequence[str] | None = None,
    committed: bool = True,
) -> pl.LazyFrame:
    """A lazy frame over one lake table, keys first.

    ``campaign``, ``days`` (dates or ISO strings) and ``runs`` prune partitions; ``columns`` picks
    the table's columns (the keys always come along). ``committed=False`` also shows partitions
    no commit record covers (debugging an interrupted ingest).
    """
    spec = table_spec(table)
    lake = as_lake(lake)
    fixed = _one_partition(lake, campaign, _as_list(days), _as_list(runs))
    frame = _filter(
        scan_raw(lake, table, campaign, _fixed=fixed), spec, campaign, _as_list(days), _as_list(runs)
    )
    if committed and spec.visible_statuses is not None:
        keys = _filter(
            committed_runs(lake, spec.visible_statuses, campaign, _fixed=fixed),
            RUNS,
            campaign,
            _as_list(days),
            _as_list(runs),
        )
        frame = frame.join(keys, on=list(spec.keys), how="semi")
    if columns is not None:
        unknown = [c for c in columns if c not in spec.schema.names and c not in spec.keys]
        if unknown:
            raise KeyError(f"table '{table}' has no column(s) {unknown}")
        frame = frame.select([*spec.keys, *[c for c in columns if c not in spec.keys]])
    return frame


def _one_partition(
    lake: Lake, campaign: str | None, days: list[object] | None, runs: list[object] | None
) -> dict[str, str] | None:
    """On object storage, the day and run of a scan of exactly one run (its glob then names it)."""
    if not isinstance(lake, S3Lake) or campaign is None or not days or not runs:
        return None
    if len(days) != 1 or len(runs) != 1:
        return None
    day = days[0] if isinstance(days[0], dt.date) else dt.date.fromisoformat(str(days[0]))
    return {"day": day.isoformat(), "run": str(runs[0])}


def read_campaign(lake: str | Lake, campaign: str) -> dict[str, object]:
    """The campaigns row of one campaign as a dict (liner radius, rates, counts per rev …).

    Later steps read these from the lake, never from constants: campaigns differ.
    """
    rows = scan_table(lake, "campaigns", campaign=campaign).collect().to_dicts()
    if not rows:
        raise LookupError(f"campaign {campaign} is not in the lake {lake}; ingest it first")
    return rows[0]
