"""A small ingested lake for the lake tests (built once per session from the ingest's fixture builder)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest


def _campaign_fixtures():
    name = "tirelake_tests_campaign_fixtures"
    if name not in sys.modules:
        path = Path(__file__).parents[1] / "ingest" / "campaign_fixtures.py"
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


cf = _campaign_fixtures()


@pytest.fixture(scope="session")
def lake(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three runs: FR-060-01 ingested, CO-030-01 unlabelled (no sync pulses), DR-060-01 ingested,
    plus XX-404 planned with no files (quarantined)."""
    from tirelake.steps.ingest import ingest_campaign

    root = tmp_path_factory.mktemp("lake-tests")
    extra = cf.plan_row(cf.RunSpec("XX-404", cf.DAY2))
    campaign = cf.write_campaign(root / "campaign", plan_extra=[extra])

    def flat(rec):
        rec.sync[:] = np.float32(0.0)

    cf.rewrite_tdms(campaign / cf.DAY1 / "CO-030-01.tdms", flat)
    lake = root / "lake"
    summary = ingest_campaign(campaign, lake)
    assert {o.run: o.status for o in summary.outcomes} == {
        "FR-060-01": "ingested",
        "CO-030-01": "unlabelled",
        "DR-060-01": "ingested",
        "XX-404": "quarantined",
    }
    return lake
