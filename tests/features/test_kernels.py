"""The compiled kernels of the hot path against the straightforward numpy they replace.

Each kernel promises numpy's answer (``features.kernels``): the same argmax on ties and NaNs, the
same float32 rounding of the windows, the same sums as ``np.bincount``, the least-squares line of
``np.polyfit``. Random inputs of random shapes, dtypes and edge cases check that promise; the
last test runs the benchmark's straightforward per-revolution loop against the whole hot path.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from benchmarks.bench_features import (
    CENTRE_TOLERANCE,
    SAMPLE_TOLERANCE,
    WINDOW_TOLERANCE_G,
    compare,
    load_runs,
    loop_patch,
    loop_run,
)

from tirelake.features.encoder import fit_lines
from tirelake.features.extract import _gather, locate_patches
from tirelake.features.kernels import angle_bins, bin_means, line_fits, patch_witnesses, read_windows
from tirelake.features.params import FeatureParams
from tirelake.features.views import stretches


def _polyfit_lines(encoder, centres, half_width, stride, tolerance):
    """One ``np.polyfit`` per centre through ``count + 0.5``, spans shifted inside the recording."""
    n = encoder.shape[0]
    lags = np.arange(-half_width, half_width + 1, stride)
    span = lags[-1] - lags[0]
    offsets, rates, glitches = [], [], []
    for c in centres:
        lo = min(max(c + lags[0], 0), max(n - 1 - span, 0))
        x = np.minimum(lo + lags - lags[0], n - 1)
        counts = encoder[x].astype(np.float64)
        rate, intercept = np.polyfit((lo - lags[0] - c) + lags, counts + 0.5, 1)
        residual = np.abs(counts + 0.5 - (intercept + rate * ((lo - lags[0] - c) + lags)))
        offsets.append(intercept)
        rates.append(rate)
        glitches.append(bool(residual.max() > tolerance or (np.diff(encoder[x]) < 0).any()))
    return np.array(offsets), np.array(rates), np.array(glitches)


@pytest.mark.parametrize("seed", range(6))
def test_line_fits_are_polyfit_lines(seed) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(300, 6000))
    dtype = (np.int32, np.int64)[seed % 2]
    encoder = np.cumsum(rng.random(n) < rng.uniform(0.3, 2.5)).astype(dtype) + int(
        rng.integers(-(10**6), 10**6)
    )
    if seed % 3 == 0:  # a jump and a step backwards somewhere
        encoder[int(rng.integers(0, n)) :] += 40
        encoder[int(rng.integers(0, n)) :] -= 3
    centres = np.sort(rng.integers(-30, n + 30, 40))
    half, stride = int(rng.integers(5, 120)), int(rng.integers(1, 5))
    lines = fit_lines(encoder, centres, half, stride, tolerance_counts=2.5)
    offset, rate, glitch = _polyfit_lines(encoder, centres, half, stride, 2.5)
    assert np.abs(lines.offset - offset).max() < 1e-7
    assert np.abs(lines.rate - rate).max() < 1e-9
    assert np.array_equal(lines.glitch, glitch)
    if seed % 3 == 0:
        assert glitch.any()  # the damage is seen, so the comparison above has teeth


def test_a_span_longer_than_the_recording_repeats_its_last_count() -> None:
    encoder = np.arange(0, 40, dtype=np.int32)
    lines = fit_lines(encoder, np.array([10, 20]), 30, 1, tolerance_counts=100.0)
    offset, rate, _ = _polyfit_lines(encoder, [10, 20], 30, 1, 100.0)
    assert np.allclose(lines.offset, offset) and np.allclose(lines.rate, rate)


def test_line_fits_kernel_reads_the_strided_points() -> None:
    encoder = (np.arange(1000) * 3).astype(np.int64)  # exactly 3 counts per sample
    offset, rate, worst, backwards = line_fits(
        encoder, np.array([100, 500]), np.array([120, 520]), 11, 4, -20
    )
    assert np.allclose(rate, 3.0) and np.allclose(worst, 0.0) and not backwards.any()
    assert np.allclose(offset, [360.5, 1560.5])  # the count at the centre, + 0.5


def _patch_row(rng, length: int, polarity: int) -> tuple[np.ndarray, np.ndarray, float]:
    """A low-passed-looking passage: a radial dip with lobes, an x S with outer extremes, noise."""
    k = np.arange(length, dtype=np.float64)
    centre = length / 2 + rng.uniform(-8, 8)
    half, width = rng.uniform(15, 40), rng.uniform(2, 6)
    level = rng.uniform(20, 200)
    step = 0.5 * (np.tanh((k - centre + half) / width) - np.tanh((k - centre - half) / width))
    lobe = np.exp(-0.5 * ((np.abs(k - centre) - half - 1.5 * width) / (3 * width)) ** 2)
    z = level * (1 - step) + rng.uniform(0.3, 1.0) * level * lobe * (1 - step)
    x = -np.gradient(z) * rng.uniform(0.05, 0.2) + 0.01 * z
    noise = rng.normal(scale=0.01 * level, size=(2, length))
    return (polarity * x + noise[0]).astype(np.float32), (z + noise[1]).astype(np.float32), level


def test_patch_witnesses_is_the_plain_loop() -> None:
    """The compiled kernel against ``benchmarks.bench_features.loop_patch``, its plain reference."""
    rng = np.random.default_rng(7)
    compared = 0
    for trial in range(300):
        polarity = 1 if trial % 2 else -1
        length = int(rng.integers(220, 320))
        x, z, level = _patch_row(rng, length, polarity)
        leak = float(rng.uniform(-0.03, 0.03))
        x = x + np.float32(leak) * z  # the kernel removes the leak again
        lo, hi = length // 2 - 60, length // 2 + 61
        tolerance = float(rng.uniform(5, 15))
        phase = SimpleNamespace(polarity=polarity)
        out, problem, disagree = np.empty((1, 10)), np.zeros(1, np.uint8), np.zeros(1, bool)
        patch_witnesses(
            x[None], z[None], lo, hi, 4, length - 5, leak, 1.0, 0.5 * level, np.array([1.0]), polarity,
            np.array([10.0]), tolerance / 10.0, (0.0, 1e9), 1e9, out, problem, disagree,
        )  # fmt: skip
        x_plain = x.astype(np.float64) - leak * z.astype(np.float64)
        ref = loop_patch(x_plain, z.astype(np.float64), lo, hi, 4, length - 5, phase, 0.5 * level, tolerance)
        if ref is None:
            assert problem[0] & 64, trial  # no radial dip
            continue
        if problem[0]:
            continue  # an extreme on its window's edge: the loop does not judge that
        b, d, c = ref
        assert out[0, 2] == pytest.approx(b, abs=1e-6) and out[0, 3] == pytest.approx(d, abs=1e-6), trial
        assert out[0, 9] == pytest.approx(c, abs=1e-6), trial  # C, the mean of the two centres
        compared += 1
    assert compared > 250


def test_read_windows_is_the_float32_linear_interpolation() -> None:
    rng = np.random.default_rng(11)
    segments = [rng.normal(size=(30, 200)).astype(np.float32) for _ in range(3)]
    cols = np.sort(rng.uniform(1.0, 198.0, size=(30, 71)), axis=1)
    rows = np.array([0, 3, 4, 17, 29])
    out = np.full((3, 30, 71), np.nan, dtype=np.float32)
    read_windows(segments[0], segments[1], segments[2], cols, rows, out)
    for axis, seg in enumerate(segments):
        for r in rows:
            i0 = cols[r].astype(np.int64)
            frac = (cols[r] - i0).astype(np.float32)
            lo, hi = seg[r, i0], seg[r, i0 + 1]
            assert np.array_equal(out[axis, r], (hi - lo) * frac + lo)  # bit for bit
            assert np.allclose(out[axis, r], np.interp(cols[r], np.arange(200), seg[r]), atol=1e-5)
    untouched = np.setdiff1d(np.arange(30), rows)
    assert np.isnan(out[:, untouched]).all()


def test_angle_bins_and_bin_means_are_the_bincount_average() -> None:
    rng = np.random.default_rng(5)
    n, cpr, bins = 20_000, 2048, 360
    ax = rng.normal(0, 50, n).astype(np.float32)
    ax[rng.integers(0, n, 40)] = np.nan
    ax[rng.integers(0, n, 40)] = 0.0
    ax[rng.integers(0, n, 40)] = 480.0  # on the rail of a ±500 g sensor
    encoder = np.cumsum(rng.random(n) < 0.8).astype(np.int32)
    quality = (rng.random(n) < 0.01).astype(np.uint8)
    picks = np.sort(rng.choice(n, 9000, replace=False))
    for flags in (quality, np.zeros(0, np.uint8)):
        values, where, ok = angle_bins(ax, encoder, flags, picks, cpr, bins, 500.0)
        v = ax[picks].astype(np.float64)
        turns = encoder[picks] * (1.0 / cpr)
        assert np.array_equal(
            where, np.minimum(((turns - np.floor(turns)) * bins).astype(np.int64), bins - 1)
        )
        expected_ok = (np.abs(v) < 450.0) & (v != 0.0)
        if flags.size:
            expected_ok &= quality[picks] == 0
        assert np.array_equal(ok, expected_ok)
        assert np.array_equal(values[ok], v[ok])
        counts, mean = bin_means(values, where, ok, bins)
        ref_counts = np.bincount(where, weights=ok, minlength=bins)
        ref_mean = np.bincount(where, weights=np.where(ok, values, 0.0), minlength=bins) / np.maximum(
            ref_counts, 1
        )
        assert np.array_equal(counts, ref_counts)
        assert np.allclose(mean, ref_mean, rtol=1e-12, atol=1e-12)


def test_gather_clips_edge_rows_or_fills_them() -> None:
    x = np.arange(10, dtype=np.float32)
    starts = np.array([-3, 2, 7])
    edge = np.array([0, 2])
    rows = _gather(x, starts, 5, edge)
    assert rows.tolist() == [[0, 0, 0, 0, 1], [2, 3, 4, 5, 6], [7, 8, 9, 9, 9]]
    flags = np.arange(1, 11, dtype=np.uint8)
    assert _gather(flags, starts, 5, edge, outside=0).tolist() == [
        [0, 0, 0, 1, 2],
        [3, 4, 5, 6, 7],
        [8, 9, 10, 0, 0],
    ]
    assert _gather(x, np.array([-1, 0]), 12, np.array([0, 1])).shape == (2, 12)  # shorter than a row


def test_stretches_are_views_and_refuse_what_does_not_fit() -> None:
    x = np.arange(20)
    view = stretches(x, 4, stride=3)
    assert view.shape == (11, 4) and view[2].tolist() == [2, 5, 8, 11]
    assert np.shares_memory(view, x)
    with pytest.raises(ValueError, match="no stretch"):
        stretches(np.arange(5), 4, stride=2)


def test_the_benchmarks_loop_finds_the_same_patches_and_windows(smoke_dir) -> None:
    """``benchmarks/bench_features.py`` reports its speed-up only if its loop agrees; check that here."""
    params = FeatureParams()
    runs = load_runs(smoke_dir)[:4]
    worst = compare([locate_patches(r, params) for r in runs], [loop_run(r, params) for r in runs])
    assert worst["passages_fast"] == worst["passages_loop"] > 20
    assert worst["windows_g"] < WINDOW_TOLERANCE_G
    assert worst["b_d_samples"] < SAMPLE_TOLERANCE and worst["c_samples"] < CENTRE_TOLERANCE
