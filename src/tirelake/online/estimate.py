"""What the streaming estimator emits per revolution, and the table those records make.

One ``RevolutionEstimate`` per contact-patch passage: when (the DAQ-clock time of the patch
centre C, and of the sample that completed its data), which revolution, how fast, the three
forces, and the same quality flags as the batch ``revolutions`` table (docs/features.md) with
their reasons. A flagged revolution carries NaN forces unless the estimator was asked to
estimate flagged revolutions too: a consumer that ignores the flags still never reads a wrong
number. ``estimates_frame`` turns the records into a polars frame (the CLI's Parquet or CSV).

How far to trust each force (``online.trust``): its 90 % interval ``fx_lo_n``, ``fx_hi_n`` … (NaN
where the force is), the domain score of the windows its model read ``fx_domain_score`` … (≈ 1
typical) and ``fx_out_of_domain`` …, with ``out_of_domain`` for any force. Out of domain is not a
quality flag: the revolution stays usable and its estimate is given; its interval promises nothing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import polars as pl

from tirelake.features.table import FLAG_COLUMNS
from tirelake.features.table import FLAG_MEANING as TABLE_FLAG_MEANING
from tirelake.online.trust import NO_TRUST, ForceTrust

FORCE_COLUMNS: dict[str, str] = {"Fx": "fx_n", "Fy": "fy_n", "Fz": "fz_n"}
PREFIXES: dict[str, str] = {"Fx": "fx", "Fy": "fy", "Fz": "fz"}
INTERVAL_COLUMNS: dict[str, tuple[str, str]] = {f: (f"{p}_lo_n", f"{p}_hi_n") for f, p in PREFIXES.items()}
DOMAIN_SCORE_COLUMNS: dict[str, str] = {f: f"{p}_domain_score" for f, p in PREFIXES.items()}
OUT_OF_DOMAIN_COLUMNS: dict[str, str] = {f: f"{p}_out_of_domain" for f, p in PREFIXES.items()}
# the interval and domain columns, in the table's order (after the forces)
TRUST_COLUMNS = (
    *(c for pair in INTERVAL_COLUMNS.values() for c in pair),
    *DOMAIN_SCORE_COLUMNS.values(),
    *OUT_OF_DOMAIN_COLUMNS.values(),
    "out_of_domain",
)
# the batch table's flags, except "unlabelled" (a stream has no labels), and one of its own
ESTIMATE_FLAGS = (*(f for f in FLAG_COLUMNS if f != "flag_unlabelled"), "flag_no_estimate")
FLAG_MEANING = {
    **{f: TABLE_FLAG_MEANING[f] for f in ESTIMATE_FLAGS if f in TABLE_FLAG_MEANING},
    "flag_incomplete": "before the first index pulse, or the segment reaches past the stream's ends",
    "flag_no_estimate": "a model could not estimate (e.g. the RNN's history of usable revolutions is short)",
}


@dataclass
class RevolutionEstimate:
    """One revolution's forces from the stream, with everything needed to trust them or not."""

    revolution: int
    t_center_s: float  # DAQ-clock time of C (of the coarse centre when the patch was not found)
    t_ready_s: float  # DAQ-clock time of the sample that completed the window and its look-ahead
    speed_kph: float  # encoder speed at the patch × the unloaded radius (NaN without a radius)
    omega_rad_s: float
    forces: dict[str, float]  # "Fx", "Fy", "Fz" -> N (lake signs: SAE axes, Fz > 0 under load)
    flags: dict[str, bool]
    reason: str | None
    b_deg: float = math.nan
    c_deg: float = math.nan
    d_deg: float = math.nan
    c_sample: float = math.nan
    t_a_s: float = math.nan  # the window's time span A–E (where labels are averaged)
    t_e_s: float = math.nan
    windows: np.ndarray | None = field(default=None, repr=False)  # (3, n_points): ax, ay, az in g
    trust: dict[str, ForceTrust] = field(default_factory=dict)  # per force: interval and domain check

    @property
    def usable(self) -> bool:
        return not any(self.flags.values())

    @property
    def out_of_domain(self) -> bool:
        """Some force's model reads windows unlike its training set (the estimate is still given)."""
        return any(t.out_of_domain for t in self.trust.values())

    @property
    def latency_s(self) -> float:
        """Data time from the patch centre to the sample that made the estimate possible."""
        return self.t_ready_s - self.t_center_s

    def row(self) -> dict[str, object]:
        out: dict[str, object] = {
            "revolution": self.revolution,
            "t_center_s": self.t_center_s,
            "t_ready_s": self.t_ready_s,
            "speed_kph": self.speed_kph,
            "omega_rad_s": self.omega_rad_s,
        }
        for force, column in FORCE_COLUMNS.items():
            out[column] = self.forces.get(force, math.nan)
        checks = {force: self.trust.get(force, NO_TRUST) for force in FORCE_COLUMNS}
        for force, (lo, hi) in INTERVAL_COLUMNS.items():
            out[lo], out[hi] = checks[force].lo_n, checks[force].hi_n
        out |= {DOMAIN_SCORE_COLUMNS[f]: t.domain_score for f, t in checks.items()}
        out |= {OUT_OF_DOMAIN_COLUMNS[f]: t.out_of_domain for f, t in checks.items()}
        out["out_of_domain"] = self.out_of_domain
        out |= {name: self.flags.get(name, False) for name in ESTIMATE_FLAGS}
        out["usable"] = self.usable
        out |= {
            "reason": self.reason,
            "b_deg": self.b_deg,
            "c_deg": self.c_deg,
            "d_deg": self.d_deg,
            "c_sample": self.c_sample,
            "t_a_s": self.t_a_s,
            "t_e_s": self.t_e_s,
        }
        return out


