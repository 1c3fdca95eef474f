"""The features against the simulator's ground truth: where C is, how the B–D span follows the patch,
what the 400 Hz filter does to both (measured and pinned, not hidden), and the labels.

"True centre" has two readings, both reported in docs/features.md: the ground truth's C is the
passage under the axle (``encoder_center_deg``); the patch itself (the midpoint of its true edges
B and D) wanders ±0.3° around it from revolution to revolution when the simulator's edge jitter is
on. B and D are all the method sees, so with all effects on C is held to the true patch midpoint.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import polars as pl
import pytest

from tirelake.features.run import featurize_run
from tirelake.rig.simulator import default_campaign, simulate

from .conftest import NOISY_RUNS, SEED, SPEED_RUNS, clean_config, sim_runs

FS = 10_000.0
SPEED = {"d1_fr_v030_step": 30, "d1_fr_v060_step": 60, "d1_fr_v090_step": 90}
# The filter's own bias of the B–D span (measured on an ideal sensor, 400 Hz, order 4; docs/features.md).
SPAN_BIAS_DEG = {30: -0.023, 60: -0.063, 90: -0.100}
LOAD_CELL_NOISE_N = {"fz_n": 25.0, "fy_n": 20.0, "fx_n": 20.0}  # 0.1 % of full scale (simulator defaults)


def _matched(campaign: tuple, run: str) -> tuple[pl.DataFrame, pl.DataFrame]:
    folder, truth = campaign
    signals, forces, info = sim_runs.load_run(folder, truth, run)
    frame = featurize_run(signals, forces, info).frame
    return frame, sim_runs.match_truth(frame, sim_runs.truth_revolutions(truth, run), FS)


@pytest.fixture(scope="module")
def clean(clean_campaign) -> dict[str, tuple[pl.DataFrame, pl.DataFrame]]:
    return {run: _matched(clean_campaign, run) for run in SPEED_RUNS}


@pytest.fixture(scope="module")
def noisy(noisy_campaign) -> dict[str, tuple[pl.DataFrame, pl.DataFrame]]:
    return {run: _matched(noisy_campaign, run) for run in NOISY_RUNS}


@pytest.fixture(scope="module")
def ideal(ideal_campaign) -> dict[str, tuple[pl.DataFrame, pl.DataFrame]]:
    return {run: _matched(ideal_campaign, run) for run in SPEED_RUNS}


def _usable(matched: pl.DataFrame) -> pl.DataFrame:
    out = matched.filter(pl.col("usable"))
    assert out.height >= 10
    return out


@pytest.mark.parametrize("run", SPEED_RUNS)
def test_centre_within_half_a_degree_on_clean_runs(clean, run: str) -> None:
    m = _usable(clean[run][1])
    error = (m["c_deg"] - m["true_encoder_center_deg"]).to_numpy()
    assert np.abs(error).max() < 0.5, f"{SPEED[run]} km/h: C off by up to {np.abs(error).max():.3f}°"


@pytest.mark.parametrize("run", NOISY_RUNS)
def test_centre_within_one_degree_with_every_noise_effect_on(noisy, run: str) -> None:
    m = _usable(noisy[run][1])
    to_patch = (m["c_deg"] - m["true_mid_deg"]).to_numpy()
    to_axle = (m["c_deg"] - m["true_encoder_center_deg"]).to_numpy()
    assert np.abs(to_patch).max() < 1.0, f"{run}: C off the true patch by up to {np.abs(to_patch).max():.3f}°"
    assert np.abs(to_axle).mean() < 0.6  # the patch itself wanders ±0.3° about the axle


@pytest.mark.parametrize("run", SPEED_RUNS)
def test_span_grows_with_the_true_patch_length(clean, run: str) -> None:
    m = _usable(clean[run][1]).with_columns(step=(pl.col("true_load_cmd_n") / 100).round() * 100)
    steps = m.group_by("step").agg(
        pl.len(), pl.col("patch_angle_deg").mean(), pl.col("true_half_length_m").mean()
    )
    steps = steps.filter(pl.col("len") >= 3).sort("true_half_length_m")
    assert steps.height >= 3  # 2080, 4160 and 6240 N held
    assert np.all(np.diff(steps["patch_angle_deg"].to_numpy()) > 1.0)
    rho = np.corrcoef(m["patch_angle_deg"].to_numpy(), m["true_half_length_m"].to_numpy())[0, 1]
    assert rho > 0.99


@pytest.mark.parametrize("run", SPEED_RUNS)
def test_the_filter_bias_of_the_span_per_speed_is_what_docs_say(ideal, run: str) -> None:
    """400 Hz pulls B and D towards C by a few hundredths of a degree, more the faster the wheel."""
    m = _usable(ideal[run][1])
    span_bias = (m["patch_angle_deg"] - m["true_entry_deg"] - m["true_exit_deg"]).mean()
    centre_bias = (m["c_deg"] - m["true_encoder_center_deg"]).mean()
    assert span_bias == pytest.approx(SPAN_BIAS_DEG[SPEED[run]], abs=0.02)
    assert abs(centre_bias) < 0.03  # on an ideal sensor the filter moves B and D alike: C stays


def test_with_a_tilted_sensor_c_does_not_move_with_speed(clean) -> None:
    """The day's mount tilt leaks the radial dip into ax (its depth grows with speed²); through 400 Hz
    that shifted the B–D midpoint by +0.36° at 90 km/h. The leak, measured from the synchronous
    average, is removed before B and D are looked for, so C stays put at every speed."""
    bias = {
        SPEED[r]: (_usable(clean[r][1])["c_deg"] - _usable(clean[r][1])["true_encoder_center_deg"]).mean()
        for r in SPEED_RUNS
    }
    assert max(abs(b) for b in bias.values()) < 0.12, bias
    leak = {r: clean[r][0]["witness_gap_deg"].drop_nulls().abs().median() for r in SPEED_RUNS}
    assert max(leak.values()) < 0.1, leak  # the two witnesses agree to a tenth of a degree


def test_labels_equal_the_true_window_means_with_ideal_load_cells(clean) -> None:
    for run in SPEED_RUNS:
        m = _usable(clean[run][1])
        for force in ("fz_n", "fy_n", "fx_n"):
            error = (m[force] - m[f"true_{force.removesuffix('_n')}_window_n"]).abs()
            assert error.quantile(0.9) < 1.0, (
                f"{run} {force}: 90 % of labels within {error.quantile(0.9):.2f} N"
            )
            assert error.max() < 15.0  # at the load steps' slew, linear interpolation of 200 Hz samples


@pytest.mark.parametrize("run", NOISY_RUNS)
def test_labels_within_the_load_cell_noise(noisy, run: str) -> None:
    m = _usable(noisy[run][1])
    for force, sigma in LOAD_CELL_NOISE_N.items():
        error = (m[force] - m[f"true_{force.removesuffix('_n')}_window_n"]).to_numpy()
        rms = float(np.sqrt(np.mean(error**2)))
        # noise, plus the Flat-Trac's causal 30 Hz filter lagging the once-per-revolution force variation
        assert rms < 2.0 * sigma, f"{run} {force}: rms {rms:.1f} N against {sigma} N of noise"


def test_conditions_come_from_the_flat_trac_and_the_plan(clean) -> None:
    frame, _ = clean["d1_fr_v060_step"]
    usable = frame.filter(pl.col("usable"))
    assert usable["belt_speed_kph"].mean() == pytest.approx(60.0, abs=0.2)
    assert usable["pressure_kpa"].mean() == pytest.approx(220.0, abs=1.0)
    assert usable["speed_kph"].mean() == pytest.approx(60.0, rel=0.05)  # ω × unloaded radius
    assert set(usable["load_setpoint_n"].drop_nulls().unique().to_list()) == {2080.0, 4160.0, 6240.0}
    assert usable["maneuver"].unique().to_list() == ["free_rolling"]
    revolutions = frame["revolution"].to_numpy()
    assert np.all(np.diff(revolutions) == 1)  # one row per revolution, in order, none twice


def test_other_rates_and_counts_per_revolution(tmp_path) -> None:
    """Nothing assumes 10 kHz or 2048 counts: a 20 kHz DAQ with a 4096-count encoder."""
    campaign = replace(default_campaign("smoke"), daq_rate_hz=20_000.0, encoder_counts_per_rev=4096)
    simulate("smoke", SEED, tmp_path / "c", truth=tmp_path / "t", config=clean_config(), campaign=campaign,
             runs=["d1_fr_v060_step"])  # fmt: skip
    signals, forces, info = sim_runs.load_run(tmp_path / "c", tmp_path / "t", "d1_fr_v060_step")
    assert signals.sample_rate_hz == 20_000.0 and signals.counts_per_rev == 4096
    frame = featurize_run(signals, forces, info).frame
    m = _usable(
        sim_runs.match_truth(frame, sim_runs.truth_revolutions(tmp_path / "t", "d1_fr_v060_step"), 20_000.0)
    )
    assert (m["c_deg"] - m["true_encoder_center_deg"]).abs().max() < 0.5
    assert (m["fz_n"] - m["true_fz_window_n"]).abs().quantile(0.9) < 1.0
