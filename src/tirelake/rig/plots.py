"""The rig-only half of the pictures a person looks at before trusting a campaign.

* the Flat-Trac forces Fz, Fy, Fx over the run, in the lake's signs (Fz > 0 under load);
* which runs to draw: one per maneuver at its most telling condition.

They read the campaign files themselves (not the lake), so they work on a folder straight from
the rig or the simulator. The other half, one revolution of the three axes with the contact patch
marked, and ``plot_campaign``, which draws both, are in ``features.campaign_figures``: the patch
is featurize's, and the rig, the lowest layer, imports no other core package.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from tirelake.rig.flattrac_io import FlatTracRecording
from tirelake.rig.test_plan import read_test_plan


def plot_run_forces(ft: FlatTracRecording, sign_convention: str, run_id: str, out: Path) -> Path:
    """Fz, Fy, Fx over the run as the Flat-Trac measured them, in the lake's signs (Fz > 0 loaded)."""
    t = ft["ET"]
    fz = -ft["FZ"] if sign_convention == "SAE" else ft["FZ"]
    fy = ft["FY"] if sign_convention == "SAE" else -ft["FY"]
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True, constrained_layout=True)
    for ax_plot, values, label in zip(
        axes, (fz, fy, ft["FX"], ft["SA"]), ("Fz [N]", "Fy [N]", "Fx [N]", "slip angle [deg]"), strict=True
    ):
        ax_plot.plot(t, values, lw=0.8)
        ax_plot.set_ylabel(label)
        ax_plot.grid(alpha=0.3)
    axes[-1].set_xlabel("Flat-Trac time ET [s]")
    fig.suptitle(f"{run_id}: Flat-Trac forces (SAE axes, Fz > 0 under load)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def representative_runs(campaign_dir: Path) -> list[str]:
    """One run of each maneuver at its most telling condition, for the overview figures."""
    plan = read_test_plan(campaign_dir / "test_plan.csv", strict=False)
    wanted = [
        ("free_rolling", "step"),
        ("cornering", "step"),
        ("cornering", "triangular"),
        ("driving", "step"),
    ]
    chosen: list[str] = []
    for maneuver, profile in wanted:
        rows = [r for r in plan.rows if r.maneuver == maneuver and r.profile == profile]
        if rows:
            chosen.append(sorted(rows, key=lambda r: (abs(r.speed_kph - 60.0), r.day))[0].run_id)
    return chosen
