"""The ``revolutions`` table: its declaration (docs/dev/revolutions-table.md) and how a run's rows are built.

Declared once here and registered with the lake (``lake.schemas.register_table``) on import, so
``lake.scan.scan_table("revolutions")``, the DuckDB catalog and ``lake.store.write_part`` all
know it. The windows are fixed-size arrays whose length depends on ``window_deg`` / ``step_deg``
(71 for the paper): ``register_revolutions(n_points)`` re-declares the table for another length.

Columns beyond the contract (documented in docs/features.md): ``c_sample`` (fractional DAQ sample
of C), ``t_a_s`` / ``t_e_s`` (the window's time span, over which the labels are averaged),
``ax_b_g`` / ``ax_d_g`` (the low-passed circumferential peaks at B and D), ``irregular_reason``
and ``patch_problem`` (why a revolution is irregular, or its patch not found or doubtful),
``witness_gap_deg`` (C minus the radial dip's midpoint) and ``run_patch_problem`` (why the run's
patch as a whole is not trusted; null when it is).
"""

from __future__ import annotations

import numpy as np
import polars as pl
import pyarrow as pa

from tirelake.lake.schemas import INGESTED, KEY_RUN, UNLABELLED, TableSpec, register_table, table_spec

TABLE = "revolutions"
DEFAULT_POINTS = 71
WINDOW_COLUMNS = ("ax_win", "ay_win", "az_win")
FLAG_COLUMNS = (
    "flag_incomplete",
    "flag_irregular",
    "flag_patch_not_found",
    "flag_patch_doubtful",
    "flag_clipped",
    "flag_dropout",
    "flag_nan",
    "flag_unlabelled",
)
FLAG_MEANING = {
    "flag_incomplete": "first or last revolution of the run, or its segment reaches past the recording",
    "flag_irregular": "missing or extra index pulse, encoder counts or glitch, speed jump",
    "flag_patch_not_found": "no radial dip, no clear x extremes at its edges, implausible span, or off phase",
    "flag_patch_doubtful": "x-peak and radial-dip centres disagree by > 1°, or the run's patch is doubtful",
    "flag_clipped": "a sample near the window at the sensor's range",
    "flag_dropout": "a slip-ring dropout (zeros on all axes) or spike near the window",
    "flag_nan": "a missing (NaN) sample near the window",
    "flag_unlabelled": "run not labelled, or the window outside the Flat-Trac's recording",
}

F64, F32, I32, STR, BOOL = pa.float64(), pa.float32(), pa.int32(), pa.string(), pa.bool_()


def _fields(n_points: int) -> list[pa.Field]:
    window = pa.list_(pa.field("item", F32), n_points)
    return [
        pa.field("revolution", I32, nullable=False),
        pa.field("t_center_s", F64),
        pa.field("b_deg", F64),
        pa.field("c_deg", F64),
        pa.field("d_deg", F64),
        pa.field("patch_angle_deg", F64),
        pa.field("speed_kph", F64),
        pa.field("omega_rad_s", F64),
        pa.field("maneuver", STR),
        pa.field("profile", STR),
        pa.field("pressure_kpa", F64),
        pa.field("slip_angle_deg", F64),
        pa.field("torque_nm", F64),
        pa.field("belt_speed_kph", F64),
        pa.field("load_setpoint_n", F64),
        pa.field("ax_win", window),
        pa.field("ay_win", window),
        pa.field("az_win", window),
        pa.field("fx_n", F64),
        pa.field("fy_n", F64),
        pa.field("fz_n", F64),
        *(pa.field(name, BOOL, nullable=False) for name in FLAG_COLUMNS),
        pa.field("usable", BOOL, nullable=False),
        # beyond the contract
        pa.field("c_sample", F64),
        pa.field("t_a_s", F64),
        pa.field("t_e_s", F64),
        pa.field("ax_b_g", F64),
        pa.field("ax_d_g", F64),
        pa.field("irregular_reason", STR),
        pa.field("patch_problem", STR),
        pa.field("witness_gap_deg", F64),
        pa.field("run_patch_problem", STR),
    ]


def revolutions_spec(n_points: int = DEFAULT_POINTS) -> TableSpec:
    return TableSpec(
        name=TABLE,
        keys=KEY_RUN,
        schema=pa.schema(_fields(n_points)),
        doc="One row per tire revolution: keys, conditions, the ax/ay/az windows on the encoder angle, "
        "the Fx/Fy/Fz labels and the quality flags (written by featurize).",
        visible_statuses=(INGESTED, UNLABELLED),
        row_group_size=1 << 16,
    )


def register_revolutions(n_points: int = DEFAULT_POINTS) -> TableSpec:
    """Declare (or re-declare, for another window length) the revolutions table to the lake."""
    spec = revolutions_spec(n_points)
    register_table(spec)
    return spec


def window_points(spec: TableSpec | None = None) -> int:
    spec = spec or table_spec(TABLE)
    return int(spec.schema.field("ax_win").type.list_size)


def polars_schema(n_points: int = DEFAULT_POINTS) -> pl.Schema:
    """The table's columns as polars types, keys first (what ``featurize_run`` returns)."""
    spec = revolutions_spec(n_points)
    return pl.from_arrow(spec.full_schema.empty_table()).schema  # type: ignore[union-attr]


def to_arrow(frame: pl.DataFrame) -> pa.Table:
    """A run's frame as the table's file columns (keys dropped: they live in the folder names)."""
    n_points = frame.schema["ax_win"].size if "ax_win" in frame.columns else DEFAULT_POINTS  # type: ignore[union-attr]
    spec = revolutions_spec(int(n_points))
    files = frame.select(spec.schema.names).to_arrow()
    return files.cast(spec.schema)


def window_series(name: str, values: np.ndarray, present: np.ndarray) -> pl.Series:
    """A fixed-size array column from (rows × points) float32, null where ``present`` is False."""
    n_points = values.shape[1]
    series = pl.Series(
        name, np.ascontiguousarray(values, dtype=np.float32), dtype=pl.Array(pl.Float32, n_points)
    )
    if present.all():
        return series
    return pl.select(pl.when(pl.Series(present)).then(series).otherwise(None).alias(name)).to_series()


register_revolutions(DEFAULT_POINTS)

__all__ = [
    "DEFAULT_POINTS",
    "FLAG_COLUMNS",
    "FLAG_MEANING",
    "TABLE",
    "WINDOW_COLUMNS",
    "polars_schema",
    "register_revolutions",
    "revolutions_spec",
    "to_arrow",
    "window_points",
    "window_series",
]
