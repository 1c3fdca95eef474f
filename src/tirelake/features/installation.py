"""The sensor's installation over a campaign: each run's calibration as a lake row, and when it changed.

``sensor_calibration`` holds one row per run (written by featurize beside the run's revolutions):
what ``features.calibration`` estimated — apparent tilt, the radial leaks, the radial gain, the
offsets, each with its jackknife uncertainty — whether the windows were corrected with it, and
which installation the run belongs to.

An installation is a stretch of consecutive runs with one gluing. Re-gluing the sensor (every
test day on our rig, sometimes mid-day) gives it a new tilt and a new place against the encoder's
zero, so the run's signature — the radial→lateral and radial→circumferential leaks and the patch
centre's angle after the index — jumps. ``assign_installations`` walks the runs in time order and
starts a new installation where the signature moves beyond what runs of one gluing differ by
(the estimates' uncertainty and a floor for what they share with the operating point: wind-up,
speed). A signature that creeps away from its installation's first run without any single jump
(a loosening glue joint, a tire losing pressure) is marked as drifting.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import polars as pl
import pyarrow as pa

from tirelake.features.calibration import SensorCalibration
from tirelake.lake.schemas import INGESTED, KEY_RUN, UNLABELLED, TableSpec, register_table

TABLE = "sensor_calibration"
F64, I32, STR, BOOL = pa.float64(), pa.int32(), pa.string(), pa.bool_()

_COLUMNS: list[tuple[str, pa.DataType, str]] = [
    ("start_time_s", F64, "the run's first DAQ sample, seconds after midnight of its day (time order)"),
    ("corrected", BOOL, "the run's windows were read from the corrected axes"),
    ("problem", STR, "why the calibration cannot be trusted (null: it can)"),
    ("samples", I32, "out-of-patch samples used"),
    ("revolutions", I32, "revolutions of the run"),
    ("patch_centre_deg", F64, "the patch centre's encoder angle after the index (sensor vs encoder zero)"),
    ("tilt_deg", F64, "apparent tilt: the radial direction's angle off the sensor's z axis"),
    ("tilt_sd_deg", F64, ""),
    ("leak_radial_to_lateral", F64, "matrix[y, z] / matrix[z, z]"),
    ("leak_radial_to_lateral_sd", F64, ""),
    ("leak_radial_to_circumferential", F64, "matrix[x, z] / matrix[z, z]"),
    ("leak_radial_to_circumferential_sd", F64, ""),
    ("gain_radial", F64, "the radial column's length (from ω²r with the campaign's liner radius)"),
    ("gain_radial_sd", F64, ""),
    ("gain_radial_gravity", F64, "the radial gain from the 1 g gravity swing alone (the independent check)"),
    ("gain_radial_gravity_sd", F64, ""),
    ("leak_circumferential_to_lateral", F64, "from the gravity swing; recorded, not corrected"),
    ("leak_circumferential_to_lateral_sd", F64, ""),
    ("gain_circumferential", F64, "from the gravity swing; recorded, not corrected"),
    ("offset_x_g", F64, "zero offsets"),
    ("offset_y_g", F64, ""),
    ("offset_z_g", F64, ""),
    ("offset_sd_g", F64, "the largest of the three offsets' uncertainties"),
    ("matrix", pa.list_(pa.field("item", F64), 9), "the correction's matrix, row-major: m = M·true + offset"),
    ("installation", I32, "1, 2, …: the campaign's gluings in time order"),
    ("installation_change", STR, "why a new installation starts at this run (null: same as the run before)"),
    ("drift", STR, "how the signature has moved since the installation's first run (null: it has not)"),
]

SPEC = TableSpec(
    name=TABLE,
    keys=KEY_RUN,
    schema=pa.schema([pa.field(name, kind) for name, kind, _ in _COLUMNS]),
    doc="One row per run: the sensor's self-calibration (tilt, leaks, gain, offsets and their "
    "uncertainty) and the installation the run belongs to (written by featurize).",
    visible_statuses=(INGESTED, UNLABELLED),
    statistics=False,
    row_group_size=1024,
)
COLUMN_MEANING = {name: meaning for name, _, meaning in _COLUMNS if meaning}


def register() -> TableSpec:
    """Declare the table to the lake (done on import too: a worker process that imports the
    featurize step must be able to write it)."""
    register_table(SPEC)
    return SPEC


register()


def _sd_angle(c: SensorCalibration) -> float:
    col, sd = c.matrix[:, 2], c.matrix_sd[:, 2]
    lateral = math.hypot(col[0], col[1])
    if lateral == 0:
        return float(math.degrees(math.hypot(sd[0], sd[1]) / abs(col[2])))
    d_lat = math.hypot(col[0] * sd[0], col[1] * sd[1]) / lateral
    return float(math.degrees(math.hypot(d_lat / abs(col[2]), lateral * sd[2] / col[2] ** 2)))


def calibration_row(
    calibration: SensorCalibration | None, corrected: bool, patch_centre_deg: float, start_time_s: float
) -> dict[str, object]:
    """The run's ``sensor_calibration`` row (the installation columns are filled in later)."""
    nan = math.nan
    row: dict[str, object] = {name: None for name, _, _ in _COLUMNS}
    row.update(corrected=corrected, patch_centre_deg=patch_centre_deg, start_time_s=start_time_s)
    if calibration is None:
        row.update(problem="no contact patch was located, so there is no out-of-patch signal to calibrate on")
        return row
    c = calibration
    circ = c.circumferential
    circ_leak, circ_leak_sd = c.circumferential_leak
    finite = bool(np.isfinite(c.matrix).all())
    row.update(
        problem=c.problem or None,
        samples=c.samples,
        revolutions=c.revolutions,
        tilt_deg=c.tilt_deg if finite else nan,
        tilt_sd_deg=_sd_angle(c) if finite else nan,
        leak_radial_to_lateral=c.leak(1, 2) if finite else nan,
        leak_radial_to_lateral_sd=c.leak_sd(1, 2) if finite else nan,
        leak_radial_to_circumferential=c.leak(0, 2) if finite else nan,
        leak_radial_to_circumferential_sd=c.leak_sd(0, 2) if finite else nan,
        gain_radial=c.radial_gain if finite else nan,
        gain_radial_sd=float(c.matrix_sd[2, 2]),
        gain_radial_gravity=c.radial_gain_gravity,
        gain_radial_gravity_sd=c.radial_gain_gravity_sd,
        leak_circumferential_to_lateral=circ_leak,
        leak_circumferential_to_lateral_sd=circ_leak_sd,
        gain_circumferential=float(abs(circ[0])),
        offset_x_g=float(c.offset_g[0]),
        offset_y_g=float(c.offset_g[1]),
        offset_z_g=float(c.offset_g[2]),
        offset_sd_g=float(np.nanmax(c.offset_sd_g)),
        matrix=[float(v) for v in c.matrix.reshape(-1)],
    )
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


