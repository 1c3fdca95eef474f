"""Small simulated campaigns for the features tests, simulated once per session.

* ``clean``: the three step-load free-rolling runs (30, 60, 90 km/h) with every *noise* effect of
  the simulator off (MEMS and slip-ring noise, dropouts, quantisation, structural and tread
  vibration, revolution-to-revolution variability, encoder jitter, load-cell noise and the load
  cells' low-pass lag, so the labels can be compared exactly); the static
  sensor effects (tilt, gain, cross-axis, mount offset) and the physics stay on.
* ``ideal``: clean, and an ideal sensor (no tilt, cross-axis or gain error): the filter's own bias;
* ``noisy``: the same runs, plus a driving and a cornering run, with every effect on (the defaults).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
from benchmarks import truth as sim_runs

from tirelake.rig.simulator import SimulatorConfig, simulate

SPEED_RUNS = ("d1_fr_v030_step", "d1_fr_v060_step", "d1_fr_v090_step")
NOISY_RUNS = (*SPEED_RUNS, "d2_dr_v030_step", "d2_co_v060_fz4160_step")
SEED = 11


def clean_config() -> SimulatorConfig:
    cfg = SimulatorConfig()
    return replace(
        cfg,
        sensor=replace(
            cfg.sensor,
            mems_noise_enabled=False,
            slip_ring_noise_enabled=False,
            dropout_enabled=False,
            quantisation_enabled=False,
        ),
        vibration=replace(cfg.vibration, belt_modes_enabled=False, cavity_enabled=False, tread_enabled=False),
        variability=replace(
            cfg.variability,
            rfv_enabled=False,
            half_length_enabled=False,
            edge_jitter_enabled=False,
            deflection_enabled=False,
            belt_speed_enabled=False,
        ),
        encoder=replace(cfg.encoder, jitter_enabled=False),
        load_cell=replace(cfg.load_cell, noise_enabled=False, lowpass_enabled=False),
    )


def ideal_config() -> SimulatorConfig:
    """Clean, and an ideal sensor too (no tilt, cross-axis or gain error): what the filter alone does."""
    cfg = clean_config()
    return replace(
        cfg, sensor=replace(cfg.sensor, tilt_enabled=False, cross_axis_enabled=False, gain_enabled=False)
    )


@pytest.fixture(scope="session")
def helpers():
    return sim_runs


@pytest.fixture(scope="session")
def clean_campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("features-clean")
    simulate(
        "smoke", SEED, root / "campaign", truth=root / "truth", config=clean_config(), runs=list(SPEED_RUNS)
    )
    return root / "campaign", root / "truth"


@pytest.fixture(scope="session")
def noisy_campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("features-noisy")
    simulate("smoke", SEED, root / "campaign", truth=root / "truth", runs=list(NOISY_RUNS))
    return root / "campaign", root / "truth"


@pytest.fixture(scope="session")
def ideal_campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("features-ideal")
    simulate(
        "smoke", SEED, root / "campaign", truth=root / "truth", config=ideal_config(), runs=list(SPEED_RUNS)
    )
    return root / "campaign", root / "truth"
