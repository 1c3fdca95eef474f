"""The paper's figures from the training step's outputs, as PNG files and as DVC plot data.

* Fig. 17: box plot of the 10-fold cross-validation NRMS, per force and method;
* Fig. 15: lateral force against slip angle, measured and estimated;
* Figs. 8-14, 16: measured and estimated force over the test revolutions, per test condition;
* Figs. 18-20: the methods compared on the same test revolutions, per force.

``predictions`` frames are the training step's ``predictions.parquet`` (keys, maneuver, speed,
fold, measured_n, estimated_n, protocol); conditions (slip angle, profile, time) are joined from
the lake's ``revolutions`` table when it is given.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import polars as pl

from tirelake.models.metrics import nrms
from tirelake.report.paper import CV, FORCE_ORDER, METHOD_ORDER

KEYS = ["campaign", "day", "run", "revolution"]


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def cv_boxplot(folds: dict[tuple[str, str], dict[str, list[float]]], out: Path) -> Path:
    """Fig. 17: k-fold CV NRMS per force (the paper's 10), one box per method; the paper's NN range marked."""
    forces = [f for f in FORCE_ORDER if any(k[0] == f for k in folds)]
    fig, axes = plt.subplots(
        1, len(forces), figsize=(4.2 * len(forces), 4.2), constrained_layout=True, squeeze=False
    )
    for ax, force in zip(axes[0], forces, strict=True):
        methods = [m for m in METHOD_ORDER if (force, m) in folds] + sorted(
            m for f, m in folds if f == force and m not in METHOD_ORDER
        )
        data = [folds[(force, m)].get("kfold", []) for m in methods]
        ax.boxplot(data, tick_labels=methods)
        if force in CV:
            lo, mean, hi = CV[force]
            ax.axhspan(lo, hi, color="C1", alpha=0.12, label="paper NN, min-max")
            ax.axhline(mean, color="C1", lw=1, ls="--", label="paper NN, mean")
        ax.set_title(f"{force}: {max(map(len, data), default=0)}-fold cross-validation")
        ax.set_ylabel("NRMS [%]")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, loc="upper left")
    return _save(fig, out)


def with_conditions(predictions: pl.DataFrame, revolutions: pl.DataFrame | None) -> pl.DataFrame:
    """The test predictions with each revolution's conditions (slip angle, profile, torque, load)
    joined from the lake's revolutions, for the figures that draw them by condition."""
    if revolutions is None:
        return predictions
    cols = [
        c
        for c in ("slip_angle_deg", "profile", "t_center_s", "torque_nm", "load_setpoint_n")
        if c in revolutions.columns
    ]
    extra = revolutions.select([*KEYS, *cols]).unique(subset=KEYS)
    return predictions.join(extra, on=KEYS, how="left")


def _fy_branches(predictions: pl.DataFrame) -> list[tuple[str, pl.DataFrame]]:
    """Fig. 15's branches: one per commanded load (each load has its own Fy(α) curve), else per speed."""
    rows = predictions.filter(pl.col("slip_angle_deg").is_not_null())
    if {"load_setpoint_n", "maneuver"} <= set(rows.columns):
        # cornering runs hold one load each; the others run at α = 0 (their loads sweep)
        cornering = rows.filter((pl.col("maneuver") == "cornering") & pl.col("load_setpoint_n").is_not_null())
        classed = cornering.with_columns(((pl.col("load_setpoint_n") / 10).round(0) * 10).alias("branch"))
        branches = [
            (f"Fz ≈ {load:.0f} N", classed.filter(pl.col("branch") == load))
            for load in sorted(classed["branch"].unique().to_list())
        ]
        rest = rows.filter(pl.col("maneuver") != "cornering")
        return branches + ([("α = 0 runs", rest)] if rest.height else [])
    classed = rows.with_columns(((pl.col("speed_kph") / 10).round(0) * 10).alias("branch"))
    return [
        (f"{speed:.0f} km/h", classed.filter(pl.col("branch") == speed))
        for speed in sorted(classed["branch"].unique().to_list())
    ]


def fy_vs_slip(predictions: pl.DataFrame, out: Path) -> Path:
    """Fig. 15: Fy against slip angle, measured (test revolutions) and estimated."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    if "slip_angle_deg" in predictions.columns:
        for k, (label, part) in enumerate(_fy_branches(predictions)):
            ax.scatter(part["slip_angle_deg"], part["measured_n"], s=6, color=f"C{k}", alpha=0.5,
                       label=f"{label}: measured")  # fmt: skip
            ax.scatter(part["slip_angle_deg"], part["estimated_n"], s=6, marker="x", color=f"C{k}",
                       alpha=0.5, label=f"{label}: estimated")  # fmt: skip
    ax.set_xlabel("slip angle [deg] (SAE)")
    ax.set_ylabel("Fy [N] (SAE)")
    ax.set_title("Lateral force against slip angle (test revolutions)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=2)
    else:
        ax.text(
            0.5, 0.5, "no slip angles in the lake for these revolutions", ha="center", transform=ax.transAxes
        )
    return _save(fig, out)


def _conditions(force: str, frame: pl.DataFrame) -> list[tuple[str, pl.DataFrame]]:
    """The paper's panels: per maneuver (and profile, for cornering), then everything."""
    panels = []
    profile = "profile" in frame.columns
    for maneuver in ("free_rolling", "cornering", "driving"):
        part = frame.filter(pl.col("maneuver") == maneuver)
        if part.height == 0:
            continue
        if maneuver == "cornering" and profile:
            for prof, label in (("step", "step slip angle"), ("triangular", "triangular slip angle")):
                sub = part.filter(pl.col("profile") == prof)
                if sub.height:
                    panels.append((f"cornering, {label}", sub))
        else:
            panels.append((maneuver.replace("_", " "), part))
    if len(panels) > 1:
        panels.append(("all conditions", frame))
    return panels


def estimates_by_condition(force: str, method: str, predictions: pl.DataFrame, out: Path) -> Path:
    """Figs. 8-14, 16: measured and estimated over the test revolutions, in time order, per condition."""
    order = [c for c in ("day", "run", "t_center_s", "revolution") if c in predictions.columns]
    frame = predictions.sort(order)
    panels = _conditions(force, frame)
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(10, 2.6 * len(panels)), constrained_layout=True, squeeze=False
    )
    for ax, (title, part) in zip(axes[:, 0], panels, strict=True):
        x = np.arange(part.height)
        ax.plot(x, part["measured_n"], color="0.2", lw=0.9, label="measured (Flat-Trac)")
        ax.plot(x, part["estimated_n"], "o", ms=2.5, color="C3", alpha=0.7, label=f"estimated ({method})")
        ax.set_title(
            f"{force}, {title}: NRMS {nrms(part['measured_n'], part['estimated_n']):.2f} % "
            f"({part.height} test revolutions)"
        )
        ax.set_ylabel(f"{force} [N]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("test revolution (in time order)")
    return _save(fig, out)


def comparison_labels(predictions: dict[str, pl.DataFrame], merged: pl.DataFrame) -> dict[str, str]:
    """Each method's legend entry: its NRMS on the revolutions drawn, and on its whole test set.

    The methods' paper splits hold different revolutions (the RNN needs a run's history, so it
    has fewer), and only the ones all of them hold can be drawn side by side. The second figure
    is the table's, so the figure never disagrees with it without saying why.
    """
    return {
        m: (
            f"{m}: {nrms(merged['measured_n'], merged[m]):.2f} % on these, "
            f"{nrms(frame['measured_n'], frame['estimated_n']):.2f} % on its {frame.height} (table)"
        )
        for m, frame in predictions.items()
        if m in merged.columns
    }


def method_comparison(force: str, predictions: dict[str, pl.DataFrame], out: Path) -> Path:
    """Figs. 18-20: every method's estimate on the same test revolutions (those all paper splits hold)."""
    methods = [m for m in METHOD_ORDER if m in predictions] + sorted(set(predictions) - set(METHOD_ORDER))
    base = predictions[methods[0]].select([*KEYS, "measured_n"])
    merged = base
    for m in methods:
        merged = merged.join(
            predictions[m].select([*KEYS, pl.col("estimated_n").alias(m)]), on=KEYS, how="inner"
        )
    merged = merged.sort(KEYS)
    labels = comparison_labels({m: predictions[m] for m in methods}, merged)
    fig, ax = plt.subplots(figsize=(11, 4.8), constrained_layout=True)
    x = np.arange(merged.height)
    ax.plot(x, merged["measured_n"], color="0.2", lw=1.0, label="measured")
    for k, m in enumerate(methods):
        ax.plot(x, merged[m], ".", ms=3, alpha=0.6, color=f"C{k}", label=labels[m])
    ax.set_title(
        f"{force}: methods compared on the {merged.height} test revolutions every method's paper split holds"
    )
    ax.set_xlabel("test revolution")
    ax.set_ylabel(f"{force} [N]")
    ax.grid(alpha=0.3)
    # below the axes: over them it covered the data
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False)
    return _save(fig, out)
