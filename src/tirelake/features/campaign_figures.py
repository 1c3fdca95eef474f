"""Pictures a person looks at before trusting a campaign (the paper's Figures 5 and 6).

* one revolution of the three axes against the encoder angle, raw and 400 Hz low-passed, with the
  contact patch (entry B, centre C, exit D) marked;
* the Flat-Trac forces Fz, Fy, Fx over the run, in the lake's signs (Fz > 0 under load), drawn by
  ``rig.plots``, which also picks the runs.

They read the campaign files themselves (not the lake), so they work on a folder straight from
the rig or the simulator. Patch marks come from the simulator's ground truth when it is given;
otherwise from featurize's own detection (``features.extract.locate_patches``: the two witnesses,
docs/features.md), labelled as such, or say why no patch can be marked. That is why the figures
live here and not in ``rig``: the rig is the lowest layer and knows nothing of featurize.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pyarrow.parquet as pq

from tirelake.errors import BadInputError
from tirelake.features.filters import zero_phase_lowpass
from tirelake.rig.campaign import CampaignSpec, read_campaign_yaml
from tirelake.rig.flattrac_io import read_flattrac_dat
from tirelake.rig.plots import plot_run_forces, representative_runs
from tirelake.rig.tdms_io import DaqRecording, read_daq_tdms
from tirelake.rig.test_plan import read_test_plan

AXES = (("ax", "circumferential a_x"), ("ay", "lateral a_y"), ("az", "radial a_z"))


def _revolution_bounds(recording: DaqRecording, revolution: int | None) -> tuple[int, int, int]:
    pulses = np.flatnonzero(recording.index)
    if pulses.size < 2:
        raise BadInputError(
            f"run {recording.run_id}: fewer than two encoder index pulses, no whole revolution"
        )
    k = (pulses.size - 1) // 2 if revolution is None else revolution
    if not 0 <= k < pulses.size - 1:
        raise BadInputError(
            f"run {recording.run_id}: revolution {k} does not exist (0 to {pulses.size - 2} are whole)"
        )
    return k, int(pulses[k]), int(pulses[k + 1])


def plot_revolution(
    recording: DaqRecording,
    spec: CampaignSpec,
    out: Path,
    revolution: int | None = None,
    truth_dir: Path | None = None,
    cutoff_hz: float = 400.0,
) -> Path:
    """One revolution of ax, ay, az against the encoder angle, patch marked (paper Fig. 5/6)."""
    counts_per_rev = spec.encoder_counts_per_rev
    k, lo, hi = _revolution_bounds(recording, revolution)
    margin = int(0.05 * recording.sample_rate_hz)  # filter on a little more than the revolution
    a, b = max(lo - margin, 0), min(hi + margin, recording.n_samples)
    angle = (recording.encoder[lo:hi].astype(np.int64) - int(recording.encoder[lo])) * 360.0 / counts_per_rev
    filtered = {
        name: zero_phase_lowpass(recording.channel(name)[a:b], recording.sample_rate_hz, cutoff_hz)[
            lo - a : hi - a
        ]
        for name, _ in AXES
    }
    marks, source = _patch_marks(recording, spec, k, lo, hi, angle, truth_dir)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    for ax_plot, (name, label) in zip(axes, AXES, strict=True):
        ax_plot.plot(angle, recording.channel(name)[lo:hi], color="0.75", lw=0.6, label="raw 10 kHz")
        ax_plot.plot(angle, filtered[name], color="C0", lw=1.2, label=f"{cutoff_hz:g} Hz low-pass")
        if marks:
            ax_plot.axvspan(marks["B"], marks["D"], color="C1", alpha=0.12)
            for letter, value in marks.items():
                ax_plot.axvline(value, color="C1", lw=0.8, ls="--")
                ax_plot.annotate(
                    letter,
                    (value, 1.0),
                    xycoords=("data", "axes fraction"),
                    ha="center",
                    va="bottom",
                    color="C1",
                )
        ax_plot.set_ylabel(f"{label} [g]")
        ax_plot.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("encoder angle after the index [deg]")
    fig.suptitle(f"{recording.campaign_id} / {recording.run_id}: revolution {k}  ({source})", y=1.02)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def _patch_marks(
    recording: DaqRecording,
    spec: CampaignSpec,
    k: int,
    lo: int,
    hi: int,
    angle: np.ndarray,
    truth_dir: Path | None,
) -> tuple[dict[str, float], str]:
    if truth_dir is not None and (truth_dir / "revolutions.parquet").is_file():
        table = pq.read_table(
            truth_dir / "revolutions.parquet",
            filters=[
                ("run", "=", recording.run_id),
                ("sample_center", ">=", float(lo)),
                ("sample_center", "<", float(hi)),
            ],
        )
        if table.num_rows:
            row = table.slice(0, 1).to_pylist()[0]
            c = float(np.interp(row["sample_center"], np.arange(lo, hi), angle))
            marks = {"B": c - row["entry_deg"], "C": c, "D": c + row["exit_deg"]}
            return marks, "patch from the simulator's ground truth"
    from tirelake.features.extract import FeatureError, locate_patches
    from tirelake.features.inputs import RunSignals

    signals = RunSignals(
        recording.ax, recording.ay, recording.az, recording.encoder, recording.index, spec.daq_rate_hz,
        spec.encoder_counts_per_rev, spec.sensor_range_g, liner_radius_m=spec.tire.liner_radius_m,
    )  # fmt: skip
    try:
        patches = locate_patches(signals)
    except FeatureError as exc:
        return {}, f"no patch: {exc}"
    here = np.flatnonzero((patches.revolution == k) & patches.found)
    if patches.run_problem or here.size == 0:
        return {}, f"no trusted patch: {patches.run_problem or 'not found in this revolution'}"
    i, samples = int(here[0]), np.arange(lo, hi)
    at = {"B": patches.b_sample[i], "C": patches.c_sample[i], "D": patches.d_sample[i]}
    marks = {key: float(np.interp(sample, samples, angle)) for key, sample in at.items()}
    return marks, "patch from featurize's detection" + (", doubtful" if patches.doubt[i] else "")


def plot_campaign(
    campaign_dir: Path,
    out_dir: Path,
    runs: list[str] | None = None,
    truth_dir: Path | None = None,
    revolution: int | None = None,
) -> list[Path]:
    """The revolution and forces figures for the given runs (default: representative ones)."""
    spec = read_campaign_yaml(campaign_dir / "campaign.yaml")
    plan = read_test_plan(campaign_dir / "test_plan.csv", strict=False).by_run()
    written: list[Path] = []
    for run_id in runs or representative_runs(campaign_dir):
        if run_id not in plan:
            raise BadInputError(f"{campaign_dir / 'test_plan.csv'}: run '{run_id}' is not in the test plan")
        day = campaign_dir / plan[run_id].day_folder
        recording = read_daq_tdms(day / f"{run_id}.tdms", spec.daq_rate_hz)
        written.append(
            plot_revolution(
                recording,
                spec,
                out_dir / f"{run_id}_revolution.png",
                revolution,
                truth_dir,
            )
        )
        ft = read_flattrac_dat(day / f"{run_id}.dat", spec.flattrac_rate_hz)
        written.append(
            plot_run_forces(ft, spec.force_sign_convention, run_id, out_dir / f"{run_id}_forces.png")
        )
    return written