@dataclass(frozen=True)
class Signature:
    """What one gluing fixes, and the floor below which runs of one gluing may differ."""

    column: str
    sd_column: str | None
    floor: float
    unit: str
    scale: float


SIGNATURE: tuple[Signature, ...] = (
    Signature("leak_radial_to_lateral", "leak_radial_to_lateral_sd", 0.015, "%", 100.0),
    Signature("leak_radial_to_circumferential", "leak_radial_to_circumferential_sd", 0.015, "%", 100.0),
    Signature("patch_centre_deg", None, 2.0, "°", 1.0),
)
SIGMAS = 4.0


def _moved(a: dict[str, object], b: dict[str, object]) -> list[str]:
    """The signature components that differ between two runs beyond one gluing's spread."""
    out = []
    for s in SIGNATURE:
        va, vb = a.get(s.column), b.get(s.column)
        if va is None or vb is None:
            continue
        delta = float(vb) - float(va)  # type: ignore[arg-type]
        if s.column == "patch_centre_deg":
            delta = (delta + 180.0) % 360.0 - 180.0
        sd = 0.0
        if s.sd_column:
            sa, sb = a.get(s.sd_column) or 0.0, b.get(s.sd_column) or 0.0
            sd = math.hypot(float(sa), float(sb))  # type: ignore[arg-type]
        if abs(delta) > max(SIGMAS * sd, s.floor):
            name, before, after = s.column.replace("_", " "), s.scale * float(va), s.scale * float(vb)  # type: ignore[arg-type]
            out.append(f"{name} {before:+.2f} → {after:+.2f}{s.unit}")
    return out


def assign_installations(rows: Sequence[dict[str, object]]) -> list[dict[str, object]]:
    """``rows`` (sensor_calibration rows with day, run, start_time_s) with the installation columns set.

    Runs whose calibration failed inherit the installation before them and are not compared.
    """
    ordered = sorted(rows, key=lambda r: (r["day"], r.get("start_time_s") or 0.0, r["run"]))
    out: list[dict[str, object]] = []
    installation, previous, first = 0, None, None
    for original in ordered:
        row = dict(original)
        change = drift = None
        usable = row.get("problem") is None and row.get("leak_radial_to_lateral") is not None
        if previous is None and usable:
            installation, first, change = installation + 1, row, "the campaign's first calibrated run"
        elif usable and previous is not None:
            moved = _moved(previous, row)
            if moved:
                installation, first = installation + 1, row
                change = f"the installation changed after run {previous['run']}: " + "; ".join(moved)
            elif first is not None and (crept := _moved(first, row)):
                drift = f"drifting since run {first['run']}: " + "; ".join(crept)
        row.update(installation=max(installation, 1), installation_change=change, drift=drift)
        if usable:
            previous = row
        out.append(row)
    return out


def installations_frame(frame: pl.DataFrame) -> pl.DataFrame:
    """A ``sensor_calibration`` frame (day, run, …) with its installation columns recomputed."""
    if frame.height == 0:
        return frame
    rows = assign_installations(frame.to_dicts())
    return pl.DataFrame(rows, schema=frame.schema).sort("day", "start_time_s", "run")


__all__ = [
    "COLUMN_MEANING",
    "SIGNATURE",
    "SPEC",
    "TABLE",
    "assign_installations",
    "calibration_row",
    "installations_frame",
    "register",
]
