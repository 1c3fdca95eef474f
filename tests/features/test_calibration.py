"""The sensor's self-calibration against the simulator's truth, and the installations it finds.

One smoke campaign, every effect of the simulator on, the sensor re-glued before one run in the
middle of day 2 (``simulate(reglue=...)``): the apparent tilt and the radial→lateral leak of every
run against the truth's sensor matrix, the installations found against where the gluings really
changed, and the windows corrected (the radial signal no longer leaks into ay on free rolling).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from tirelake.features.calibration import CalibrationParams, SensorCalibration, estimate_calibration
from tirelake.features.installation import assign_installations
from tirelake.features.params import FeatureParams
from tirelake.features.run import featurize_run
from tirelake.lake.catalog import connect
from tirelake.lake.location import as_lake
from tirelake.rig.simulator import simulate
from tirelake.steps.featurize import featurize_campaign, lake_campaigns, load_run, plan_runs
from tirelake.steps.ingest import ingest_campaign

SEED = 7
REGLUED = "d2_co_v060_fz2080_step"  # mid-day 2
TILT_TOLERANCE_DEG = 0.3  # the bar; measured worst 0.20° (docs/features.md "Self-calibration")
LEAK_TOLERANCE = 0.005  # the bar; measured worst 0.39 % (a 30 km/h driving run)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, pl.DataFrame]:
    root = tmp_path_factory.mktemp("calibration")
    simulate("smoke", seed=SEED, out=root / "camp", truth=root / "truth", reglue=[REGLUED])
    ingest_campaign(root / "camp", str(root / "lake"))
    lake = as_lake(root / "lake")
    featurize_campaign(lake, lake_campaigns(lake)[0], FeatureParams())
    return root, pl.read_parquet(root / "truth" / "runs.parquet")


def _calibrations(root: Path) -> pl.DataFrame:
    """The table as ``tirelake query`` sees it (DuckDB over the lake)."""
    con = connect(root / "lake")
    try:
        return con.sql("SELECT * FROM sensor_calibration ORDER BY day, start_time_s").pl()
    finally:
        con.close()


def test_tilt_and_radial_leak_match_the_truth_on_every_run(campaign) -> None:
    root, truth = campaign
    rows = _calibrations(root).join(truth, on="run", suffix="_true")
    assert rows.height == truth.height == 46
    assert rows["corrected"].all() and rows["problem"].is_null().all()
    tilt_error = (rows["tilt_deg"] - rows["apparent_tilt_deg"]).abs()
    leak_error = (rows["leak_radial_to_lateral"] - rows["leak_radial_to_lateral_true"]).abs()
    assert tilt_error.max() < TILT_TOLERANCE_DEG, rows.filter(tilt_error == tilt_error.max())["run"]
    assert leak_error.max() < LEAK_TOLERANCE
    # the leaks are several % where the truth says so: a zero estimate would not pass
    assert rows["leak_radial_to_lateral_true"].abs().max() > 0.03
    gain_error = (rows["gain_radial"] - rows["gain_radial_true"]).abs()
    assert gain_error.max() < 0.015  # the per-run gain error is ±2 %


def test_installations_change_where_the_sensor_was_glued_again(campaign) -> None:
    root, truth = campaign
    rows = _calibrations(root)
    starts = rows.filter(pl.col("installation_change").is_not_null())["run"].to_list()
    first_of_day = rows.group_by("day", maintain_order=True).first()["run"].to_list()
    assert starts == [first_of_day[0], first_of_day[1], REGLUED, first_of_day[2]]  # in time order
    assert rows["installation"].max() == 4
    assert rows["drift"].is_null().all()
    # the truth agrees: within an installation the mount is one
    joined = rows.join(truth, on="run")
    for _, group in joined.group_by("installation"):
        assert group["mount_tilt_deg"].n_unique() == 1


def test_a_slow_creep_is_drift_not_a_new_installation() -> None:
    rows = [
        {
            "day": "2019-06-10", "run": f"r{k}", "start_time_s": 100.0 * k, "problem": None,
            "leak_radial_to_lateral": 0.02 + 0.006 * k, "leak_radial_to_lateral_sd": 0.001,
            "leak_radial_to_circumferential": 0.04, "leak_radial_to_circumferential_sd": 0.001,
            "patch_centre_deg": 180.0,
        }
        for k in range(6)
    ]  # fmt: skip
    out = assign_installations(rows)
    assert [r["installation"] for r in out] == [1] * 6
    assert [r["drift"] is not None for r in out] == [False, False, False, True, True, True]
    assert "drifting since run r0" in out[-1]["drift"]
    jump = [*rows[:3], {**rows[3], "leak_radial_to_lateral": 0.08}]
    assert [r["installation"] for r in assign_installations(jump)] == [1, 1, 1, 2]


def test_the_corrected_windows_no_longer_carry_the_radial_leak(campaign) -> None:
    """Free rolling has no lateral force: ay should not follow az. As read it does, by the leak."""
    root, truth = campaign
    lake = as_lake(root / "lake")
    job = next(j for j in plan_runs(lake, lake_campaigns(lake)[0]) if j.run == "d2_fr_v060_step")
    signals, forces, info = load_run(lake, job)
    leak = truth.filter(pl.col("run") == job.run)["leak_radial_to_lateral"][0]
    slopes = {}
    for on in (True, False):
        frame = featurize_run(signals, forces, info, FeatureParams(self_calibrate=on)).frame
        frame = frame.filter(pl.col("usable"))
        ay, az = np.stack(frame["ay_win"].to_numpy()), np.stack(frame["az_win"].to_numpy())
        slopes[on] = float(np.polyfit(az.ravel(), ay.ravel(), 1)[0])
    assert abs(leak) > 0.03
    assert slopes[False] == pytest.approx(leak, abs=0.01)
    assert abs(slopes[True]) < 0.01


def test_correct_then_uncorrect_gives_back_what_the_sensor_read() -> None:
    rng = np.random.default_rng(1)
    matrix = np.array([[-1.0, 0.02, 0.05], [-0.03, -0.99, 0.04], [0.01, 0.02, 1.02]])
    offsets = np.array([0.1, -0.05, 0.08])
    c = SensorCalibration(matrix, offsets, np.zeros((3, 3)), np.zeros(3), matrix[:, 0], np.zeros(3),
                          1.0, 0.01, 1000, 10)  # fmt: skip
    m = rng.normal(size=(3, 500)).astype(np.float32) * 50
    corrected = np.stack(c.correct(*m))
    assert np.allclose(matrix @ corrected + offsets[:, None], m, atol=1e-3)
    assert np.allclose(c.uncorrect(corrected), m, atol=1e-3)


def _free_rolling(root: Path):
    lake = as_lake(root / "lake")
    job = next(j for j in plan_runs(lake, lake_campaigns(lake)[0]) if j.run == "d1_fr_v060_step")
    return load_run(lake, job)


def test_an_unknown_liner_radius_or_an_impossible_offset_is_refused_with_its_reason(campaign) -> None:
    root, _ = campaign
    signals, forces, info = _free_rolling(root)
    no_radius = featurize_run(replace(signals, liner_radius_m=math.nan), forces, info)
    assert "tire.liner_radius_m" in no_radius.calibration["problem"]
    assert not no_radius.calibration["corrected"] and no_radius.usable == 0  # doubtful, not silently raw
    shifted = replace(signals, ay=signals.ay + np.float32(30.0))
    refused = featurize_run(shifted, forces, info)
    assert not refused.calibration["corrected"]
    assert "self-calibration failed" in refused.run_problem


def test_the_estimator_sees_an_ideal_sensor_as_ideal(campaign) -> None:
    """The same run, its axes turned back with the truth's matrix: tilt and leaks ≈ 0, gain ≈ 1."""
    root, truth = campaign
    signals, _, _ = _free_rolling(root)
    matrix = np.array(truth.filter(pl.col("run") == "d1_fr_v060_step")["sensor_matrix"][0]).reshape(3, 3)
    ideal = np.linalg.inv(matrix) @ np.stack([signals.ax, signals.ay, signals.az]).astype(np.float64)
    encoder = np.asarray(signals.encoder)
    cpr = signals.counts_per_rev
    rate = (encoder[-1] - encoder[0]) / (encoder.size - 1)
    omega = np.full(encoder.size, rate * signals.sample_rate_hz * 2 * math.pi / cpr)
    centre = (encoder[np.argmin(np.convolve(ideal[2], np.ones(50) / 50, "same")[: int(cpr / rate)])]) % cpr
    c = estimate_calibration(*ideal, encoder, cpr, float(centre), omega, signals.liner_radius_m,
                             signals.quality != 0, 1, CalibrationParams())  # fmt: skip
    assert c.trusted, c.problem
    assert c.tilt_deg < 0.3 and abs(c.leak(1, 2)) < 0.004 and c.radial_gain == pytest.approx(1.0, abs=0.01)


