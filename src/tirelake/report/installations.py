"""The report's view of the sensor's installations: one figure over the campaign, one table, one CSV.

From the lake's ``sensor_calibration`` table (featurize): each run's apparent tilt and radial leaks
with their uncertainty, in time order, coloured by the installation the run was assigned to, a
line where an installation starts. The CSV is the runs table with each run's installation.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import polars as pl

from tirelake.lake.location import Lake, S3Lake

PANELS = (
    ("tilt_deg", "tilt_sd_deg", 1.0, "apparent tilt (°)"),
    ("leak_radial_to_lateral", "leak_radial_to_lateral_sd", 100.0, "radial → lateral leak (%)"),
    ("leak_radial_to_circumferential", "leak_radial_to_circumferential_sd", 100.0, "radial → circ. leak (%)"),
)
CSV_COLUMNS = (
    "day", "run", "installation", "corrected", "tilt_deg", "leak_radial_to_lateral",
    "leak_radial_to_circumferential", "gain_radial", "patch_centre_deg", "installation_change", "drift",
    "problem",
)  # fmt: skip


def read(lake: Lake | None, campaign: str) -> pl.DataFrame | None:
    """The campaign's sensor_calibration rows in time order (None where the lake has none)."""
    if lake is None:
        return None
    from tirelake.features import installation
    from tirelake.lake.scan import scan_table

    if isinstance(lake, S3Lake):
        if not lake.list_folders(installation.TABLE):
            return None
    elif not (lake / installation.TABLE).is_dir():
        return None
    installation.register()
    frame = scan_table(lake, installation.TABLE, campaign=campaign).collect()
    return frame.sort("day", "start_time_s", "run") if frame.height else None


def figure(rows: pl.DataFrame, out: Path) -> Path:
    """Tilt and radial leaks per run over the campaign, ±2 sd, coloured by installation."""
    fig, axes = plt.subplots(len(PANELS), 1, figsize=(10, 7), sharex=True)
    x = list(range(rows.height))
    colours = plt.get_cmap("tab10")
    for ax, (column, sd, scale, label) in zip(axes, PANELS, strict=True):
        for k, group in enumerate(rows.with_row_index("x").partition_by("installation", maintain_order=True)):
            ax.errorbar(
                group["x"].to_list(), (group[column] * scale).to_list(),
                yerr=(2.0 * group[sd].fill_null(0.0) * scale).to_list(), fmt="o", ms=3,
                color=colours(k % 10), label=f"installation {group['installation'][0]}",
            )  # fmt: skip
        for i, change in enumerate(rows["installation_change"].to_list()):
            if change and i > 0:
                ax.axvline(i - 0.5, color="0.5", lw=0.8, ls="--")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=5, loc="lower left", bbox_to_anchor=(0.0, 1.02), frameon=False)
    days = rows["day"].to_list()
    ticks = [i for i in x if i == 0 or days[i] != days[i - 1]]
    axes[-1].set_xticks(ticks, [str(days[i]) for i in ticks])
    axes[-1].set_xlabel("runs in time order (ticks: the first run of each day)")
    fig.suptitle("The sensor's installation, from each run's self-calibration (±2 sd)", y=0.995)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def write_csv(rows: pl.DataFrame, out: Path) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    rows.select(CSV_COLUMNS).write_csv(out)
    return out


def markdown(rows: pl.DataFrame) -> str:
    """One row per installation: its runs, its mean tilt and leaks, and why it started."""
    lines = [
        "## Sensor installations (self-calibration, `sensor_calibration` in the lake)",
        "",
        f"{int(rows['corrected'].sum())} of {rows.height} runs corrected. Figure: figures/installation.png; "
        "every run's installation: plots/installation.csv.",
        "",
        "| Installation | Runs | First run | Last run | Tilt (°) | Radial → lateral leak (%) "
        "| Radial → circ. leak (%) | Why it starts |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for group in rows.partition_by("installation", maintain_order=True):
        start = group["installation_change"].drop_nulls()
        lines.append(
            f"| {group['installation'][0]} | {group.height} | {group['day'][0]} {group['run'][0]} "
            f"| {group['day'][-1]} {group['run'][-1]} | {group['tilt_deg'].mean():.2f} "
            f"| {100 * group['leak_radial_to_lateral'].mean():+.2f} "
            f"| {100 * group['leak_radial_to_circumferential'].mean():+.2f} "
            f"| {start[0] if start.len() else ''} |"
        )
    drifting = rows.filter(pl.col("drift").is_not_null())
    refused = rows.filter(pl.col("problem").is_not_null())
    if drifting.height:
        lines += ["", f"Drifting: {', '.join(drifting['run'].to_list())}."]
    if refused.height:
        lines += ["", "Not corrected (and not used): " + "; ".join(
            f"{r['run']}: {r['problem']}" for r in refused.iter_rows(named=True)
        ) + "."]  # fmt: skip
    return "\n".join(lines) + "\n"


__all__ = ["figure", "markdown", "read", "write_csv"]
