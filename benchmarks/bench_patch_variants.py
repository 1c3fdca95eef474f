"""Patch detection on a family of liners, mounts, encoders and tires, against the simulator's truth.

Our simulator is one witness, not the world: a detector written against its one liner shape put
the patch 21° off on another lab's campaign and still called it usable. This benchmark simulates
small campaigns of every ``rig.variants`` liner and mount variant, other encoders (1024 and 4096
counts) and an *unseen-like* campaign (another tire, 3600 counts, a 100 Hz Flat-Trac, the sensor
glued just before the index, sharp excess curvature), featurizes each run and compares C with the
truth. Per case it reports:

* C's error against the true patch centre (the midpoint of the true entry and exit edges, the
  truth's ``patch_b_deg``/``patch_d_deg``): median and 95th percentile of |error| over the
  usable revolutions, and its median against the axle passage (the truth's C; the simulator's
  edge jitter moves the patch ±0.3° about it, which no detector can see);
* how many revolutions came out *usable* with C more than 2° off (the target is none);
* the share of detectable passages found and trusted: of the revolutions the truth has whole and
  no damage touches (not incomplete, irregular, clipped, dropout or NaN), those whose patch was
  found and not doubted (the target is 95 %);
* the witnesses' gap (B–D midpoint minus the radial dip's midpoint): median and 95th percentile.

The tests (tests/features/test_variants.py) assert the targets on the same cases;
``--report`` writes reports/bench/patch-variants.json and prints the table of docs/features.md.

    .venv/bin/python -m benchmarks.bench_patch_variants [--seed 11] [--all-runs]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from benchmarks.common import write_report
from benchmarks.truth import load_run, match_truth, truth_revolutions
from tirelake.features.params import FeatureParams
from tirelake.features.run import featurize_run
from tirelake.rig.campaign import TireSpec
from tirelake.rig.schedule import PRESETS, build_plan
from tirelake.rig.simulator import SimulatorConfig, default_campaign, simulate
from tirelake.rig.variants import apply_variants

ERROR_LIMIT_DEG = 2.0  # no usable revolution may have C further off than this
TARGET_MEDIAN_DEG, TARGET_P95_DEG, TARGET_FOUND = 0.2, 0.6, 0.95
_DAMAGE = ("flag_incomplete", "flag_irregular", "flag_clipped", "flag_dropout", "flag_nan")


@dataclass(frozen=True)
class Case:
    """One simulated campaign: liner/mount variants, the encoder, other campaign.yaml values."""

    variants: tuple[str, ...] = ()
    counts_per_rev: int = 2048
    campaign: dict[str, Any] = field(default_factory=dict)
    summary: str = ""


UNSEEN_TIRE = TireSpec(
    size="225/45R17", unloaded_radius_m=0.317, liner_radius_m=0.305, nominal_pressure_kpa=240.0
)
CASES: dict[str, Case] = {
    "standard": Case(summary="the default liner, 2048 counts"),
    "excess-curvature": Case(("excess-curvature",), summary="x-extremes outside B/D at 0.6 of the peaks"),
    "asymmetric": Case(("asymmetric",), summary="the D peak 0.44 of the B peak"),
    "short-patch": Case(("short-patch",), summary="1040-3120 N at 300 kPa"),
    "reversed": Case(("reversed",), summary="sensor glued the other way round"),
    "near-index": Case(("near-index",), summary="patch straddles the index"),
    "encoder-1024": Case(counts_per_rev=1024, summary="1024 counts"),
    "encoder-4096": Case(counts_per_rev=4096, summary="4096 counts"),
    "unseen-like": Case(
        ("near-index", "excess-curvature"),
        3600,
        {"tire": UNSEEN_TIRE, "friction_coefficient": 1.0, "flattrac_rate_hz": 100.0},
        "225/45R17, 3600 counts, 100 Hz Flat-Trac, near the index, sharp excess curvature",
    ),
    # beyond the list: the variants compounded (their targets are reported, not promised)
    "excess+asymmetric": Case(("excess-curvature", "asymmetric"), summary="both at once"),
    "everything": Case(
        ("excess-curvature", "asymmetric", "short-patch", "reversed", "near-index"),
        3600,
        summary="every variant at once, 3600 counts",
    ),
}
REQUIRED = tuple(name for name in CASES if name not in ("excess+asymmetric", "everything"))


def case_runs(case: Case, all_runs: bool = False) -> list[str] | None:
    """A small cut of the smoke matrix: day 1's free rolling (step loads at 30, 60, 90 km/h, a
    triangular wave at 60), a cornering step run at 60 km/h and a driving run of day 2 (None: all)."""
    if all_runs:
        return None
    _, preset = apply_variants(case.variants, SimulatorConfig(), PRESETS["smoke"])
    plan = build_plan(preset)
    day1, day2 = preset.days[0], preset.days[1]
    runs = [r.run_id for r in plan if r.day == day1 and r.maneuver == "free_rolling" and r.profile == "step"]
    runs += [r.run_id for r in plan if r.day == day1 and r.profile == "triangular" and r.speed_kph == 60][:1]
    cornering = [
        r.run_id for r in plan if r.day == day2 and r.maneuver == "cornering" and r.profile == "step"
    ]
    runs += [r for r in cornering if "_v060_" in r][1:2]
    runs += [r.run_id for r in plan if r.day == day2 and r.maneuver == "driving"][:1]
    return runs


def simulate_case(
    case: Case, folder: Path, seed: int = 11, all_runs: bool = False, config: SimulatorConfig | None = None
) -> tuple[Path, Path]:
    """The case's campaign and its ground truth, written under ``folder``."""
    spec = replace(default_campaign("smoke", encoder_counts_per_rev=case.counts_per_rev), **case.campaign)
    simulate(
        "smoke", seed, folder / "campaign", folder / "truth", force=True, config=config, campaign=spec,
        runs=case_runs(case, all_runs), variants=case.variants,
    )  # fmt: skip
    return folder / "campaign", folder / "truth"


