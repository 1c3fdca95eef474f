"""Variants of the liner signal and the sensor's mount: the simulator as a family of witnesses.

One simulated liner is one witness, not the world. Real liners differ in the length and height of
the entry and exit peaks, in how sharply the carcass bends just outside the footprint (the excess
curvature that gives back the turning the flat patch removed, physics.md §2.2), in the balance of
the two edges; a short, stiff patch at low load and high inflation leaves the x-peaks only a few
g above the 1 g gravity swing; a sensor may be glued the other way round, or anywhere around the
circumference (the patch then straddles the index). Each variant here changes one of those,
within physically plausible bounds, so that a detector tested on all of them is not tuned to one
signal shape. Select them with ``tirelake simulate --variant NAME`` (repeatable: variants
compose) or ``simulate(variants=...)``; other encoders come from ``--encoder-cpr``.

The figures in each summary are measured on the low-passed (400 Hz) ideal signal at 60 km/h and
4160 N (tests/rig/test_variants.py pins them).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from tirelake.errors import BadInputError
from tirelake.rig.schedule import Preset


@dataclass(frozen=True)
class Variant:
    """What a variant changes: liner and sensor-chain parameters, and the test matrix's loads."""

    name: str
    summary: str
    liner: Mapping[str, Any] = field(default_factory=dict)
    sensor: Mapping[str, Any] = field(default_factory=dict)
    load_scale: float = 1.0  # every load of the test matrix times this
    pressure_kpa: float | None = None  # inflation of every run (None: the matrix's 220 kPa)


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("standard", "the default liner: outer x-extremes about a fifth of the B/D peaks"),
        Variant(
            "excess-curvature",
            "a carcass that bends sharply just outside the footprint (ℓ_b 80 mm, quick lobe decay): "
            "x-extremes outside B and D reach about 0.6 of the B/D peaks, radial edge peaks 2.5× ω²r",
            liner={"bending_length_m": 0.08, "lobe_decay_fraction": 0.1},
        ),
        Variant(
            "asymmetric",
            "unequal edges (a taller, sharper entry lobe, a 2.5× wider exit step): the D peak 0.44 of "
            "the B peak, the extreme outside B two thirds as deep as D",
            liner={"lobe_asymmetry": 0.3, "exit_edge_width_m": 0.02},
        ),
        Variant(
            "short-patch",
            "half the matrix's loads (1040-3120 N) at 300 kPa: a patch of 9-13° whose x-peaks stand "
            "only a few g above the gravity swing at 30 km/h",
            load_scale=0.5,
            pressure_kpa=300.0,
        ),
        Variant(
            "reversed",
            "the sensor glued the other way round (180° about its radial axis): ax and ay change "
            "sign, the minimum comes first",
            sensor={"mount_reversed": True},
        ),
        Variant(
            "near-index",
            "the sensor glued 4° before the encoder's index mark: the patch straddles the index",
            sensor={"sensor_angle_deg": 356.0},
        ),
    )
}


def variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise BadInputError(f"unknown liner variant '{name}'; choose one of {', '.join(VARIANTS)}")
    return VARIANTS[name]


def apply_variants(names: Sequence[str], config: Any, preset: Preset) -> tuple[Any, Preset]:
    """The simulator config and preset with each named variant applied in turn."""
    for name in names:
        v = variant(name)
        config = replace(
            config,
            liner=replace(config.liner, **dict(v.liner)),
            sensor=replace(config.sensor, **dict(v.sensor)),
        )
        preset = replace(
            preset,
            load_scale=preset.load_scale * v.load_scale,
            pressure_kpa=v.pressure_kpa if v.pressure_kpa is not None else preset.pressure_kpa,
        )
    return config, preset


__all__ = ["VARIANTS", "Variant", "apply_variants", "variant"]
