"""What a streaming estimator needs to know about the rig, and the knobs of the online method.

Everything campaign-specific comes from the campaign (``campaign.yaml``: the DAQ's sample rate,
the encoder's counts per revolution, the sensor's range, the unloaded radius) and everything about
the method from ``params.yaml``'s ``featurize`` section (``FeatureParams``: the 400 Hz cut-off,
the 0.5° / 35° window, the patch-search tolerances). Nothing is a constant here, because the next
campaign has another rig; the few knobs that exist only online (warm-up length, the filter mode)
are fields of ``StreamConfig`` with the reasons for their defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from tirelake.errors import BadInputError
from tirelake.features.params import FeatureParams
from tirelake.rig.campaign import CampaignSpec

FilterMode = Literal["zero-phase", "causal"]
FILTER_MODES: tuple[str, ...] = ("zero-phase", "causal")


@dataclass(frozen=True)
class StreamConfig:
    """The rig's rates and counts, the featurize knobs, and the online-only choices.

    * ``warmup_revs``: turns of the wheel buffered before the first estimate, to find the patch's
      phase against the encoder by a synchronous average (the batch pipeline averages 12 turns
      spread over the run; online only the past exists). 6 turns are 0.5 s at 90 km/h.
    * ``filter``: ``"zero-phase"`` (default) runs the batch pipeline's own forward-backward
      Butterworth over a bounded segment around each patch, so the windows equal the batch ones;
      it costs the filter's margin of look-ahead (docs/online.md gives the numbers).
      ``"causal"`` filters forwards only, with no look-ahead, and needs a model trained on
      causally filtered windows (``tirelake.steps.online_table``).
    * ``estimate_flagged``: by default a flagged revolution carries no force (NaN), so a consumer
      that ignores the flags still never reads a wrong number; True computes it anyway (diagnostics).
    * ``recalibrate_after``: this many passages in a row without a patch re-run the phase search on
      the last ``warmup_revs`` turns (an encoder that lost counts moves the patch against the counts).
    * ``max_revolution_s``: slower than this the wheel is taken as stopped and nothing is estimated;
      it also bounds the buffer (a few revolutions of five channels).
    """

    sample_rate_hz: float
    counts_per_rev: int
    range_g: float
    unloaded_radius_m: float = float("nan")
    liner_radius_m: float = float("nan")  # the sensor's radius: ω²r checks the radial axis (nan: not checked)
    features: FeatureParams = field(default_factory=FeatureParams)
    warmup_revs: int = 6
    filter: FilterMode = "zero-phase"
    estimate_flagged: bool = False
    recalibrate_after: int = 3
    max_revolution_s: float = 2.0
    stats_window: int = 31  # passages in the rolling medians that replace the batch's run-wide ones

    def __post_init__(self) -> None:
        problems = []
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0):
            problems.append(f"the sample rate must be a positive number of Hz (found {self.sample_rate_hz})")
        if int(self.counts_per_rev) != self.counts_per_rev or self.counts_per_rev < 8:
            problems.append(f"counts per revolution must be a whole number ≥ 8 (found {self.counts_per_rev})")
        if not (math.isfinite(self.range_g) and self.range_g > 0):
            problems.append(f"the sensor range must be a positive number of g (found {self.range_g})")
        if self.filter not in FILTER_MODES:
            problems.append(f"filter must be one of {', '.join(FILTER_MODES)} (found {self.filter!r})")
        if self.warmup_revs < 2:
            problems.append(f"warmup_revs must be at least 2 (found {self.warmup_revs})")
        if self.recalibrate_after < 1 or self.stats_window < 3:
            problems.append("recalibrate_after must be ≥ 1 and stats_window ≥ 3")
        if not self.max_revolution_s > 0:
            problems.append("max_revolution_s must be positive")
        if self.features.cutoff_hz >= self.sample_rate_hz / 2:
            problems.append(
                f"the {self.features.cutoff_hz:g} Hz cut-off is above Nyquist of {self.sample_rate_hz:g} Hz"
            )
        if problems:
            raise BadInputError("streaming estimator: " + "; ".join(problems))

    @classmethod
    def from_campaign(
        cls, spec: CampaignSpec, features: FeatureParams | None = None, **options: object
    ) -> StreamConfig:
        """The rates, counts, range and radius of a campaign's ``campaign.yaml``."""
        return cls(
            sample_rate_hz=float(spec.daq_rate_hz),
            counts_per_rev=int(spec.encoder_counts_per_rev),
            range_g=float(spec.sensor_range_g),
            unloaded_radius_m=float(spec.tire.unloaded_radius_m),
            liner_radius_m=float(spec.tire.liner_radius_m),
            features=features or FeatureParams(),
            **options,  # type: ignore[arg-type]
        )

    @property
    def min_rate(self) -> float:
        """Counts per sample below which the wheel counts as stopped."""
        return self.counts_per_rev / (self.max_revolution_s * self.sample_rate_hz)


__all__ = ["FILTER_MODES", "FilterMode", "StreamConfig"]
