"""Medians by partition, for the hot path's short arrays (a run's few hundred revolutions or bins).

``np.median`` and ``np.nanmedian`` spend more on their checks and copies than on the work at these
sizes (``np.nanmedian`` five times as much); a partition finds the same order statistic.
"""

from __future__ import annotations

import math

import numpy as np


def upper_median(values: np.ndarray) -> float:
    """The median, the upper of the two middle values for an even count; 0.0 for no values."""
    if values.size == 0:
        return 0.0
    k = values.size // 2
    return float(np.partition(values, k)[k])


def nan_median(values: np.ndarray) -> float:
    """``np.nanmedian`` of a 1-D array (the mean of the two middle values for an even count)."""
    values = values[~np.isnan(values)]
    n = values.size
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        return float(np.partition(values, k)[k])
    part = np.partition(values, (k - 1, k))
    return float(0.5 * (part[k - 1] + part[k]))


__all__ = ["nan_median", "upper_median"]
