"""The liner and mount variants (``rig.variants``): each changes what its summary says, and only that.

The figures are measured on the ideal liner signal low-passed at 400 Hz, at 60 km/h and 4160 N
(docs/simulator.md); the features' accuracy on each variant is tests/features/test_variants.py's.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tirelake.errors import BadInputError
from tirelake.features.filters import lowpass_segments
from tirelake.rig import acquisition, liner, tire_model
from tirelake.rig.campaign import read_campaign_yaml
from tirelake.rig.schedule import PRESETS, build_plan
from tirelake.rig.simulator import SimulatorConfig, default_campaign, simulate
from tirelake.rig.tdms_io import read_daq_tdms
from tirelake.rig.variants import VARIANTS, apply_variants, variant

TIRE = tire_model.TireParams.from_campaign(default_campaign("smoke"))


def _peaks(name: str) -> dict[str, float]:
    """B, D, the outer x-extremes and the radial edge peak of one low-passed ideal revolution."""
    p = replace(liner.LinerParams(), **VARIANTS[name].liner)
    speed, fz = 60 / 3.6, 4160.0
    omega = speed / float(tire_model.effective_rolling_radius_m(fz, 220.0, TIRE, speed_mps=speed))
    n = int(2 * math.pi / omega * 1e4)
    psi = (np.arange(n) - n / 2) * omega / 1e4
    half_length = float(tire_model.contact_half_length_m(fz, 220.0, TIRE, speed_mps=speed))
    ax, _, az = liner.liner_acceleration(psi, omega, fz, 0.0, 0.0, 0.0, half_length, TIRE, p)
    x, z = lowpass_segments(np.stack([ax, az]).astype(np.float32), 1e4, 400.0, 4)
    x = x - np.median(x)
    deg, half = np.degrees(psi), math.degrees(half_length / liner.belt_radius_m(TIRE, p))
    inside = np.abs(deg) <= half + 1.5
    before, after = (deg < -half - 1.5) & (deg > -40), (deg > half + 1.5) & (deg < 40)
    return {
        "b": float(x[inside].max()),
        "d": float(-x[inside].min()),
        "outer_b": float(-x[before].min()),
        "outer_d": float(x[after].max()),
        "radial_peak": float(z.max() / np.median(z)),
    }


def test_the_standard_liner_is_the_default_model() -> None:
    assert VARIANTS["standard"].liner == {} and VARIANTS["standard"].sensor == {}
    peaks = _peaks("standard")
    assert peaks["d"] == pytest.approx(peaks["b"], rel=1e-3)
    assert 0.1 < peaks["outer_b"] / peaks["b"] < 0.25


def test_excess_curvature_raises_the_outer_extremes_to_two_thirds() -> None:
    standard, sharp = _peaks("standard"), _peaks("excess-curvature")
    assert 0.55 < sharp["outer_b"] / sharp["b"] < 0.7 and 0.55 < sharp["outer_d"] / sharp["d"] < 0.7
    assert 2.2 < sharp["radial_peak"] < 2.8 and standard["radial_peak"] < 2.0


def test_asymmetric_edges_give_unequal_peaks() -> None:
    peaks = _peaks("asymmetric")
    assert 0.35 < peaks["d"] / peaks["b"] < 0.55
    assert 0.5 < peaks["outer_b"] / peaks["d"] < 0.8


def test_the_short_patch_variant_halves_the_loads_at_high_inflation() -> None:
    _, preset = apply_variants(["short-patch"], SimulatorConfig(), PRESETS["smoke"])
    plan = build_plan(preset)
    assert {r.pressure_kpa for r in plan} == {300.0}
    loads = sorted({v for r in plan for v in r.load_n.values})
    assert loads[0] == 1040.0 and loads[-1] == 3120.0
    assert any("_fz1040_" in r.run_id for r in plan) and not any("_fz4160_" in r.run_id for r in plan)
    assert max(v for r in plan for v in r.torque_nm.values) == pytest.approx(325.0)  # the same Fx/Fz
    short = tire_model.contact_half_length_m(1040.0, 300.0, TIRE)
    assert math.degrees(2 * short / TIRE.liner_radius_m) < 10.0


def test_a_reversed_mount_negates_x_and_y_only() -> None:
    p = acquisition.SensorChainParams(gain_enabled=False, cross_axis_enabled=False, tilt_enabled=False)
    state = acquisition.RunSensorState.ideal()
    mount = acquisition.SensorMount.ideal()
    normal = acquisition._sensor_transfer(mount, state, p)
    reversed_ = acquisition._sensor_transfer(mount, state, replace(p, **VARIANTS["reversed"].sensor))
    assert np.allclose(reversed_, np.diag([-1.0, -1.0, 1.0]) @ normal)


def test_variants_are_recorded_and_change_the_signal(tmp_path: Path) -> None:
    run = "d1_fr_v060_step"
    simulate("smoke", 3, tmp_path / "a", runs=[run])
    simulate("smoke", 3, tmp_path / "b", runs=[run], variants=("reversed", "near-index"))
    spec = read_campaign_yaml(tmp_path / "b" / "campaign.yaml")
    assert spec.raw["simulated"]["variants"] == ["reversed", "near-index"]
    assert "variants" not in read_campaign_yaml(tmp_path / "a" / "campaign.yaml").raw["simulated"]
    a = read_daq_tdms(next((tmp_path / "a").glob(f"*/{run}.tdms")))
    b = read_daq_tdms(next((tmp_path / "b").glob(f"*/{run}.tdms")))
    # the same wheel (its per-revolution speed jitter is drawn per passage, so a few counts apart)
    assert np.abs(a.encoder.astype(int) - b.encoder).max() < 20
    assert not np.allclose(a.az, b.az)  # the patch passes the sensor elsewhere against the index


def test_unknown_variants_are_refused() -> None:
    with pytest.raises(BadInputError, match="unknown liner variant 'wobbly'"):
        variant("wobbly")
    with pytest.raises(BadInputError, match="unknown liner variant"):
        apply_variants(["excess-curvature", "wobbly"], SimulatorConfig(), PRESETS["smoke"])
