"""Calibrate the rig simulator's scatter against the paper (issue 5, "Calibration with the simulator").

For each simulator configuration: simulate the ``paper`` preset (with its ground truth) → ingest →
featurize → train the paper's NN (10-5-1 logistic, Rprop) per force under the paper's protocol
(random 70 / 15 / 15 split of revolutions) → test NRMS. The models, features and protocol are the
product's, untouched: only the simulator's configuration changes.

Configurations are the default simulator and ablations: one effect switched off at a time, and
groups (all acquisition noise, all revolution variability, the mount, clocks, ...). Each run also
joins the ground truth (``revolutions.parquet``: the true forces averaged over each window) to the
featurized revolutions, which separates

* ``label``: rms(measured label − true window-mean force), the load cells' share;
* ``meas→true``: the NN trained on measured labels, scored against the true forces;
* ``true→true``: the NN trained and scored on true forces (the inputs' scatter alone).

NRMS = sqrt(mean((F − F̂)²)) / max|F| × 100 % (tirelake.models.metrics). Every configuration is
scored over ``--splits`` random splits (random_state 0, 1, …; the paper's number is split 0) and
the mean is tabulated, because one split of Fx's 352 revolutions has a 53-revolution test set.

    .venv/bin/python -m benchmarks.calibrate_simulator [--configs baseline no_rfv ...] [--seed N]
        [--splits 3] [--work /tmp/tirelake-calibration] [--list] [--keep]

Results are cached per configuration (``<work>/<name>/result.json``); ``--fresh`` recomputes.
The summary goes to reports/bench/calibrate-simulator.json. One configuration takes about 1.5-2
minutes on the 2-core machine (simulate ≈ 35 s, ingest + featurize ≈ 30 s, 3 × 3 NN fits).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from benchmarks.common import write_report

PAPER_NRMS = {"Fz": 0.81, "Fy": 4.23, "Fx": 2.89}
FORCES = ("Fz", "Fy", "Fx")
LABEL = {"Fz": "fz_n", "Fy": "fy_n", "Fx": "fx_n"}
TRUTH_LABEL = {"Fz": "fz_window_n", "Fy": "fy_window_n", "Fx": "fx_window_n"}

Edit = Callable[[Any], Any]


def _cfg(**sections: dict[str, Any]) -> Edit:
    """A configuration edit: ``section={field: value}`` applied with dataclasses.replace."""

    def edit(cfg: Any) -> Any:
        for section, changes in sections.items():
            cfg = replace(cfg, **{section: replace(getattr(cfg, section), **changes)})
        return cfg

    return edit


def _both(*edits: Edit) -> Edit:
    def edit(cfg: Any) -> Any:
        for e in edits:
            cfg = e(cfg)
        return cfg

    return edit


ACQ_NOISE_OFF = _cfg(
    sensor={
        "mems_noise_enabled": False,
        "slip_ring_noise_enabled": False,
        "dropout_enabled": False,
        "quantisation_enabled": False,
    }
)
MOUNT_OFF = _cfg(
    sensor={
        "tilt_enabled": False,
        "encoder_offset_enabled": False,
        "gain_enabled": False,
        "cross_axis_enabled": False,
    }
)
VARIABILITY_OFF = _cfg(
    variability={
        "rfv_enabled": False,
        "half_length_enabled": False,
        "edge_jitter_enabled": False,
        "deflection_enabled": False,
        "belt_speed_enabled": False,
    }
)
VIBRATION_OFF = _cfg(vibration={"belt_modes_enabled": False, "cavity_enabled": False, "tread_enabled": False})
LOAD_CELL_OFF = _cfg(load_cell={"noise_enabled": False, "lowpass_enabled": False})
CLOCKS_OFF = _cfg(clocks={"enabled": False})

CLEAN = _both(ACQ_NOISE_OFF, MOUNT_OFF, VARIABILITY_OFF, VIBRATION_OFF, LOAD_CELL_OFF, CLOCKS_OFF)

CONFIGS: dict[str, Edit] = {
    "baseline": lambda cfg: cfg,
    # --- the load cells and the time base (label side)
    "no_load_cell_noise": _cfg(load_cell={"noise_enabled": False}),
    "no_load_cell_lowpass": _cfg(load_cell={"lowpass_enabled": False}),
    "load_cell_zero_phase": _cfg(load_cell={"lowpass_zero_phase": True}),
    "load_cell_off": LOAD_CELL_OFF,
    "no_clocks": CLOCKS_OFF,
    # --- revolution-to-revolution variability (tire side)
    "no_rfv": _cfg(variability={"rfv_enabled": False}),
    "no_half_length": _cfg(variability={"half_length_enabled": False}),
    "no_edge_jitter": _cfg(variability={"edge_jitter_enabled": False}),
    "no_deflection": _cfg(variability={"deflection_enabled": False}),
    "no_belt_speed": _cfg(variability={"belt_speed_enabled": False}),
    "variability_off": VARIABILITY_OFF,
    # --- the sensor's mount (per day) and part (per run)
    "no_tilt": _cfg(sensor={"tilt_enabled": False}),
    "no_encoder_offset": _cfg(sensor={"encoder_offset_enabled": False}),
    "no_gain": _cfg(sensor={"gain_enabled": False}),
    "no_cross_axis": _cfg(sensor={"cross_axis_enabled": False}),
    "mount_off": MOUNT_OFF,
    # --- per-sample acquisition noise, vibration
    "acq_noise_off": ACQ_NOISE_OFF,
    "no_mems_noise": _cfg(sensor={"mems_noise_enabled": False}),
    "no_slip_ring_noise": _cfg(sensor={"slip_ring_noise_enabled": False}),
    "no_dropouts": _cfg(sensor={"dropout_enabled": False}),
    "no_quantisation": _cfg(sensor={"quantisation_enabled": False}),
    "no_belt_modes": _cfg(vibration={"belt_modes_enabled": False}),
    "no_cavity": _cfg(vibration={"cavity_enabled": False}),
    "no_tread": _cfg(vibration={"tread_enabled": False}),
    "vibration_off": VIBRATION_OFF,
    "no_encoder_jitter": _cfg(encoder={"jitter_enabled": False}),
    # --- the liner model's Fy → patch-length coupling (the Fz estimator sees ax and az only)
    "no_lateral_shortening": _cfg(liner={"lateral_patch_shortening": False}),
    # --- everything off but the physics
    "clean": CLEAN,
    "clean_no_lateral_shortening": _both(CLEAN, _cfg(liner={"lateral_patch_shortening": False})),
}


# ------------------------------------------------------------------------------------ pipeline


def runs_for(forces: tuple[str, ...]) -> list[str] | None:
    """The paper preset's runs that train estimators of ``forces`` (None: all runs)."""
    from tirelake.models.dataset import PAPER_MANEUVERS
    from tirelake.rig.schedule import PRESETS, build_plan

    maneuvers = [PAPER_MANEUVERS[f] for f in forces]
    if any(m is None for m in maneuvers):
        return None
    wanted = {m for group in maneuvers if group for m in group}
    return [row.run_id for row in build_plan(PRESETS["paper"]) if row.maneuver in wanted]