def frame_schema() -> dict[str, pl.DataType]:
    floats = ("t_center_s", "t_ready_s", "speed_kph", "omega_rad_s", *FORCE_COLUMNS.values())
    schema: dict[str, pl.DataType] = {"revolution": pl.Int32()}
    schema |= {name: pl.Float64() for name in floats}
    schema |= {c: pl.Float64() if c.endswith(("_n", "_score")) else pl.Boolean() for c in TRUST_COLUMNS}
    schema |= {name: pl.Boolean() for name in (*ESTIMATE_FLAGS, "usable")}
    schema["reason"] = pl.String()
    schema |= {name: pl.Float64() for name in ("b_deg", "c_deg", "d_deg", "c_sample", "t_a_s", "t_e_s")}
    return schema


def estimates_frame(estimates: Sequence[RevolutionEstimate], windows: bool = False) -> pl.DataFrame:
    """The estimates as a table, one row per revolution (NaN forces become null).

    ``windows=True`` adds the ``ax_win``, ``ay_win``, ``az_win`` columns of the revolutions table
    (fixed-size float32 arrays), e.g. to train on windows filtered the online way.
    """
    schema = frame_schema()
    columns = {name: [e.row()[name] for e in estimates] for name in schema} if estimates else {}
    frame = pl.DataFrame(
        {name: pl.Series(name, columns.get(name, []), dtype=dtype) for name, dtype in schema.items()}
    )
    frame = frame.with_columns(pl.col(pl.Float64).fill_nan(None))
    if windows:
        n = next((e.windows.shape[1] for e in estimates if e.windows is not None), 0)
        for k, name in enumerate(("ax_win", "ay_win", "az_win")):
            values = np.full((len(estimates), n), np.nan, dtype=np.float32)
            for i, e in enumerate(estimates):
                if e.windows is not None:
                    values[i] = e.windows[k]
            series = pl.Series(name, values, dtype=pl.Array(pl.Float32, n))
            found = pl.Series([not f for f in frame["flag_patch_not_found"]])
            frame = frame.with_columns(pl.when(found).then(series).otherwise(None).alias(name))
    return frame


__all__ = [
    "DOMAIN_SCORE_COLUMNS",
    "ESTIMATE_FLAGS",
    "FLAG_MEANING",
    "FORCE_COLUMNS",
    "INTERVAL_COLUMNS",
    "OUT_OF_DOMAIN_COLUMNS",
    "TRUST_COLUMNS",
    "RevolutionEstimate",
    "estimates_frame",
    "frame_schema",
]