def test_the_uncorrected_windows_are_the_sensors_own(campaign) -> None:
    """``report.calibration_effect.uncorrected`` turns the stored windows back: the leak reappears."""
    from tirelake.report.calibration_effect import uncorrected
    from tirelake.steps.train import revolutions_for

    root, truth = campaign
    revolutions, _, _ = revolutions_for(as_lake(root / "lake"), None, 71)
    run = "d2_fr_v060_step"
    rows = revolutions.filter((pl.col("run") == run) & pl.col("usable"))
    raw = uncorrected(rows, _calibrations(root)).filter(pl.col("usable"))
    leak = truth.filter(pl.col("run") == run)["leak_radial_to_lateral"][0]

    def slope(frame: pl.DataFrame) -> float:
        ay, az = np.stack(frame["ay_win"].to_numpy()), np.stack(frame["az_win"].to_numpy())
        return float(np.polyfit(az.ravel(), ay.ravel(), 1)[0])

    assert raw.height == rows.height and raw.schema == rows.schema
    assert abs(slope(rows)) < 0.01 and slope(raw) == pytest.approx(leak, abs=0.01)


def test_the_report_draws_and_tables_the_installations(campaign, tmp_path) -> None:
    from tirelake.report import installations

    root, _ = campaign
    rows = installations.read(as_lake(root / "lake"), "sim-pirelli-205-40r18-smoke")
    assert rows is not None and rows.height == 46
    text = installations.markdown(rows)
    assert text.count("\n| ") == 1 + 4  # the header and one row per installation
    assert REGLUED in text
    assert installations.figure(rows, tmp_path / "installation.png").stat().st_size > 10_000
    csv = pl.read_csv(installations.write_csv(rows, tmp_path / "installation.csv"))
    assert csv["installation"].to_list() == rows["installation"].to_list()
    assert installations.read(as_lake(tmp_path / "no-lake"), "x") is None


