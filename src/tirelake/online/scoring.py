"""Estimates against the Flat-Trac: labels per revolution, NRMS, and the measured-vs-estimated figure.

The labels are the batch pipeline's (``features.labels.interval_means``): the Flat-Trac channel,
already on the DAQ clock, averaged exactly over each window's time span A–E. NRMS is the product's
(``models.metrics``: sqrt(mean((F − F̂)²)) / max|F| × 100 %; the paper prints it without the mean and
the root), over the usable revolutions that have a label. A force that stays near zero over a run
(Fx in free rolling) has a tiny max|F| and so a large NRMS: read its RMSE instead.

With the models' intervals and domain checks (``online.trust``), each force's scores add, over the
same revolutions: ``coverage`` (the share whose measured force lies in [lo, hi]; the promise is
0.9 over runs like the training campaign's), ``width_mean_n`` and ``out_of_domain_share``
(``out_of_domain`` their count). NaN where the model has no interval / no domain check.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import polars as pl
from matplotlib.figure import Figure

from tirelake.features.inputs import RunForces
from tirelake.features.labels import interval_means
from tirelake.models.conformal import coverage_of
from tirelake.models.metrics import nrms, rmse
from tirelake.online.estimate import (
    DOMAIN_SCORE_COLUMNS,
    FORCE_COLUMNS,
    INTERVAL_COLUMNS,
    OUT_OF_DOMAIN_COLUMNS,
)

MEASURED_SUFFIX = "_measured"


def add_labels(frame: pl.DataFrame, forces: RunForces) -> pl.DataFrame:
    """``fx_n_measured`` … per revolution: the Flat-Trac's mean over the window's span (null if none)."""
    columns = list(FORCE_COLUMNS.values())
    t0 = frame["t_a_s"].fill_null(np.nan).to_numpy()
    t1 = frame["t_e_s"].fill_null(np.nan).to_numpy()
    values = np.column_stack([np.asarray(forces.channels[c], dtype=np.float64) for c in columns])
    means = np.full((frame.height, len(columns)), np.nan)
    ok = np.isfinite(t0) & np.isfinite(t1)
    if ok.any():
        means[ok] = interval_means(forces.t_s, values, t0[ok], t1[ok])
    return frame.with_columns(
        pl.Series(f"{c}{MEASURED_SUFFIX}", means[:, k], nan_to_null=True) for k, c in enumerate(columns)
    )


def score(frame: pl.DataFrame, forces: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """NRMS (%), RMSE (N), max|F| and the count, per force, over usable labelled revolutions."""
    out: dict[str, dict[str, float]] = {}
    for force in forces:
        column = FORCE_COLUMNS[force]
        rows = frame.filter(
            pl.col("usable")
            & pl.col(column).is_not_null()
            & pl.col(f"{column}{MEASURED_SUFFIX}").is_not_null()
        )
        if rows.height == 0:
            out[force] = {"nrms_pct": math.nan, "rmse_n": math.nan, "max_abs_n": math.nan, "revolutions": 0}
            out[force] |= {"coverage": math.nan, "width_mean_n": math.nan, "out_of_domain": 0}
            out[force]["out_of_domain_share"] = math.nan
            continue
        measured = rows[f"{column}{MEASURED_SUFFIX}"].to_numpy()
        estimated = rows[column].to_numpy()
        out[force] = {
            "nrms_pct": nrms(measured, estimated),
            "rmse_n": rmse(measured, estimated),
            "max_abs_n": float(np.max(np.abs(measured))),
            "revolutions": int(rows.height),
            **trust_scores(rows, force, measured),
        }
    return out


def trust_scores(rows: pl.DataFrame, force: str, measured: np.ndarray) -> dict[str, float]:
    """Coverage and mean width of the force's intervals (MAPIE's metrics, as the training step counts
    them: ``models.conformal.coverage_of``), and its out-of-domain count and share."""
    lo_column, hi_column = INTERVAL_COLUMNS[force]
    lo = rows[lo_column].fill_null(np.nan).to_numpy()
    hi = rows[hi_column].fill_null(np.nan).to_numpy()  # NaN: the model has no interval
    flagged = rows[OUT_OF_DOMAIN_COLUMNS[force]].to_numpy()
    checked = rows[DOMAIN_SCORE_COLUMNS[force]].is_not_null().to_numpy()
    coverage, width = coverage_of(measured, lo, hi) if np.isfinite(lo).all() else (math.nan, math.nan)
    return {
        "coverage": coverage,
        "width_mean_n": width,
        "out_of_domain": int(flagged.sum()),
        "out_of_domain_share": float(flagged.mean()) if checked.all() else math.nan,
    }


def measured_vs_estimated(frame: pl.DataFrame, scores: dict[str, dict[str, float]], title: str) -> Figure:
    """Per force: the run's measured force over time with the estimates, their 90 % interval (band) and
    the out-of-domain ones (orange crosses) on it, and the scatter."""
    forces = list(scores)
    fig, axes = plt.subplots(
        len(forces), 2, figsize=(11, 2.8 * len(forces)), squeeze=False, constrained_layout=True,
        gridspec_kw={"width_ratios": [3, 1]},
    )  # fmt: skip
    for row, force in enumerate(forces):
        column = FORCE_COLUMNS[force]
        measured = f"{column}{MEASURED_SUFFIX}"
        usable = frame.filter(pl.col("usable"))
        t = usable["t_center_s"].to_numpy()
        left, right = axes[row]
        left.plot(frame["t_center_s"], frame[measured], color="0.3", lw=1.0, label="Flat-Trac (window mean)")
        _interval_band(left, usable, force)
        left.plot(t, usable[column], ".", ms=3, color="C0", label="estimated (usable)")
        outside = usable.filter(pl.col(OUT_OF_DOMAIN_COLUMNS[force]))
        if outside.height:
            left.plot(
                outside["t_center_s"], outside[column], "x", ms=6, mew=1.4, color="C1",
                label=f"out of domain ({outside.height})",
            )  # fmt: skip
        flagged = frame.filter(~pl.col("usable"))
        if flagged.height:
            for x in flagged["t_center_s"].to_list():
                left.axvline(x, color="C3", alpha=0.15, lw=0.8)
        s = scores[force]
        trust = (
            f"; 90 % interval covers {s['coverage']:.0%}, ±{s['width_mean_n'] / 2:.0f} N"
            if math.isfinite(s.get("coverage", math.nan))
            else ""
        )
        left.set_title(
            f"{force}: NRMS {s['nrms_pct']:.2f} %, RMSE {s['rmse_n']:.0f} N over {s['revolutions']} "
            f"usable revolutions (red: flagged){trust}",
            fontsize=9,
        )
        left.set_xlabel("DAQ time [s]")
        left.set_ylabel(f"{force} [N]")
        left.grid(alpha=0.3)
        left.legend(fontsize=7, loc="best")
        both = usable.filter(pl.col(column).is_not_null() & pl.col(measured).is_not_null())
        if both.height:
            m, e = both[measured].to_numpy(), both[column].to_numpy()
            ood = both[OUT_OF_DOMAIN_COLUMNS[force]].to_numpy()
            right.scatter(m[~ood], e[~ood], s=6, alpha=0.6)
            if ood.any():
                right.scatter(m[ood], e[ood], s=20, marker="x", color="C1", label="out of domain")
                right.legend(fontsize=7, loc="best")
            lo, hi = float(min(m.min(), e.min())), float(max(m.max(), e.max()))
            right.plot([lo, hi], [lo, hi], color="0.3", lw=0.8)
        right.set_xlabel("measured [N]")
        right.set_ylabel("estimated [N]")
        right.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    return fig


def _interval_band(ax, usable: pl.DataFrame, force: str) -> None:
    """The 90 % interval of the usable revolutions' estimates as a band (none without intervals)."""
    lo_column, hi_column = INTERVAL_COLUMNS[force]
    band = usable.filter(pl.col(lo_column).is_not_null() & pl.col(hi_column).is_not_null())
    if band.height == 0:
        return
    ax.fill_between(
        band["t_center_s"].to_numpy(), band[lo_column].to_numpy(), band[hi_column].to_numpy(),
        color="C0", alpha=0.18, lw=0, label="90 % interval",
    )  # fmt: skip


__all__ = ["MEASURED_SUFFIX", "add_labels", "measured_vs_estimated", "score", "trust_scores"]
