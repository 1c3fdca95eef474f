"""What the features of one run are computed from: plain arrays and values, no files, no lake.

The lake (``signals``, ``forces``, ``runs``, ``campaigns``) or a campaign folder (the rig's files
read with ``tirelake.rig``) is turned into these by the shell (``tirelake.steps.featurize``, the
benchmark, the tests). Everything campaign-specific is carried here — sample rate, counts per
revolution, sensor range, radius — because other campaigns have other rigs.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from tirelake.rig.test_plan import Setpoints

# The Flat-Trac channels the labels and conditions are taken from (lake names and signs).
FORCE_CHANNELS = ("fx_n", "fy_n", "fz_n", "speed_kph", "slip_angle_deg", "torque_nm", "pressure_kpa")


@dataclass(frozen=True)
class RunSignals:
    """One run of the intelligent-tire DAQ, on the DAQ clock (sample k at k / sample_rate_hz)."""

    ax: np.ndarray  # float32, g; NaN where the recording has none
    ay: np.ndarray
    az: np.ndarray
    encoder: np.ndarray  # cumulative counts (int)
    index: np.ndarray  # 1 where the index fires (uint8)
    sample_rate_hz: float  # the campaign's daq.sample_rate_hz
    counts_per_rev: int  # the campaign's daq.encoder_counts_per_rev
    range_g: float  # the campaign's sensor.range_g
    quality: np.ndarray | None = None  # the lake's per-sample bits; None: computed from the axes
    liner_radius_m: float = float("nan")  # the campaign's tire.liner_radius_m: ω²r checks the radial axis

    @property
    def n_samples(self) -> int:
        return int(self.ax.shape[0])

    @property
    def channel_samples(self) -> int:
        """Samples over the five channels featurize reads (ax, ay, az, encoder, index)."""
        return 5 * self.n_samples


@dataclass(frozen=True)
class RunForces:
    """The Flat-Trac's channels of one run with their times already on the DAQ clock (lake signs)."""

    t_s: np.ndarray  # increasing, DAQ clock
    channels: Mapping[str, np.ndarray]  # FORCE_CHANNELS; NaN where the export had none

    def __post_init__(self) -> None:
        missing = [c for c in FORCE_CHANNELS if c not in self.channels]
        if missing:
            raise ValueError(f"Flat-Trac channels {missing} are missing")


@dataclass(frozen=True)
class RunInfo:
    """Who the run is and what was commanded (the test plan's row, the campaign's tire)."""

    campaign: str
    day: dt.date
    run: str
    maneuver: str | None = None
    profile: str | None = None
    load_n: Setpoints | None = None  # the plan's load: constant, steps or a ramp
    unloaded_radius_m: float = float("nan")  # turns the encoder's wheel speed into km/h
    extra: Mapping[str, object] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """How error messages name the run."""
        return f"campaign {self.campaign}, run {self.run} ({self.day.isoformat()})"


__all__ = ["FORCE_CHANNELS", "RunForces", "RunInfo", "RunSignals"]
