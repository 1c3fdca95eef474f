"""The paper's Figure 6: one processed window per axis, with A, B, C, D, E marked.

Drawn from one row of the ``revolutions`` table (the 71 values per axis the estimators see, on the
encoder angle), optionally over the run's raw 10 kHz samples and their low-passed trace around the
window, so a reader sees what the resampling kept. A and E are the window's ends (C ∓ 17.5° for
the paper), B and D the circumferential extremes, C the mean of their midpoint and the radial
dip's (the two witnesses, docs/features.md; the x-axis label gives their gap). Matplotlib's Agg
backend: no display needed.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

AXES = (
    ("ax_win", "ax", "circumferential $a_x$"),
    ("ay_win", "ay", "lateral $a_y$"),
    ("az_win", "az", "radial $a_z$"),
)


def window_angles(n_points: int, step_deg: float) -> np.ndarray:
    """Angles from C of the window's points, A first."""
    return (np.arange(n_points) - (n_points - 1) / 2.0) * step_deg


def plot_window(
    row: Mapping[str, object],
    out: Path,
    *,
    context: Mapping[str, np.ndarray] | None = None,
    title: str | None = None,
) -> Path:
    """Draw one revolution's processed window (paper Fig. 6) to ``out`` (PNG).

    ``row``: a revolutions row (``ax_win`` … ``az_win``, ``b_deg``, ``c_deg``, ``d_deg``), plus
    ``step_deg`` if the table was built with another step than the paper's 0.5°.
    ``context``: optional arrays ``angle_deg`` (from C) and, per axis, ``ax``/``ay``/``az`` raw and
    ``ax_filtered``/… low-passed, drawn behind the window.
    """
    windows = [
        np.asarray(row[name], dtype=np.float64) if row[name] is not None else None for name, _, _ in AXES
    ]
    if any(w is None for w in windows):
        raise ValueError("this revolution has no window (its patch was not found)")
    n = windows[0].size
    step = float(row.get("step_deg", 0.5) or 0.5)  # type: ignore[arg-type]
    angles = window_angles(n, step)
    c = float(row["c_deg"])  # type: ignore[arg-type]
    marks = {
        "A": float(angles[0]),
        "B": float(row["b_deg"]) - c,  # type: ignore[arg-type]
        "C": 0.0,
        "D": float(row["d_deg"]) - c,  # type: ignore[arg-type]
        "E": float(angles[-1]),
    }
    fig, panels = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True, constrained_layout=True)
    for panel, window, (_, short, label) in zip(panels, windows, AXES, strict=True):
        if context is not None and short in context:
            panel.plot(context["angle_deg"], context[short], color="0.8", lw=0.6, label="raw 10 kHz")
        if context is not None and f"{short}_filtered" in context:
            panel.plot(context["angle_deg"], context[f"{short}_filtered"], color="C0", lw=1.0, alpha=0.7,
                       label="low-passed")  # fmt: skip
        panel.plot(angles, window, "o", color="C3", ms=3.0, label=f"window: {n} values, one per {step:g}°")
        panel.axvspan(marks["B"], marks["D"], color="C1", alpha=0.10)
        for letter, at in marks.items():
            style = "-" if letter in "AE" else "--"
            panel.axvline(at, color="C1" if letter in "BCD" else "0.3", lw=0.8, ls=style)
            panel.annotate(letter, (at, 1.0), xycoords=("data", "axes fraction"), ha="center", va="bottom")
        panel.set_ylabel(f"{label} [g]")
        panel.grid(alpha=0.3)
    panels[0].legend(loc="lower left", fontsize=7)
    gap = row.get("witness_gap_deg")
    witnesses = f"; B–D midpoint − radial dip midpoint {float(gap):+.2f}°" if gap is not None else ""  # type: ignore[arg-type]
    panels[-1].set_xlabel(
        f"encoder angle from the patch centre C [deg]  (C at {c:.2f}° after the index{witnesses})"
    )
    if title:
        fig.suptitle(title, y=1.03)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


__all__ = ["plot_window", "window_angles"]
