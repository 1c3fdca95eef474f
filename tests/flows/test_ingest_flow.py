"""The Prefect flow ``ingest-campaign`` on a real (test) Prefect server.

It must give the same lake as the CLI, skip unchanged runs by the lake's hashes, and publish the
summary as a table artifact.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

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


@pytest.mark.slow
def test_the_flow_ingests_like_the_cli_and_publishes_the_summary(tmp_path):
    from prefect.artifacts import Artifact
    from prefect.testing.utilities import prefect_test_harness

    from tirelake.flows.ingest import SUMMARY_KEY, ingest_campaign_flow
    from tirelake.steps.ingest import ingest_campaign

    cf = _campaign_fixtures()
    campaign = cf.write_campaign(tmp_path / "campaign")
    (campaign / cf.DAY2 / "DR-060-01.dat").unlink()  # one bad run: quarantined, reported, not a failure
    ingest_campaign(campaign, tmp_path / "cli-lake")

    with prefect_test_harness(server_startup_timeout=60):
        state = ingest_campaign_flow(str(campaign), str(tmp_path / "flow-lake"), return_state=True)
        assert state.is_completed(), state
        summary = state.result()
        artifact = Artifact.get(SUMMARY_KEY)
        again = ingest_campaign_flow(str(campaign), str(tmp_path / "flow-lake"))

    assert summary["counts"]["ingested"] == 2 and summary["counts"]["quarantined"] == 1
    assert again["counts"]["skipped"] == 3  # the lake's hashes skip, not Prefect's cache
    assert cf.lake_files(tmp_path / "flow-lake") == cf.lake_files(tmp_path / "cli-lake")
    assert artifact is not None and artifact.type == "table"
    assert "DR-060-01" in str(artifact.data) and "is missing" in str(artifact.data)
