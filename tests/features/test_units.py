"""The features' building blocks on synthetic inputs whose answer is known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tirelake.errors import BadInputError
from tirelake.features.encoder import fit_lines
from tirelake.features.filters import kernel_reach, lowpass_segments, segment_length, zero_phase_lowpass
from tirelake.features.labels import interval_means, load_setpoint
from tirelake.features.params import FeatureParams
from tirelake.features.revolutions import (
    ENCODER_COUNTS,
    EXTRA_INDEX,
    MISSING_INDEX,
    SPEED_JUMP,
    build_revolution_grid,
    index_pulses,
)
from tirelake.rig.test_plan import Setpoints

FS = 10_000.0


def encoder_run(cpr: int, rev_per_s: float, seconds: float, index_at: int = 0, speed=None):
    """Counts and index of a wheel turning at ``rev_per_s``; the index fires at count ``index_at`` mod cpr."""
    n = int(seconds * FS)
    t = np.arange(n) / FS
    turns = 0.37 + (rev_per_s * t if speed is None else np.cumsum(speed) / FS)
    counts = np.floor(turns * cpr).astype(np.int64)
    index = np.zeros(n, np.uint8)
    shifted = np.floor_divide(counts - index_at, cpr)
    index[1:] = shifted[1:] > shifted[:-1]
    return counts.astype(np.int32), index, turns


# ------------------------------------------------------------------------------------------ filter


def test_segment_filter_equals_the_whole_signal_filter_inside_its_margin() -> None:
    rng = np.random.default_rng(3)
    x = (np.cumsum(rng.normal(size=50_000)) * 0.05 + rng.normal(size=50_000)).astype(np.float32)
    whole = zero_phase_lowpass(x, FS)
    margin = kernel_reach(FS, 400.0, 4, 1e-4)
    n = segment_length(2 * margin + 101)
    starts = np.arange(1000, 48_000, 1777)
    segments = np.stack([x[s : s + n] for s in starts])
    mine = lowpass_segments(segments, FS)
    reference = np.stack([whole[s : s + n] for s in starts])
    assert np.abs(mine - reference)[:, margin:-margin].max() < 1e-3
    assert 60 < margin < 120  # about 9 time constants of the Butterworth's slowest pole


def test_reach_scales_with_the_sample_rate() -> None:
    assert kernel_reach(20_000.0, 400.0, 4, 1e-4) == pytest.approx(
        2 * kernel_reach(FS, 400.0, 4, 1e-4), abs=2
    )


# ----------------------------------------------------------------------------------------- encoder


def test_line_fit_recovers_the_angle_between_counts() -> None:
    counts, _, turns = encoder_run(2048, 8.0, 1.0)
    centres = np.arange(500, 9500, 731)
    lines = fit_lines(counts, centres, 40)
    true = turns[centres] * 2048
    assert np.abs(lines.offset - true).max() < 0.05  # counts: 0.01° at 2048 cpr
    assert np.allclose(lines.rate, 8.0 * 2048 / FS, rtol=1e-3)
    assert not lines.glitch.any()
    damaged = counts.copy()
    damaged[centres[3] : centres[3] + 5] -= 30
    assert np.flatnonzero(fit_lines(damaged, centres, 40).glitch).tolist() == [3]


# ------------------------------------------------------------------------------------- revolutions


@pytest.mark.parametrize("cpr", [1024, 2048, 4096])
@pytest.mark.parametrize("index_at", [0, 777])
def test_revolutions_of_a_clean_encoder(cpr: int, index_at: int) -> None:
    counts, index, _ = encoder_run(cpr, 12.0, 2.0, index_at)
    grid = build_revolution_grid(counts, index, cpr, FeatureParams())
    pulses = index_pulses(index)
    assert grid.n_boundaries == pulses.size
    assert not grid.irregular.any() and not grid.inferred.any()
    assert np.allclose(np.diff(grid.boundary_counts), cpr)
    off = np.mod(grid.boundary_counts - index_at + cpr / 2, cpr) - cpr / 2  # circular distance, counts
    assert np.abs(off).max() * 360.0 / cpr < 0.1  # degrees: a steady synthetic speed samples few phases
    lead = pulses - grid.boundary_samples  # the index fired within the sample interval before its pulse
    assert lead.min() > -0.1 and lead.max() < 1.1


def test_a_missing_index_pulse_is_inferred_and_both_revolutions_flagged() -> None:
    counts, index, _ = encoder_run(2048, 12.0, 2.0)
    pulses = index_pulses(index)
    index[pulses[7]] = 0
    grid = build_revolution_grid(counts, index, 2048, FeatureParams())
    assert grid.n_boundaries == pulses.size  # the numbering does not shift
    assert grid.inferred[7] and grid.inferred.sum() == 1
    assert np.flatnonzero(grid.irregular).tolist() == [6, 7]
    assert all(grid.irregular[k] & MISSING_INDEX for k in (6, 7))


def test_an_extra_index_pulse_flags_its_revolution_only() -> None:
    counts, index, _ = encoder_run(2048, 12.0, 2.0)
    pulses = index_pulses(index)
    index[(pulses[4] + pulses[5]) // 2] = 1
    grid = build_revolution_grid(counts, index, 2048, FeatureParams())
    assert grid.n_boundaries == pulses.size
    assert np.flatnonzero(grid.irregular).tolist() == [4]
    assert grid.irregular[4] & EXTRA_INDEX


def test_lost_counts_flag_the_revolution_they_were_lost_in() -> None:
    counts, index, _ = encoder_run(2048, 12.0, 2.0)
    pulses = index_pulses(index)
    damaged = counts.copy()
    damaged[(pulses[9] + pulses[10]) // 2 :] += 40  # the counter jumped: 7° gained for good
    grid = build_revolution_grid(damaged, index, 2048, FeatureParams())
    assert np.flatnonzero(grid.irregular).tolist() == [9]
    assert grid.irregular[9] & ENCODER_COUNTS


def test_a_speed_jump_is_flagged() -> None:
    n = int(2.0 * FS)
    speed = np.full(n, 12.0)
    counts, index, _ = encoder_run(2048, 12.0, 2.0, speed=speed)
    pulses = index_pulses(index)
    speed[pulses[10] : pulses[11]] = 13.0  # one revolution 8 % fast (samples lost by the DAQ, say)
    counts, index, _ = encoder_run(2048, 12.0, 2.0, speed=speed)
    grid = build_revolution_grid(counts, index, 2048, FeatureParams())
    flagged = np.flatnonzero(grid.irregular & SPEED_JUMP)
    assert 10 in flagged and flagged.size <= 2


# ------------------------------------------------------------------------------------------ labels


def test_interval_means_are_exact_time_averages_of_the_interpolated_channel() -> None:
    t = np.arange(0.0, 1.0, 0.005)  # 200 Hz
    values = np.column_stack([np.sin(7 * t), 3.0 + t**2])
    t0 = np.array([0.1003, 0.2501, 0.5, 0.7])
    t1 = t0 + np.array([0.004, 0.0031, 0.05, 0.0005])  # shorter and longer than a sample
    mine = interval_means(t, values, t0, t1)
    for k in range(t0.size):
        dense = np.linspace(t0[k], t1[k], 20_001)
        expected = [
            np.trapezoid(np.interp(dense, t, values[:, c]), dense) / (t1[k] - t0[k]) for c in range(2)
        ]
        assert mine[k] == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_interval_means_leave_out_what_they_cannot_know() -> None:
    t = np.arange(0.0, 1.0, 0.005)
    values = np.ones((t.size, 1))
    values[100] = np.nan
    t0 = np.array([-0.01, 0.499, 0.3, 0.993])
    means = interval_means(t, values, t0, t0 + 0.004)[:, 0]
    assert math.isnan(means[0])  # before the recording
    assert math.isnan(means[1])  # touches the NaN sample at 0.5 s
    assert means[2] == pytest.approx(1.0)
    assert math.isnan(means[3])  # past the recording's end


def test_load_setpoint_is_the_nearest_step_and_none_for_a_ramp() -> None:
    fz = np.array([2100.0, 4000.0, 6300.0, np.nan])
    steps = load_setpoint(Setpoints.parse("2080|4160|6240"), fz)
    assert steps[:3].tolist() == [2080.0, 4160.0, 6240.0] and math.isnan(steps[3])
    assert np.isnan(load_setpoint(Setpoints.parse("2080:6240"), fz)).all()
    assert load_setpoint(Setpoints.parse("4160"), fz).tolist() == [4160.0] * 4


# ------------------------------------------------------------------------------------------ params


def test_params_from_params_yaml_name_the_bad_key() -> None:
    assert FeatureParams.from_mapping({"cutoff_hz": 300, "lake": "x"}).cutoff_hz == 300.0
    assert FeatureParams().n_points == 71
    assert FeatureParams(window_deg=40.0, step_deg=1.0).n_points == 41
    with pytest.raises(BadInputError, match=r"featurize\.cutof_hz"):
        FeatureParams.from_mapping({"cutof_hz": 300})
    with pytest.raises(BadInputError, match="whole number of step_deg"):
        FeatureParams.from_mapping({"window_deg": 35, "step_deg": 0.3})
    with pytest.raises(BadInputError, match="agree_deg must be positive and at most edge_tolerance_deg"):
        FeatureParams.from_mapping({"agree_deg": 4, "edge_tolerance_deg": 3})
    with pytest.raises(BadInputError, match="max_disagree_share"):
        FeatureParams.from_mapping({"max_disagree_share": 1.5})
    with pytest.raises(BadInputError, match="radial_level_tolerance"):
        FeatureParams.from_mapping({"radial_level_tolerance": 0})
    assert FeatureParams().fingerprint() != FeatureParams(agree_deg=0.5).fingerprint()  # re-featurizes
