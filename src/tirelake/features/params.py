"""The featurize step's knobs (``params.yaml``'s ``featurize:`` section), with the paper's values as defaults.

Rates, counts per revolution and the sensor's range are NOT here: they are the campaign's and
come from the lake's ``campaigns`` table. What is here is the method (the paper's 400 Hz low-pass,
0.5° over 35°, our choice of filter type and order) and the tolerances of the quality checks.
``fingerprint()`` covers every knob that changes what the ``revolutions`` table holds, so a changed
knob re-featurizes the runs; the number of worker threads changes nothing and is left out.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tirelake.errors import BadInputError
from tirelake.features.calibration import CalibrationParams

# Bumped whenever the same lake and the same knobs would give a different revolutions table.
FEATURES_VERSION = "3"


@dataclass(frozen=True)
class FeatureParams:
    """Every knob of the contact-patch features; see docs/features.md for why each default is what it is."""

    # --- the paper's method (Sec. III) --------------------------------------------------------
    cutoff_hz: float = 400.0  # low-pass cut-off ("the main frequency induced by tire deformation")
    filter_order: int = 4  # Butterworth order, applied forwards and backwards (effective order 8)
    window_deg: float = 35.0  # total width of the window A–E, centred on C
    step_deg: float = 0.5  # one value per step_deg: 71 values over 35°

    # --- locating the patch ---------------------------------------------------------------------
    search_deg: float = 20.0  # B and D are looked for within ± this of the run's patch phase
    recentre_deg: float = 5.0  # C may lie this far from the run's patch phase (wind-up, slip)
    min_patch_deg: float = 3.0  # a B–D span outside [min, max] is not a contact patch
    max_patch_deg: float = 36.0
    min_peak_fraction: float = 0.25  # each extreme at least this share of the run's median extreme
    edge_tolerance_deg: float = 3.0  # B and D are looked for within ± this of the radial dip's edges
    agree_deg: float = 1.0  # the B–D midpoint and the radial dip's midpoint must agree within this
    max_disagree_share: float = 0.2  # a run with more of its revolutions disagreeing is doubtful
    radial_level_tolerance: float = 0.25  # the out-of-patch radial level may be this far off ω²r
    filter_tolerance: float = 5e-5  # segment margin: the filter's impulse-response tail below this share
    flag_reach: float = 0.01  # samples this close (impulse-response tail share) to A–E count for flags

    # --- the sensor's self-calibration (features.calibration) ---------------------------------
    self_calibrate: bool = True  # correct the axes for the run's own tilt, leaks, gain, offsets
    calibration_clearance_deg: float = 75.0  # out-of-patch samples: this far or more from C
    calibration_offset_prior_g: float = 0.1  # the datasheets' zero-g offset (physics.md §5)

    # --- irregular revolutions ----------------------------------------------------------------
    index_tolerance_counts: float = 2.0  # + 2 × counts per sample: slack of an index pulse's count
    speed_jump: float = 0.05  # a revolution this far (relative) off its neighbours' median speed
    speed_neighbours: int = 5  # revolutions in that rolling median (odd)

    # --- execution (not part of the fingerprint) ------------------------------------------------
    workers: int = 0  # runs featurized in parallel threads; 0 = one per core

    def __post_init__(self) -> None:
        problems = []
        if not self.cutoff_hz > 0:
            problems.append(f"cutoff_hz must be positive (found {self.cutoff_hz})")
        if self.filter_order < 1:
            problems.append(f"filter_order must be at least 1 (found {self.filter_order})")
        if not 0 < self.step_deg <= self.window_deg:
            problems.append(f"step_deg must lie in (0, window_deg] (found {self.step_deg})")
        elif abs(self.window_deg / self.step_deg - round(self.window_deg / self.step_deg)) > 1e-9:
            problems.append(
                f"window_deg ({self.window_deg}) must be a whole number of step_deg ({self.step_deg})"
            )
        if not 0 < self.window_deg < 180:
            problems.append(f"window_deg must lie in (0, 180) (found {self.window_deg})")
        if not 0 < self.min_patch_deg < self.max_patch_deg:
            problems.append("min_patch_deg must be positive and below max_patch_deg")
        if self.search_deg < self.max_patch_deg / 2:
            problems.append("search_deg must be at least half of max_patch_deg")
        if not 0 < self.agree_deg <= self.edge_tolerance_deg:
            problems.append("agree_deg must be positive and at most edge_tolerance_deg")
        if not 0 <= self.max_disagree_share <= 1:
            problems.append("max_disagree_share must lie in [0, 1]")
        if not self.radial_level_tolerance > 0:
            problems.append("radial_level_tolerance must be positive")
        if self.speed_neighbours < 3 or self.speed_neighbours % 2 == 0:
            problems.append("speed_neighbours must be an odd number of at least 3")
        if not 0 < self.filter_tolerance < 1 or not 0 < self.flag_reach < 1:
            problems.append("filter_tolerance and flag_reach must lie in (0, 1)")
        if not 0 < self.calibration_clearance_deg < 180:
            problems.append("calibration_clearance_deg must lie in (0, 180)")
        if not self.calibration_offset_prior_g > 0:
            problems.append("calibration_offset_prior_g must be positive")
        if problems:
            raise BadInputError("params.yaml: featurize: " + "; ".join(problems))

    @property
    def n_points(self) -> int:
        """Values per window and axis: window / step + 1 (71 for the paper's 35° and 0.5°)."""
        return round(self.window_deg / self.step_deg) + 1

    @property
    def half_window_deg(self) -> float:
        return self.window_deg / 2.0

    def offsets_deg(self) -> np.ndarray:
        """The window's angles from C, A first: -17.5, -17.0, …, +17.5 for the paper (float64)."""
        n = self.n_points
        return (np.arange(n) - (n - 1) / 2.0) * self.step_deg

    def calibration(self) -> CalibrationParams:
        return CalibrationParams(
            enabled=self.self_calibrate,
            clearance_deg=self.calibration_clearance_deg,
            offset_prior_g=self.calibration_offset_prior_g,
        )

    def fingerprint(self) -> str:
        doc = {k: v for k, v in dataclasses.asdict(self).items() if k != "workers"}
        doc["version"] = FEATURES_VERSION
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    @classmethod
    def from_mapping(cls, section: dict[str, Any] | None) -> FeatureParams:
        """Build from ``params.yaml``'s featurize section; an unknown or mistyped key is named."""
        section = dict(section or {})
        section.pop("lake", None)  # paths are the flow's and the CLI's business
        section.pop("campaign", None)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in section.items():
            if key not in fields:
                raise BadInputError(
                    f"params.yaml: featurize.{key} is not a setting of featurize (known: {', '.join(fields)})"
                )
            kind = type(fields[key].default)
            if kind is bool:
                if not isinstance(value, bool):
                    raise BadInputError(
                        f"params.yaml: featurize.{key} must be true or false (found {value!r})"
                    )
                kwargs[key] = value
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise BadInputError(f"params.yaml: featurize.{key} must be a number (found {value!r})")
            if kind is int and float(value) != int(value):
                raise BadInputError(f"params.yaml: featurize.{key} must be a whole number (found {value!r})")
            kwargs[key] = int(value) if kind is int else float(value)
        return cls(**kwargs)


def window_points(params: dict[str, Any]) -> int:
    """Values per window and axis for a whole params.yaml (its ``featurize`` section): the one
    place the window count is computed from the parameters, for every step that reads windows."""
    return FeatureParams.from_mapping(params.get("featurize")).n_points


__all__ = ["FEATURES_VERSION", "FeatureParams", "window_points"]
