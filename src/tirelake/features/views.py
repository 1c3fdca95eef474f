"""Every fixed-length stretch of a 1-D array as the rows of a strided view, without copying.

The hot path reads many short stretches of a long recording (one per revolution, per index pulse,
per rolling median). A row gather from this view copies each stretch once; the 2-D fancy index
``x[starts[:, None] + arange(length)]`` costs about four times as much, and numpy's
``sliding_window_view`` spends ~30 µs of Python checks on every call.
"""

from __future__ import annotations

import numpy as np


def stretches(x: np.ndarray, length: int, stride: int = 1) -> np.ndarray:
    """Row ``s`` is ``x[s], x[s + stride], …`` (``length`` values), for every ``s`` that fits.

    ``x`` must be 1-D and hold at least ``(length − 1) · stride + 1`` values. The view shares
    ``x``'s memory: read from it, never write to it.
    """
    x = np.ascontiguousarray(x)
    span = (length - 1) * stride
    if x.ndim != 1 or x.shape[0] <= span:
        raise ValueError(f"{x.shape[0]} values hold no stretch of {length} every {stride}")
    return np.ndarray(
        (x.shape[0] - span, length), dtype=x.dtype, buffer=x, strides=(x.itemsize, stride * x.itemsize)
    )


__all__ = ["stretches"]
