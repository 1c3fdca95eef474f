"""Re-running: idempotent, incremental, deterministic, repairing, safe alongside another campaign."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tirelake_tests_campaign_fixtures as cf  # loaded by this folder's conftest.py

from tirelake.lake import store
from tirelake.lake.scan import scan_table
from tirelake.lake.store import LakeBusyError
from tirelake.steps.ingest import ingest_campaign

lake_files = cf.lake_files


def mtimes(lake: Path) -> dict[str, int]:
    return {p.relative_to(lake).as_posix(): p.stat().st_mtime_ns for p in lake.rglob("*.parquet")}


def test_rerun_skips_everything_and_changes_nothing(tiny, lake):
    ingest_campaign(tiny, lake)
    files, times = lake_files(lake), mtimes(lake)
    summary = ingest_campaign(tiny, lake)
    assert {o.action for o in summary.outcomes} == {"skipped"}
    assert lake_files(lake) == files
    assert mtimes(lake) == times  # not even rewritten with the same bytes


def test_same_input_gives_the_same_bytes(tiny, tmp_path):
    ingest_campaign(tiny, tmp_path / "a", workers=1)
    ingest_campaign(tiny, tmp_path / "b", workers=3)
    assert lake_files(tmp_path / "a") == lake_files(tmp_path / "b")
    assert not any(p.name.endswith(".tmp") for p in (tmp_path / "a").rglob("*"))


def test_a_new_day_only_adds_its_runs(tmp_path):
    runs = cf.default_runs()
    day1 = [r for r in runs if r.day == cf.DAY1]
    campaign = cf.write_campaign(tmp_path / "campaign", day1)
    lake = tmp_path / "lake"
    ingest_campaign(campaign, lake)
    times = mtimes(lake)
    # day 2 arrives: its folder and its plan rows
    cf.write_campaign(tmp_path / "campaign", runs)
    summary = ingest_campaign(campaign, lake)
    actions = {o.run: o.action for o in summary.outcomes}
    assert actions == {"FR-060-01": "skipped", "CO-030-01": "skipped", "DR-060-01": "ingested"}
    after = mtimes(lake)
    assert {k: v for k, v in after.items() if k in times and "campaigns" not in k} == {
        k: v for k, v in times.items() if "campaigns" not in k
    }
    assert scan_table(lake, "runs").collect().height == 3


def test_a_changed_file_replaces_its_run_only(tiny, lake):
    ingest_campaign(tiny, lake)
    before = scan_table(lake, "forces", runs="FR-060-01").collect()

    def heavier(rec):
        rec.channels["FZ"] = rec.channels["FZ"] - 100.0  # SAE: 100 N more load

    cf.rewrite_dat(tiny / cf.DAY1 / "FR-060-01.dat", heavier)
    summary = ingest_campaign(tiny, lake)
    actions = {o.run: o.action for o in summary.outcomes}
    assert actions == {"FR-060-01": "replaced", "CO-030-01": "skipped", "DR-060-01": "skipped"}
    after = scan_table(lake, "forces", runs="FR-060-01").collect()
    assert after["fz_n"].mean() == pytest.approx(before["fz_n"].mean() + 100.0, abs=0.2)
    assert scan_table(lake, "runs").collect().height == 3  # no duplicates


def test_an_interrupted_ingest_is_repaired(tiny, lake):
    ingest_campaign(tiny, lake)
    reference = lake_files(lake)
    keys = {
        "campaign": "fixture-campaign",
        "day": __import__("datetime").date(2019, 10, 13),
        "run": "FR-060-01",
    }
    # as if killed: the commit record is gone, a temp file is left, a stray partition of no run exists
    store.remove_part(lake, "runs", keys)
    folder = store.partition_dir(lake, "signals", keys)
    (folder / ".part-0.parquet.999-abc.tmp").write_bytes(b"half a file")
    stray = store.partition_dir(lake, "forces", {**keys, "run": "GHOST"})
    stray.mkdir(parents=True)
    (stray / "part-0.parquet").write_bytes((folder / "part-0.parquet").read_bytes())
    assert scan_table(lake, "signals", runs="FR-060-01").collect().height == 0  # uncommitted: invisible
    assert scan_table(lake, "forces", runs="GHOST").collect().height == 0
    summary = ingest_campaign(tiny, lake)
    assert {o.run: o.action for o in summary.outcomes}["FR-060-01"] == "ingested"
    assert summary.repaired == 4  # the temp file, the run's two uncommitted parts, the stray part
    assert lake_files(lake) == reference


def test_an_internal_failure_fails_one_run_and_the_rerun_recovers(tiny, lake, tmp_path, monkeypatch):
    ingest_campaign(tiny, tmp_path / "reference")
    real = store.write_part
    calls = {"n": 0}

    def disk_full_once(lake_, table, keys, data, fsync=False):
        if table == "forces" and keys["run"] == "CO-030-01" and calls["n"] == 0:
            calls["n"] += 1
            raise OSError(28, "No space left on device")
        return real(lake_, table, keys, data, fsync)

    monkeypatch.setattr(store, "write_part", disk_full_once)
    summary = ingest_campaign(tiny, lake)
    actions = {o.run: o.action for o in summary.outcomes}
    assert actions["CO-030-01"] == "failed" and summary.exit_code == 1
    assert actions["FR-060-01"] == actions["DR-060-01"] == "ingested"
    assert "No space left" in next(o.reason for o in summary.outcomes if o.run == "CO-030-01")
    monkeypatch.setattr(store, "write_part", real)
    ingest_campaign(tiny, lake)
    assert lake_files(lake) == lake_files(tmp_path / "reference")


def test_a_second_ingest_of_the_same_campaign_is_refused(tiny, lake):
    with (
        store.campaign_lock(lake.resolve(), "fixture-campaign"),
        pytest.raises(LakeBusyError, match="another ingest"),
    ):
        ingest_campaign(tiny, lake)


def test_two_campaigns_ingest_into_one_lake_at_once(tmp_path):
    """Two processes, two campaigns, one lake: each ends as if it had been alone."""
    a = cf.write_campaign(tmp_path / "a", cf.default_runs(), cf.CampaignConfig(campaign_id="campaign-a"))
    b = cf.write_campaign(tmp_path / "b", cf.default_runs(), cf.CampaignConfig(campaign_id="campaign-b"))
    for campaign in (a, b):  # each alone, for reference
        ingest_campaign(campaign, tmp_path / f"alone-{campaign.name}")
    shared = tmp_path / "shared"
    code = (
        "import sys; from tirelake.steps.ingest import ingest_campaign; "
        "ingest_campaign(sys.argv[1], sys.argv[2])"
    )
    procs = [subprocess.Popen([sys.executable, "-c", code, str(c), str(shared)]) for c in (a, b)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    together = lake_files(shared)
    alone = {**lake_files(tmp_path / "alone-a"), **lake_files(tmp_path / "alone-b")}
    assert together == alone
    assert sorted(scan_table(shared, "runs").collect()["campaign"].unique()) == ["campaign-a", "campaign-b"]


def test_the_campaigns_table_reads_back_campaign_yaml(tiny, lake):
    from tirelake.lake.scan import read_campaign

    ingest_campaign(tiny, lake)
    row = read_campaign(lake, "fixture-campaign")
    assert row["liner_radius_m"] == pytest.approx(0.298)
    assert row["encoder_counts_per_rev"] == 2048
    assert row["daq_rate_hz"] == 10000.0 and row["flattrac_rate_hz"] == 200.0
    assert '"lab": {"operator": "fixture"}' in row["document_json"]  # unknown keys kept


def test_iso_campaign_is_converted_to_the_lake_convention(tmp_path):
    runs = [cf.RunSpec("CO-030-01", maneuver="cornering", speed_kph=30.0, slip_deg=3.0, seed=2)]
    sae = cf.write_campaign(tmp_path / "sae", runs, cf.CampaignConfig(campaign_id="sae"))
    iso = cf.write_campaign(
        tmp_path / "iso", runs, cf.CampaignConfig(campaign_id="iso", sign_convention="ISO")
    )
    lake = tmp_path / "lake"
    ingest_campaign(sae, lake)
    ingest_campaign(iso, lake)
    f_sae = scan_table(lake, "forces", campaign="sae").collect()
    f_iso = scan_table(lake, "forces", campaign="iso").collect()
    for column in ("fx_n", "fy_n", "fz_n", "mz_nm", "slip_angle_deg"):
        assert f_sae[column].to_list() == pytest.approx(f_iso[column].to_list(), abs=0.11), column
    assert f_sae["fz_n"].mean() > 0  # Fz > 0 under load
    assert f_sae["fy_n"].mean() < 0 < f_sae["slip_angle_deg"].mean()  # SAE: positive slip, negative Fy


def test_copying_a_campaign_folder_elsewhere_does_not_reingest(tiny, lake, tmp_path):
    ingest_campaign(tiny, lake)
    moved = Path(shutil.copytree(tiny, tmp_path / "moved"))
    assert {o.action for o in ingest_campaign(moved, lake).outcomes} == {"skipped"}


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:64])


def test_a_damaged_runs_part_never_costs_the_data_of_a_run_whose_raw_files_are_gone(tiny, lake):
    """Issue 20, item 1: repair read an unreadable runs table as empty and deleted every run's data."""
    ingest_campaign(tiny, lake)
    gone, kept = "DR-060-01", "FR-060-01"
    day_of = {r["run"]: r["day"] for r in scan_table(lake, "runs").collect().iter_rows(named=True)}
    keys = {"campaign": "fixture-campaign", "day": day_of[gone], "run": gone}
    data_before = {t: store.part_path(lake, t, keys).read_bytes() for t in ("signals", "forces")}
    # the run's raw files and plan row leave the campaign folder (the docs: its lake data stays) …
    for path in tiny.rglob(f"{gone}.*"):
        path.unlink()
    plan = tiny / "test_plan.csv"
    plan.write_text("".join(line for line in plan.read_text().splitlines(True) if gone not in line))
    # … and its runs part, and that of a run still in the folder, are damaged
    _truncate(store.part_path(lake, "runs", keys))
    kept_keys = {"campaign": "fixture-campaign", "day": day_of[kept], "run": kept}
    _truncate(store.part_path(lake, "runs", kept_keys))
    summary = ingest_campaign(tiny, lake)
    for table, data in data_before.items():
        assert store.part_path(lake, table, keys).read_bytes() == data, table  # never deleted
    notes = [n for n in summary.notes if "cannot be read" in n.problem]
    assert len(notes) == 2 and any(f"run={gone}" in n.where for n in notes)
    assert all("data is kept" in n.problem for n in notes)
    # the run still in the folder is rebuilt from its raw files, its data visible again
    assert {o.run: o.action for o in summary.outcomes}[kept] in ("ingested", "replaced")
    assert store.read_part(lake, "runs", kept_keys).column("status")[0].as_py() == "ingested"
    assert scan_table(lake, "signals", runs=kept).collect().height > 0


def test_a_rerun_rebuilds_a_part_with_flipped_bytes_instead_of_skipping_it(tiny, lake):
    from tirelake.lake.verify import verify_lake

    ingest_campaign(tiny, lake)
    signals = next(lake.glob("signals/*/*/run=FR-060-01/part-0.parquet"))
    clean = signals.read_bytes()
    flipped = bytearray(clean)
    flipped[len(clean) // 2] ^= 0xFF  # same size: the size check alone kept it
    signals.write_bytes(bytes(flipped))
    assert not verify_lake(lake).clean
    summary = ingest_campaign(tiny, lake)
    actions = {o.run: o.action for o in summary.outcomes}
    assert actions["FR-060-01"] == "replaced" and actions["DR-060-01"] == "skipped"
    assert signals.read_bytes() == clean  # rebuilt from the raw files, byte for byte
    assert verify_lake(lake).clean