def test_simulating_a_reglue_of_an_unknown_run_is_refused(tmp_path) -> None:
    from tirelake.errors import BadInputError

    with pytest.raises(BadInputError, match="no_such_run"):
        simulate("smoke", seed=SEED, out=tmp_path / "camp", runs=["d1_fr_v030_step"], reglue=["no_such_run"])
    assert not (tmp_path / "camp").exists()


def test_the_correction_is_what_lets_a_model_hold_on_a_day_it_never_saw(campaign) -> None:
    """The physics baseline for Fy, day held out: the uncorrected windows carry each gluing's leak."""
    from tirelake.config import load_params
    from tirelake.report.calibration_effect import markdown, measure
    from tirelake.steps.train import revolutions_for

    root, _ = campaign
    revolutions, _, _ = revolutions_for(as_lake(root / "lake"), None, 71)
    train = load_params()["train"]
    document = measure(revolutions, _calibrations(root), train, methods=("physics",), forces=("Fy",))
    (row,) = document["rows"]
    assert row["corrected"]["lodo"] < 0.5 * row["uncorrected"]["lodo"]  # measured 3.4 % vs 21.3 %
    assert row["corrected"]["lodo"] < 2.0 * row["corrected"]["paper"]
    assert document["installations"] == 4 and "| Fy | physics |" in markdown(document)


def test_the_corrected_side_is_read_from_the_training_stage_only_when_it_is_the_same_experiment(
    campaign, tmp_path
) -> None:
    """calibration-effect takes the train stage's corrected numbers instead of fitting them twice,
    but only from a training on the same revolutions, seed and parameters."""
    import json

    from tirelake.config import load_params
    from tirelake.report.calibration_effect import measure, trained_corrected
    from tirelake.steps.train import revolutions_for, train_force_method

    root, _ = campaign
    lake = as_lake(root / "lake")
    revolutions, _, data_hash = revolutions_for(lake, None, 71)
    params = load_params()
    train = params["train"]
    models = tmp_path / "models"
    train_force_method(lake, "Fy", "physics", track=False, out_root=models, params=params)
    known = trained_corrected(models, revolutions, data_hash, train, ("physics",), ("Fy",))
    refit = measure(revolutions, _calibrations(root), train, methods=("physics",), forces=("Fy",))
    reused = measure(revolutions, _calibrations(root), train, ("physics",), ("Fy",), corrected=known)
    assert set(known) == {("Fy", "physics")}
    assert reused["rows"] == refit["rows"]  # the same experiment: the same numbers, fitted once
    assert trained_corrected(models, revolutions, "another-hash", train, ("physics",), ("Fy",)) == {}
    reseeded = {**train, "random_state": 1}
    assert trained_corrected(models, revolutions, data_hash, reseeded, ("physics",), ("Fy",)) == {}
    other = {**train, "physics": {"alphas": [0.5, 5.0]}}
    path = models / "Fy-physics" / "metrics.json"
    assert json.loads(path.read_text())["random_state"] == train.get("random_state", 0)
    assert trained_corrected(models, revolutions, data_hash, other, ("physics",), ("Fy",)) == {}
