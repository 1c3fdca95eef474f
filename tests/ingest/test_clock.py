"""Clock alignment: sync pulses, the start pulse, pairing by second, the fit, the wheel-speed check."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import polars as pl
import pytest
import tirelake_tests_campaign_fixtures as cf  # loaded by this folder's conftest.py

from tirelake.ingest.clock import INTERVAL, ClockAlignmentError, ClockFit, fit_clocks
from tirelake.ingest.params import SyncParams, WheelSpeedParams
from tirelake.ingest.sync import find_pulses, number_pulses
from tirelake.ingest.wheel_speed import check_wheel_speed

CONFIG = cf.CampaignConfig()


def _fit(run, config=CONFIG, params: SyncParams | None = None, daq_change=None, ft_change=None) -> ClockFit:
    daq = cf.make_daq(run, config)
    ft = cf.make_flattrac(run, config)
    if daq_change:
        daq_change(daq)
    if ft_change:
        ft_change(ft)
    return fit_clocks(daq.sync, config.daq_rate_hz, ft["SYNC"], ft["ET"], params or SyncParams())


def _mapping_error(fit: ClockFit, offset: float, scale: float, t_end: float) -> float:
    t = np.array([0.0, t_end])
    return float(np.max(np.abs(fit.to_daq(t) - (offset + scale * t))))


def test_pulses_are_found_with_their_edge_intervals():
    run = cf.RunSpec("R", daq_duration_s=6.0)
    ft = cf.make_flattrac(run, CONFIG)
    train = find_pulses(ft["SYNC"], 2.5, times_s=ft["ET"])
    assert train.binary
    assert len(train) >= 5
    assert np.all(train.rise_hi_s - train.rise_lo_s == pytest.approx(0.005))
    assert np.all((train.rise_s > train.rise_lo_s) & (train.rise_s <= train.rise_hi_s))
    widths = np.sort(train.width_s)
    assert widths[-1] == pytest.approx(0.100, abs=0.006)  # the test-start pulse
    assert widths[0] == pytest.approx(0.010, abs=0.006)


def test_pulses_are_numbered_from_the_start_pulse_including_earlier_ones():
    # the DAQ starts at rig time 0.42: it records the ordinary pulses of seconds 1 and 2, then the start
    run = cf.RunSpec("R", daq_start_s=0.4213, start_pulse_s=3)
    daq = cf.make_daq(run, CONFIG)
    numbered = number_pulses(find_pulses(daq.sync, 2.5, rate_hz=CONFIG.daq_rate_hz), SyncParams())
    assert numbered is not None
    assert list(numbered.k[:3]) == [-2, -1, 0]
    assert numbered.start_s == pytest.approx((3 - 0.4213) / (1 + 20e-6), abs=1e-4)


@pytest.mark.parametrize(
    "run",
    [
        cf.RunSpec("ft-later"),
        cf.RunSpec("daq-later", daq_start_s=2.3071, ft_start_s=0.6033, daq_ppm=-15.0, ft_ppm=35.0),
        cf.RunSpec("short", daq_duration_s=5.0, ft_duration_s=4.0),
        cf.RunSpec("long", daq_duration_s=240.0, ft_duration_s=238.0, daq_ppm=31.0, ft_ppm=-44.0),
    ],
    ids=lambda r: r.run_id,
)
def test_fit_recovers_the_clocks_within_one_flattrac_period(run):
    fit = _fit(run)
    offset, scale = run.truth
    error = _mapping_error(fit, offset, scale, run.ft_duration_s)
    assert fit.method == INTERVAL
    assert error < 1.0 / CONFIG.flattrac_rate_hz
    assert error <= fit.uncertainty_s  # the uncertainty is an honest bound
    assert abs(fit.drift_ppm) < 500


def test_long_run_is_better_than_half_a_period_and_estimates_the_drift():
    run = cf.RunSpec(
        "long", daq_duration_s=900.0, ft_duration_s=898.0, daq_ppm=31.0, ft_ppm=-44.0, step_s=5.0
    )
    fit = _fit(run, replace(CONFIG, daq_rate_hz=2000.0))  # a slower DAQ keeps the test quick
    offset, scale = run.truth
    assert _mapping_error(fit, offset, scale, run.ft_duration_s) < 0.5 / CONFIG.flattrac_rate_hz
    assert fit.drift_ppm == pytest.approx((scale - 1) * 1e6, abs=5.0)


def test_other_rates_are_taken_from_the_campaign_not_assumed():
    config = replace(CONFIG, daq_rate_hz=25600.0, flattrac_rate_hz=1000.0, counts_per_rev=4096)
    run = cf.RunSpec("fast")
    fit = _fit(run, config)
    offset, scale = run.truth
    assert _mapping_error(fit, offset, scale, run.ft_duration_s) < 1.0 / config.flattrac_rate_hz


def test_filtered_sync_line_falls_back_to_least_squares_on_interpolated_edges():
    run = cf.RunSpec("filtered")

    def smear(ft):  # an analogue input filter: edges pass through intermediate levels
        s = ft.channels["SYNC"]
        ft.channels["SYNC"] = np.convolve(s, [0.25, 0.5, 0.25], mode="same")

    fit = _fit(run, ft_change=smear)
    offset, scale = run.truth
    assert fit.method == "sync-ls"
    assert _mapping_error(fit, offset, scale, run.ft_duration_s) < 1.0 / CONFIG.flattrac_rate_hz


def test_no_sync_pulses_is_an_alignment_error():
    def flat(ft):
        ft.channels["SYNC"][:] = 0.0

    with pytest.raises(ClockAlignmentError, match="holds no sync pulses"):
        _fit(cf.RunSpec("R"), ft_change=flat)


def test_no_start_pulse_is_an_alignment_error():
    def shorten_start(daq):  # the long pulse reads as an ordinary one
        t = np.arange(daq.n_samples) / CONFIG.daq_rate_hz
        rig = 0.4213 + t * (1 + 20e-6)
        daq.sync[(rig >= 3.010) & (rig < 3.2)] = 0.0

    with pytest.raises(ClockAlignmentError, match="no test-start pulse"):
        _fit(cf.RunSpec("R"), daq_change=shorten_start)


def test_too_few_pulses_is_an_alignment_error():
    with pytest.raises(ClockAlignmentError, match="at least 3"):
        _fit(cf.RunSpec("R", daq_duration_s=3.9, ft_duration_s=2.0))


def test_glitches_and_a_missing_pulse_do_not_disturb_the_fit():
    run = cf.RunSpec("R")

    def damage(daq):
        daq.sync[40000] = 5.0  # a one-sample spike: wrong width
        t = np.arange(daq.n_samples) / CONFIG.daq_rate_hz
        rig = 0.4213 + t * (1 + 20e-6)
        daq.sync[(rig >= 5.0) & (rig < 5.02)] = 0.0  # the pulse of second 5 is lost

    fit = _fit(run, daq_change=damage)
    offset, scale = run.truth
    assert fit.rejected >= 1
    assert _mapping_error(fit, offset, scale, run.ft_duration_s) < 1.0 / CONFIG.flattrac_rate_hz


def test_wheel_speed_agrees_with_a_right_fit_and_contradicts_a_second_off():
    run = cf.RunSpec("R", daq_duration_s=20.0, ft_duration_s=18.0)
    daq, ft = cf.make_daq(run, CONFIG), cf.make_flattrac(run, CONFIG)
    fit = fit_clocks(daq.sync, CONFIG.daq_rate_hz, ft["SYNC"], ft["ET"], SyncParams())
    check = check_wheel_speed(
        daq.encoder, CONFIG.daq_rate_hz, CONFIG.counts_per_rev, ft["N"], ft["ET"], fit, WheelSpeedParams()
    )
    assert check.problem is None
    assert check.rel_diff < 0.005
    assert abs(check.lag_s) < 0.01
    wrong = replace(fit, offset_s=fit.offset_s + 1.0)  # pulses paired one second apart
    check = check_wheel_speed(
        daq.encoder, CONFIG.daq_rate_hz, CONFIG.counts_per_rev, ft["N"], ft["ET"], wrong, WheelSpeedParams()
    )
    assert check.problem is not None and "paired wrongly" in check.problem
    assert check.lag_s == pytest.approx(1.0, abs=0.02)


def test_wheel_speed_with_wrong_counts_per_rev_contradicts():
    run = cf.RunSpec("R")
    daq, ft = cf.make_daq(run, CONFIG), cf.make_flattrac(run, CONFIG)
    fit = fit_clocks(daq.sync, CONFIG.daq_rate_hz, ft["SYNC"], ft["ET"], SyncParams())
    check = check_wheel_speed(
        daq.encoder, CONFIG.daq_rate_hz, 4096, ft["N"], ft["ET"], fit, WheelSpeedParams()
    )
    assert check.problem is not None and "encoder_counts_per_rev (4096)" in check.problem


def test_alignment_recovers_the_simulators_clocks(sim_template):
    """The simulator's own truth: every run mapped within one Flat-Trac period, inside its uncertainty."""
    from tirelake.lake.scan import scan_table
    from tirelake.steps.ingest import ingest_campaign

    lake = sim_template / "lake-alignment"
    summary = ingest_campaign(sim_template / "campaign", lake)
    assert {o.status for o in summary.outcomes} == {"ingested"}
    runs = scan_table(lake, "runs").collect()
    truth = pl.read_parquet(sim_template / "truth" / "runs.parquet").with_columns(pl.col("day").cast(pl.Date))
    joined = runs.join(truth, on=["campaign", "day", "run"], how="inner")
    assert joined.height == len(summary.outcomes)
    for row in joined.iter_rows(named=True):
        t = np.array([0.0, row["flattrac_duration_s"]])
        fitted = row["clock_offset_s"] + row["clock_scale"] * t
        true = row["ft_to_daq_offset_s"] + row["ft_to_daq_scale"] * t
        error = float(np.max(np.abs(fitted - true)))
        assert error < 1.0 / row["flattrac_rate_hz"], row["run"]
        assert error <= row["clock_uncertainty_s"], row["run"]