def evaluate_run(campaign: Path, truth: Path, run: str, params: FeatureParams | None = None) -> pl.DataFrame:
    """One run featurized and matched to its true passages (one row per revolution found)."""
    signals, forces, info = load_run(campaign, truth, run)
    frame = featurize_run(signals, forces, info, params).frame
    matched = match_truth(frame, truth_revolutions(truth, run), signals.sample_rate_hz)
    wrap = lambda e: (e + 180.0) % 360.0 - 180.0  # noqa: E731 — angles near the index wrap
    return matched.with_columns(
        error_deg=wrap(pl.col("c_deg") - pl.col("true_mid_deg")),
        axle_error_deg=wrap(pl.col("c_deg") - pl.col("true_encoder_center_deg")),
        trusted=~pl.col("flag_patch_not_found") & ~pl.col("flag_patch_doubtful"),
        eligible=pl.col("true_window_complete")
        & ~pl.col("true_dropout_in_window")
        & ~pl.any_horizontal(*_DAMAGE),
    )


def _percentile(values: np.ndarray, q: float) -> float:
    """NaN for no values (a case with nothing usable fails every target instead of crashing)."""
    return float(np.percentile(values, q)) if values.size else float("nan")


def evaluate_case(campaign: Path, truth: Path) -> dict[str, Any]:
    """The case's figures over all its runs (see the module docstring)."""
    runs = sorted(p.stem for p in campaign.glob("*/*.tdms"))
    frames = [evaluate_run(campaign, truth, run) for run in runs]
    m = pl.concat(frames, how="diagonal_relaxed")
    true_passages = pl.read_parquet(truth / "revolutions.parquet").filter(pl.col("window_complete")).height
    usable = m.filter(pl.col("usable"))
    error = usable["error_deg"].abs().to_numpy()
    gap = m.filter(pl.col("trusted"))["witness_gap_deg"].to_numpy()
    eligible = m.filter(pl.col("eligible"))
    return {
        "runs": len(runs),
        "true_passages": true_passages,
        "revolutions": m.height,
        "usable": usable.height,
        "c_error_median_deg": _percentile(error, 50),
        "c_error_p95_deg": _percentile(error, 95),
        "c_error_max_deg": _percentile(error, 100),
        "c_axle_error_median_deg": _percentile(usable["axle_error_deg"].abs().to_numpy(), 50),
        "usable_over_2_deg": int((error > ERROR_LIMIT_DEG).sum()),
        "detectable": eligible.height,
        "found_trusted_share": float(eligible["trusted"].mean() or 0.0),
        "gap_median_deg": _percentile(gap, 50),
        "gap_p95_deg": _percentile(np.abs(gap), 95),
        "doubtful": int(m["flag_patch_doubtful"].sum()),
        "doubtful_runs": sorted({r for r in m.filter(pl.col("run_patch_problem").is_not_null())["run"]}),
    }


def meets_targets(result: dict[str, Any]) -> bool:
    return (
        result["c_error_median_deg"] <= TARGET_MEDIAN_DEG
        and result["c_error_p95_deg"] <= TARGET_P95_DEG
        and result["usable_over_2_deg"] == 0
        and result["found_trusted_share"] >= TARGET_FOUND
    )


def markdown(results: dict[str, dict[str, Any]]) -> str:
    lines = [
        "| case | runs | usable | C error median / p95 (°) | vs the axle, median (°) | usable > 2° off "
        "| detectable found and trusted | witnesses' gap, median / p95 (°) | targets |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        error = f"{r['c_error_median_deg']:.2f} / {r['c_error_p95_deg']:.2f}"
        gap = f"{r['gap_median_deg']:+.2f} / {r['gap_p95_deg']:.2f}"
        found = f"{100 * r['found_trusted_share']:.1f} % of {r['detectable']}"
        verdict = "✓" if meets_targets(r) else "✗"
        lines.append(
            f"| {name} | {r['runs']} | {r['usable']} | {error} | {r['c_axle_error_median_deg']:.2f} "
            f"| {r['usable_over_2_deg']} | {found} | {gap} | {verdict} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--all-runs", action="store_true", help="every run of the smoke preset, not a cut")
    args = parser.parse_args()
    results: dict[str, dict[str, Any]] = {}
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-patch-variants-") as tmp:
        for name, case in CASES.items():
            campaign, truth = simulate_case(case, Path(tmp) / name, args.seed, args.all_runs)
            results[name] = {"summary": case.summary, **evaluate_case(campaign, truth)}
            print(f"{name}: {results[name]['usable']} usable revolutions", flush=True)
    table = markdown(results)
    print(table)
    write_report(
        "patch-variants",
        {
            "seed": args.seed,
            "all_runs": args.all_runs,
            "targets": {
                "c_error_median_deg": TARGET_MEDIAN_DEG,
                "c_error_p95_deg": TARGET_P95_DEG,
                "usable_over_2_deg": 0,
                "found_trusted_share": TARGET_FOUND,
            },
            "cases": results,
            "table": table,
            "seconds": time.perf_counter() - started,
        },
    )


if __name__ == "__main__":
    main()
