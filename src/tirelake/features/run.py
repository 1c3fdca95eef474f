"""The features of one run: raw arrays in, the run's ``revolutions`` rows out.

``featurize_run`` is what the featurize step (``tirelake.steps.featurize``, which reads the lake
and writes the result) calls for every run. It composes the hot
path (``extract.locate_patches``) with the labels (``labels``) and the quality flags, and builds
the table's rows (``table``). It is pure: arrays and values in, a polars frame out.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import polars as pl

from tirelake.features.extract import FeatureError, Patches, locate_patches
from tirelake.features.inputs import RunForces, RunInfo, RunSignals
from tirelake.features.installation import calibration_row
from tirelake.features.labels import interval_means, load_setpoint
from tirelake.features.medians import nan_median
from tirelake.features.params import FeatureParams
from tirelake.features.patch import doubt_names, problem_names
from tirelake.features.revolutions import irregular_names
from tirelake.features.table import FLAG_COLUMNS, polars_schema, window_series
from tirelake.lake.schemas import Q_DROPOUT, Q_NAN, Q_SATURATED, Q_SPIKE

# Flat-Trac channel -> revolutions column, averaged over each window's time span.
_AVERAGED = {
    "fx_n": "fx_n",
    "fy_n": "fy_n",
    "fz_n": "fz_n",
    "pressure_kpa": "pressure_kpa",
    "slip_angle_deg": "slip_angle_deg",
    "torque_nm": "torque_nm",
    "speed_kph": "belt_speed_kph",
}


@dataclass
class RunFeatures:
    """A run's revolutions and what the report says about them."""

    frame: pl.DataFrame
    flag_counts: dict[str, int] = field(default_factory=dict)
    reasons: dict[str, int] = field(default_factory=dict)  # irregular and patch-problem causes
    seconds: float = 0.0
    daq_samples: int = 0
    run_problem: str = ""  # why the run's patch as a whole is not trusted (empty: it is)
    calibration: dict[str, object] = field(default_factory=dict)  # its sensor_calibration row

    @property
    def revolutions(self) -> int:
        return self.frame.height

    @property
    def usable(self) -> int:
        return int(self.frame["usable"].sum()) if self.frame.height else 0


def _names(bits: np.ndarray, namer: object) -> list[str | None]:
    """Comma-joined cause names per row (None where no bit is set), one lookup per distinct value."""
    table = {int(b): (", ".join(namer(int(b))) or None) for b in np.unique(bits)}  # type: ignore[operator]
    return [table[int(b)] for b in bits]


def _patch_names(bits: int) -> list[str]:
    """Why a patch was not found (the low byte) or is doubtful (the high byte)."""
    return problem_names(bits & 0xFF) + doubt_names(bits >> 8)


def _labels(patches: Patches, forces: RunForces | None, fs: float) -> dict[str, np.ndarray]:
    rows = patches.size
    out = {column: np.full(rows, np.nan) for column in _AVERAGED.values()}
    if forces is None or rows == 0:
        return out
    found = patches.found
    if not found.any():
        return out
    channels = list(_AVERAGED)
    values = np.column_stack([np.asarray(forces.channels[c], dtype=np.float64) for c in channels])
    means = interval_means(forces.t_s, values, patches.a_sample[found] / fs, patches.e_sample[found] / fs)
    for k, channel in enumerate(channels):
        out[_AVERAGED[channel]][found] = means[:, k]
    return out


