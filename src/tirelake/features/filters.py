"""The 400 Hz low-pass the paper applies before it looks for the contact patch.

The paper gives the cut-off (400 Hz, "the main frequency induced by tire deformation") but not the
filter. We use a Butterworth (maximally flat pass band, so the patch's shape below 400 Hz is not
rippled) of order 4 as second-order sections, applied forwards and backwards (``sosfiltfilt``):
zero phase, so the entry and exit peaks are not delayed, at the price of needing the whole
signal (or a bounded look-ahead, for the online estimator). Applied twice, the effective order is 8
and the -3 dB point sits slightly below the nominal cut-off; both are parameters.

Two implementations of the *same* filter:

* ``zero_phase_lowpass``: the whole recording through ``sosfiltfilt`` (the reference; plots use it);
* ``lowpass_segments``: only short segments around each contact patch, as one 2-D FFT. Inside the
  signal, forward-backward filtering is a convolution with the symmetric kernel whose spectrum is
  |H|²; multiplying a segment's spectrum by |H|² is the same convolution, wrapped around the
  segment's ends. ``segment_margin`` samples away from both ends the wrap-around has died out (the
  kernel decays like the Butterworth's slowest pole), so there the result equals the whole-signal
  filter to float precision — at a fraction of the cost, since only the patch is filtered.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import scipy.fft
from scipy.signal import butter, sosfiltfilt, sosfreqz


@lru_cache(maxsize=32)
def lowpass_sos(sample_rate_hz: float, cutoff_hz: float = 400.0, order: int = 4) -> np.ndarray:
    """Second-order sections of the Butterworth low-pass (cached: the design is the same for every run)."""
    if not 0 < cutoff_hz < sample_rate_hz / 2:
        raise ValueError(f"cut-off {cutoff_hz} Hz must lie between 0 and Nyquist ({sample_rate_hz / 2} Hz)")
    return butter(order, cutoff_hz, btype="low", fs=sample_rate_hz, output="sos")


def zero_phase_lowpass(
    x: np.ndarray, sample_rate_hz: float, cutoff_hz: float = 400.0, order: int = 4, axis: int = -1
) -> np.ndarray:
    """Zero-phase low-pass of a whole recording (float32 in, float32 out; computed in float64)."""
    sos = lowpass_sos(float(sample_rate_hz), float(cutoff_hz), int(order))
    y = sosfiltfilt(sos, np.asarray(x, dtype=np.float64), axis=axis)
    return y.astype(np.float32, copy=False)


@lru_cache(maxsize=32)
def zero_phase_kernel(sample_rate_hz: float, cutoff_hz: float = 400.0, order: int = 4) -> np.ndarray:
    """One side (lags 0, 1, 2, …) of the symmetric impulse response of forward-backward filtering.

    Computed as the inverse FFT of |H|² on a grid long enough for the kernel to die out (it decays
    like exp(-lag / τ), τ the slowest pole's time constant, tens of samples at 400 Hz / 10 kHz).
    """
    sos = lowpass_sos(float(sample_rate_hz), float(cutoff_hz), int(order))
    n = 1 << max(12, math.ceil(math.log2(200.0 * sample_rate_hz / cutoff_hz)))
    _, h = sosfreqz(sos, worN=2.0 * np.pi * np.arange(n // 2 + 1) / n)
    kernel = np.fft.irfft(np.abs(h) ** 2, n)
    return kernel[: n // 2].copy()


@lru_cache(maxsize=64)
def kernel_reach(sample_rate_hz: float, cutoff_hz: float, order: int, tolerance: float) -> int:
    """Smallest lag beyond which the kernel holds less than ``tolerance`` of its rms (one side).

    With tolerance 1e-4 this is the segment margin (about 90 samples at 400 Hz / 10 kHz): a
    sample that far from a segment's end is filtered as if the whole signal had been. With 0.01 it
    is the reach of a bad sample (about 25 samples): beyond it, a dropout no longer shows.
    """
    g = zero_phase_kernel(float(sample_rate_hz), float(cutoff_hz), int(order))
    tail = np.sqrt(np.cumsum((g**2)[::-1])[::-1])
    return int(np.argmax(tail <= tolerance * tail[0]))


@lru_cache(maxsize=64)
def _segment_gain(sample_rate_hz: float, cutoff_hz: float, order: int, n: int) -> np.ndarray:
    """|H|² at the ``n // 2 + 1`` frequencies of a length-``n`` real FFT, each twice (re and im)."""
    sos = lowpass_sos(sample_rate_hz, cutoff_hz, order)
    _, h = sosfreqz(sos, worN=2.0 * np.pi * np.arange(n // 2 + 1) / n)
    return np.repeat(np.abs(h) ** 2, 2).astype(np.float32)


def segment_length(needed: int) -> int:
    """The FFT-friendly segment length at least ``needed`` long (extra samples are free margin)."""
    return int(scipy.fft.next_fast_len(int(needed), real=True))


def lowpass_segments(
    segments: np.ndarray,
    sample_rate_hz: float,
    cutoff_hz: float = 400.0,
    order: int = 4,
    workers: int | None = None,
) -> np.ndarray:
    """The zero-phase low-pass of each segment (last axis), as one batch of real FFTs (float32).

    Valid ``kernel_reach(…, tolerance)`` samples away from both ends of each segment; nearer the
    ends the wrap-around of the circular convolution shows. NaNs must be replaced beforehand (one
    NaN would spread over its whole segment).
    """
    n = segments.shape[-1]
    gain = _segment_gain(float(sample_rate_hz), float(cutoff_hz), int(order), int(n))
    spectrum = np.ascontiguousarray(scipy.fft.rfft(segments, axis=-1, workers=workers))
    parts = spectrum.view(spectrum.real.dtype)  # (re, im) pairs: a real gain times each, 40 % faster
    parts *= gain
    return scipy.fft.irfft(spectrum, n=n, axis=-1, workers=workers, overwrite_x=True)  # ours to spoil


__all__ = [
    "kernel_reach",
    "lowpass_segments",
    "lowpass_sos",
    "segment_length",
    "zero_phase_kernel",
    "zero_phase_lowpass",
]
