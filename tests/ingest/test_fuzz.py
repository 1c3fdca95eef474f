"""Random damage to a campaign's files: never a traceback, never a change to a stored run (issue 20, item 7).

Hypothesis damages one file of the tiny campaign — bytes of a run's TDMS or .dat flipped, a span
overwritten, the file cut short, or campaign.yaml's text changed — and ingests it into a lake that
already holds the campaign. Allowed: a ``BadInputError`` (the CLI's exit 2) for the campaign, or a
run quarantined, flagged or replaced; not allowed: any other exception, a run that ``failed`` (an
internal error, exit 1), or a change to the parts of the runs whose files were not touched.
Bounded to 100 examples (about 40 s here) so it runs in CI on every push.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest
import tirelake_tests_campaign_fixtures as cf  # loaded by this folder's conftest.py
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tirelake.errors import BadInputError
from tirelake.steps.ingest import ingest_campaign

DAMAGED = "FR-060-01"


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("fuzz")
    campaign = cf.write_campaign(root / "campaign")
    ingest_campaign(campaign, root / "lake")
    return campaign, root / "lake"


def _digests(lake: Path, exclude_run: str) -> dict[str, str]:
    return {
        str(p.relative_to(lake)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(lake.rglob("part-0.parquet"))
        if f"run={exclude_run}" not in p.parts and p.parts[len(lake.parts)] in ("signals", "forces", "runs")
    }


damage = st.one_of(
    st.tuples(st.just("flip"), st.sampled_from(["tdms", "dat"]), st.floats(0, 1), st.integers(1, 255)),
    st.tuples(st.just("cut"), st.sampled_from(["tdms", "dat"]), st.floats(0, 1), st.just(0)),
    st.tuples(st.just("span"), st.sampled_from(["tdms", "dat"]), st.floats(0, 1), st.integers(0, 255)),
    st.tuples(st.just("yaml"), st.just("yaml"), st.floats(0, 1), st.integers(32, 126)),
)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(change=damage)
def test_random_damage_is_a_clear_outcome_and_keeps_every_other_run(stored, tmp_path_factory, change):
    campaign, lake = stored
    work = tmp_path_factory.mktemp("case")
    campaign_copy = Path(shutil.copytree(campaign, work / "campaign"))
    lake_copy = Path(shutil.copytree(lake, work / "lake"))
    before = _digests(lake_copy, DAMAGED)
    kind, target, where, value = change
    path = (
        campaign_copy / "campaign.yaml"
        if target == "yaml"
        else next(campaign_copy.rglob(f"{DAMAGED}.{target}"))
    )
    data = bytearray(path.read_bytes())
    at = min(int(where * len(data)), len(data) - 1)
    if kind == "flip":
        data[at] ^= value
    elif kind == "cut":
        del data[at:]
    elif kind == "span":
        data[at : at + 64] = bytes([value]) * len(data[at : at + 64])
    else:
        data[at] = value
    path.write_bytes(bytes(data))
    try:
        summary = ingest_campaign(campaign_copy, lake_copy)
    except BadInputError:
        assert _digests(lake_copy, "") == _digests(lake, "")  # refused before anything changed
        return
    failed = [o for o in summary.outcomes if o.action == "failed"]
    assert not failed, [(o.run, o.reason) for o in failed]
    assert summary.exit_code == 0
    if target == "yaml":  # a changed campaign.yaml may rightly re-ingest every run
        return
    assert _digests(lake_copy, DAMAGED) == before