def build_table(
    name: str, edit: Edit, seed: int, work: Path, runs: list[str] | None = None
) -> tuple[pl.DataFrame, dict[str, float]]:
    """Simulate (all runs, or ``runs``: byte-identical to the same runs of the whole campaign),
    ingest and featurize one configuration; the revolutions joined to the truth."""
    from tirelake.features.params import FeatureParams
    from tirelake.features.table import register_revolutions
    from tirelake.lake.scan import scan_table
    from tirelake.rig.simulator import SimulatorConfig, simulate
    from tirelake.steps.featurize import featurize_campaign
    from tirelake.steps.ingest import ingest_campaign

    folder = work / name
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    result = simulate(
        "paper",
        seed,
        folder / "campaign",
        truth=folder / "truth",
        config=edit(SimulatorConfig()),
        runs=runs,
        workers=2,
    )
    seconds["simulate"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ingest_campaign(folder / "campaign", folder / "lake", workers=2)
    seconds["ingest"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    params = FeatureParams()
    register_revolutions(params.n_points)
    featurize_campaign(folder / "lake", result.campaign.campaign_id, params, workers=2)
    seconds["featurize"] = time.perf_counter() - t0
    table = scan_table(folder / "lake", "revolutions").collect()
    truth = pl.read_parquet(folder / "truth" / "revolutions.parquet")
    table = join_truth(table, truth)
    return table, seconds


def join_truth(table: pl.DataFrame, truth: pl.DataFrame) -> pl.DataFrame:
    """Each featurized revolution with the true revolution whose patch centre C is nearest in time.

    Both times are on the DAQ's clock (sample / rate); a revolution with no true C within 20 ms
    gets nulls.
    """
    t = truth.select(
        pl.col("run").cast(pl.String),
        pl.col("t_center_daq_s").alias("t_truth"),
        *[pl.col(c) for c in TRUTH_LABEL.values()],
        pl.col("half_length_m").alias("true_half_length_m"),
        pl.col("entry_deg").alias("true_entry_deg"),
        pl.col("exit_deg").alias("true_exit_deg"),
    ).sort("t_truth")
    left = table.with_columns(pl.col("run").cast(pl.String).alias("_run")).sort("t_center_s")
    joined = left.join_asof(
        t.rename({"run": "_run"}),
        left_on="t_center_s",
        right_on="t_truth",
        by="_run",
        strategy="nearest",
        tolerance=0.02,
    )
    return joined.drop("_run")


# ------------------------------------------------------------------------------------ scoring


def _fit_scores(table: pl.DataFrame, force: str, splits: int) -> dict[str, Any]:
    """NN NRMS on measured labels, and against / on the true forces, over ``splits`` random splits."""
    from tirelake.models import dataset_for, make_estimator, nrms, paper_split

    label, true_col = LABEL[force], TRUTH_LABEL[force]
    rows = table.filter(pl.col(true_col).is_not_null())
    dropped = dataset_for(table, force, "nn").y.size - dataset_for(rows, force, "nn").y.size
    ds = dataset_for(rows, force, "nn")
    keys = ds.keys.select("run", "revolution")
    lookup = rows.select(pl.col("run").cast(pl.String), "revolution", pl.col(true_col), pl.col(label))
    truth = (
        keys.with_columns(pl.col("run").cast(pl.String))
        .join(lookup, on=["run", "revolution"], how="left", maintain_order="left")[true_col]
        .to_numpy()
    )
    measured = ds.y
    ds_true = replace(ds, y=truth.astype(ds.y.dtype))
    out: dict[str, Any] = {
        "n": len(ds),
        "n_without_truth": int(dropped),
        "label_rms_n": float(np.sqrt(np.mean((measured - truth) ** 2))),
        "label_bias_n": float(np.mean(measured - truth)),
        "max_abs_n": float(np.max(np.abs(measured))),
        "splits": [],
    }
    for k in range(splits):
        fold = paper_split(ds, make_estimator("nn", dataset=ds), random_state=k).folds[0]
        test, pred = fold.test_index, fold.estimated
        rec: dict[str, Any] = {
            "split": k,
            "meas": float(fold.test_nrms),
            "meas_rmse_n": float(fold.test_rmse),
        }
        rec["meas_to_true"] = nrms(truth[test], pred)
        rec["meas_to_true_rmse_n"] = float(np.sqrt(np.mean((truth[test] - pred) ** 2)))
        fold_t = paper_split(ds_true, make_estimator("nn", dataset=ds_true), random_state=k).folds[0]
        rec["true_to_true"] = float(fold_t.test_nrms)
        rec["true_to_true_rmse_n"] = float(fold_t.test_rmse)
        out["splits"].append(rec)
    out["meas_std"] = float(np.std([r["meas"] for r in out["splits"]]))
    for key in (
        "meas",
        "meas_rmse_n",
        "meas_to_true",
        "meas_to_true_rmse_n",
        "true_to_true",
        "true_to_true_rmse_n",
    ):
        out[key] = float(np.mean([r[key] for r in out["splits"]]))
    out["paper_split0"] = out["splits"][0]["meas"]
    return out


def run_config(
    name: str,
    seed: int,
    splits: dict[str, int],
    work: Path,
    keep: bool,
    fresh: bool,
    rescore: bool,
    forces: tuple[str, ...] = FORCES,
) -> dict[str, Any]:
    """One configuration's scores; cached, and re-scored from the cached revolutions on ``rescore``."""
    tag = "" if forces == FORCES else "-" + "".join(forces)
    cache, revs = work / f"{name}{tag}.json", work / f"{name}{tag}.revolutions.parquet"
    if cache.exists() and not fresh and not rescore:
        return json.loads(cache.read_text())
    started = time.perf_counter()
    if rescore and revs.exists() and not fresh:
        table = pl.read_parquet(revs)
        seconds = json.loads(cache.read_text())["seconds"] if cache.exists() else {}
    else:
        table, seconds = build_table(name, CONFIGS[name], seed, work, runs_for(forces))
        table.write_parquet(revs)
    result: dict[str, Any] = {"config": name, "seed": seed, "seconds": seconds, "forces": list(forces)}
    t0 = time.perf_counter()
    for force in forces:
        result[force] = _fit_scores(table, force, splits[force])
    seconds["train"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - started
    cache.write_text(json.dumps(result, indent=2))
    if not keep:
        shutil.rmtree(work / name, ignore_errors=True)
    return result


def print_table(results: list[dict[str, Any]]) -> None:
    head = f"{'config':24s}" + "".join(
        f"{f + ' meas':>9s}{'m→t':>7s}{'t→t':>7s}{'label N':>8s}" for f in FORCES
    )
    print(head)
    print(f"{'paper':24s}" + "".join(f"{PAPER_NRMS[f]:9.2f}{'':7s}{'':7s}{'':8s}" for f in FORCES))
    for r in results:
        line = f"{r['config']:24s}"
        for f in FORCES:
            if f not in r:
                line += f"{'-':>9s}{'-':>7s}{'-':>7s}{'-':>8s}"
                continue
            s = r[f]
            line += f"{s['meas']:9.2f}{s['meas_to_true']:7.2f}{s['true_to_true']:7.2f}{s['label_rms_n']:8.1f}"
        print(line, flush=True)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="*", default=None, help="configurations to run (default: all)")
    ap.add_argument("--seed", type=int, default=20201013)
    ap.add_argument("--splits", type=int, default=3, help="random splits for Fz and Fy")
    ap.add_argument("--fx-splits", type=int, default=20, help="random splits for Fx (352 revolutions)")
    ap.add_argument(
        "--forces", nargs="*", default=list(FORCES), choices=FORCES, help="simulate only their runs"
    )
    ap.add_argument("--rescore", action="store_true", help="re-score cached revolutions, no simulation")
    ap.add_argument("--work", type=Path, default=Path("/tmp/tirelake-calibration"))
    ap.add_argument("--keep", action="store_true", help="keep the campaign, truth and lake folders")
    ap.add_argument("--fresh", action="store_true", help="recompute cached configurations")
    ap.add_argument("--list", action="store_true", help="list the configurations and exit")
    ap.add_argument("--report", default="calibrate-simulator", help="report name under reports/bench/")
    args = ap.parse_args(argv)
    if args.list:
        print("\n".join(CONFIGS))
        return
    names = args.configs or list(CONFIGS)
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        raise SystemExit(f"unknown configuration(s) {unknown}; --list shows them")
    work = args.work / f"seed{args.seed}"
    work.mkdir(parents=True, exist_ok=True)
    results = []
    for name in names:
        splits = {"Fz": args.splits, "Fy": args.splits, "Fx": args.fx_splits}
        forces = tuple(f for f in FORCES if f in args.forces)
        results.append(run_config(name, args.seed, splits, work, args.keep, args.fresh, args.rescore, forces))
        print_table(results[-1:])
    print()
    print_table(results)
    write_report(
        args.report,
        {
            "paper_nrms": PAPER_NRMS,
            "seed": args.seed,
            "splits": args.splits,
            "fx_splits": args.fx_splits,
            "results": results,
        },
    )


if __name__ == "__main__":
    main()
