"""Runs of a simulated campaign as featurize inputs, straight from the rig's files and the ground truth.

For the features tests and the patch-variants benchmark. The lake path (ingest, then featurize)
is tested end to end elsewhere; these feed the pure core directly, with the Flat-Trac's times put
on the DAQ clock by the simulator's own clock mapping (t_daq = offset + scale · t_ft), so label
errors measure featurize alone, not the clock fit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from tirelake.features.inputs import RunForces, RunInfo, RunSignals
from tirelake.rig.campaign import read_campaign_yaml
from tirelake.rig.flattrac_io import read_flattrac_dat
from tirelake.rig.tdms_io import read_daq_tdms
from tirelake.rig.test_plan import read_test_plan

# lake column -> (Flat-Trac channel, sign for the rig's SAE export)
_FORCES = {
    "fx_n": ("FX", 1.0),
    "fy_n": ("FY", 1.0),
    "fz_n": ("FZ", -1.0),
    "speed_kph": ("V", 1.0),
    "slip_angle_deg": ("SA", 1.0),
    "torque_nm": ("TQ", 1.0),
    "pressure_kpa": ("P", 1.0),
}


def load_run(
    campaign_dir: Path, truth_dir: Path | None, run_id: str, *, labelled: bool = True
) -> tuple[RunSignals, RunForces | None, RunInfo]:
    spec = read_campaign_yaml(campaign_dir / "campaign.yaml")
    row = read_test_plan(campaign_dir / "test_plan.csv").by_run()[run_id]
    folder = campaign_dir / row.day_folder
    rec = read_daq_tdms(folder / f"{run_id}.tdms", spec.daq_rate_hz)
    signals = RunSignals(
        rec.ax, rec.ay, rec.az, rec.encoder, rec.index, spec.daq_rate_hz, spec.encoder_counts_per_rev,
        spec.sensor_range_g, liner_radius_m=spec.tire.liner_radius_m,
    )  # fmt: skip
    forces = None
    if labelled and truth_dir is not None:
        clocks = (
            pl.read_parquet(truth_dir / "runs.parquet").filter(pl.col("run") == run_id).row(0, named=True)
        )
        ft = read_flattrac_dat(folder / f"{run_id}.dat", spec.flattrac_rate_hz)
        t_s = clocks["ft_to_daq_offset_s"] + clocks["ft_to_daq_scale"] * ft["ET"]
        forces = RunForces(t_s, {name: sign * ft[ch] for name, (ch, sign) in _FORCES.items()})
    info = RunInfo(
        spec.campaign_id, row.day, run_id, row.maneuver, row.profile, row.load_n, spec.tire.unloaded_radius_m
    )
    return signals, forces, info


def truth_revolutions(truth_dir: Path, run_id: str) -> pl.DataFrame:
    return pl.read_parquet(truth_dir / "revolutions.parquet").filter(pl.col("run") == run_id)


def match_truth(frame: pl.DataFrame, truth: pl.DataFrame, fs: float) -> pl.DataFrame:
    """Each found revolution with the ground-truth passage nearest its C (within half a revolution)."""
    found = frame.filter(pl.col("c_sample").is_not_null()).sort("c_sample")
    truth = truth.sort("sample_center").select(
        pl.col("sample_center"),
        pl.all().exclude("sample_center", "campaign", "day", "run", "revolution").name.prefix("true_"),
    )
    joined = found.join_asof(truth, left_on="c_sample", right_on="sample_center", strategy="nearest")
    return joined.with_columns(  # the true patch's own centre: the midpoint of its true edges B and D
        true_mid_deg=pl.col("true_encoder_center_deg")
        + (pl.col("true_exit_deg") - pl.col("true_entry_deg")) / 2
    ).filter(
        (pl.col("c_sample") - pl.col("sample_center")).abs()
        < 0.5 * fs * 2 * np.pi / pl.col("true_omega_rad_s")
    )