def test_the_uncertainty_bounds_the_error_for_random_clocks():
    """Random starts, drifts and lengths: the error never exceeds the stored uncertainty or a period."""
    rng = np.random.default_rng(42)
    for _ in range(40):
        duration = float(rng.uniform(5.0, 90.0))
        run = cf.RunSpec(
            "R",
            daq_start_s=float(rng.uniform(2.02, 2.98)),
            ft_start_s=float(rng.uniform(2.02, 2.98)),
            daq_ppm=float(rng.normal(0, 25)),
            ft_ppm=float(rng.normal(0, 25)),
            daq_duration_s=duration,
            ft_duration_s=duration - 0.5,
        )
        daq_rig = run.daq_start_s + np.arange(round(duration * 1000)) / 1000 * (1 + run.daq_ppm * 1e-6)
        et = np.arange(round(run.ft_duration_s * 200)) / 200
        ft_rig = run.ft_start_s + et * (1 + run.ft_ppm * 1e-6)
        fit = fit_clocks(cf.sync_line(run, daq_rig), 1000.0, cf.sync_line(run, ft_rig), et, SyncParams())
        offset, scale = run.truth
        error = _mapping_error(fit, offset, scale, run.ft_duration_s)
        assert error <= fit.uncertainty_s
        assert error < 1 / 200