def featurize_run(
    signals: RunSignals,
    forces: RunForces | None,
    info: RunInfo,
    params: FeatureParams | None = None,
    workers: int | None = None,
) -> RunFeatures:
    """The run's revolutions as rows of the ``revolutions`` table (keys first), flags and all.

    ``forces`` is None for a run the ingest could not label (its clocks could not be aligned):
    its revolutions are kept, unlabelled. Raises ``FeatureError`` naming the run when no
    revolution can be computed at all.
    """
    params = params or FeatureParams()
    started = time.perf_counter()
    try:
        patches = locate_patches(signals, params, workers)
    except FeatureError as exc:
        raise FeatureError(f"{info.label}: {exc}") from None
    fs = float(signals.sample_rate_hz)
    rows = patches.size
    found = patches.found
    labels = _labels(patches, forces, fs)
    labelled = found & np.isfinite(labels["fx_n"]) & np.isfinite(labels["fy_n"]) & np.isfinite(labels["fz_n"])
    flags = {
        "flag_incomplete": ~patches.complete,
        "flag_irregular": patches.irregular != 0,
        "flag_patch_not_found": ~found,
        "flag_patch_doubtful": patches.doubt != 0,
        "flag_clipped": (patches.sample_bits & Q_SATURATED) != 0,
        "flag_dropout": (patches.sample_bits & (Q_DROPOUT | Q_SPIKE)) != 0,
        "flag_nan": (patches.sample_bits & Q_NAN) != 0,
        "flag_unlabelled": found & ~labelled,
    }
    usable = ~np.any(np.stack([flags[c] for c in FLAG_COLUMNS]), axis=0) if rows else np.zeros(0, bool)
    radius = float(info.unloaded_radius_m)
    speed_kph = patches.omega_rad_s * radius * 3.6 if math.isfinite(radius) else np.full(rows, np.nan)
    fz = labels["fz_n"]
    columns: dict[str, object] = {
        "campaign": pl.Series("campaign", [info.campaign] * rows, dtype=pl.String),
        "day": pl.Series("day", [info.day] * rows, dtype=pl.Date),
        "run": pl.Series("run", [info.run] * rows, dtype=pl.String),
        "revolution": pl.Series("revolution", patches.revolution, dtype=pl.Int32),
        "t_center_s": patches.c_sample / fs,
        "b_deg": patches.b_deg,
        "c_deg": patches.c_deg,
        "d_deg": patches.d_deg,
        "patch_angle_deg": patches.d_deg - patches.b_deg,
        "speed_kph": speed_kph,
        "omega_rad_s": patches.omega_rad_s,
        "maneuver": pl.Series("maneuver", [info.maneuver] * rows, dtype=pl.String),
        "profile": pl.Series("profile", [info.profile] * rows, dtype=pl.String),
        "pressure_kpa": labels["pressure_kpa"],
        "slip_angle_deg": labels["slip_angle_deg"],
        "torque_nm": labels["torque_nm"],
        "belt_speed_kph": labels["belt_speed_kph"],
        "load_setpoint_n": load_setpoint(info.load_n, fz),
        "ax_win": window_series("ax_win", patches.windows[0], found),
        "ay_win": window_series("ay_win", patches.windows[1], found),
        "az_win": window_series("az_win", patches.windows[2], found),
        "fx_n": np.where(labelled, labels["fx_n"], np.nan),
        "fy_n": np.where(labelled, labels["fy_n"], np.nan),
        "fz_n": np.where(labelled, fz, np.nan),
        **flags,
        "usable": usable,
        "c_sample": patches.c_sample,
        "t_a_s": patches.a_sample / fs,
        "t_e_s": patches.e_sample / fs,
        "ax_b_g": patches.b_value,
        "ax_d_g": patches.d_value,
        "irregular_reason": pl.Series(
            "irregular_reason", _names(patches.irregular, irregular_names), dtype=pl.String
        ),
        "patch_problem": pl.Series(
            "patch_problem",
            _names(patches.problem | (patches.doubt.astype(np.uint16) << 8), _patch_names),
            dtype=pl.String,
        ),
        "witness_gap_deg": patches.witness_gap_deg,
        "run_patch_problem": pl.Series(
            "run_patch_problem", [patches.run_problem or None] * rows, dtype=pl.String
        ),
    }
    schema = polars_schema(params.n_points)
    series = []
    for name, dtype in schema.items():
        value = columns[name]
        if isinstance(value, pl.Series):
            series.append(value.alias(name).cast(dtype))
        else:
            series.append(pl.Series(name, value, dtype=dtype, nan_to_null=dtype == pl.Float64))
    frame = pl.DataFrame(series)
    flag_counts = {name: int(np.count_nonzero(flags[name])) for name in FLAG_COLUMNS}
    flag_counts["usable"] = int(np.count_nonzero(usable))
    reasons: Counter[str] = Counter()
    for bits, namer in (
        (patches.irregular, irregular_names),
        (patches.problem, problem_names),
        (patches.doubt, doubt_names),
    ):
        values, counts = np.unique(bits[bits != 0], return_counts=True)
        for value, count in zip(values, counts, strict=True):
            for name in namer(int(value)):
                reasons[name] += int(count)
    centre = patches.c_deg[np.isfinite(patches.c_deg)]
    return RunFeatures(
        frame,
        flag_counts,
        dict(reasons),
        time.perf_counter() - started,
        signals.n_samples,
        patches.run_problem,
        calibration_row(
            patches.calibration, patches.corrected, nan_median(centre) if centre.size else math.nan, math.nan
        ),
    )


__all__ = ["RunFeatures", "featurize_run"]
