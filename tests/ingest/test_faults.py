"""Every item of the raw-format contract's "What can be wrong", each deliberately made, each named.

Each test damages one thing in a copy of the tiny campaign and checks: the damaged run ends
quarantined (or unlabelled, or flagged) with a reason that names the campaign, the run, the file
and the problem; the other runs are ingested; nothing of the damaged run is stored when it is
quarantined.
"""

from __future__ import annotations

import errno
import shutil
from pathlib import Path

import numpy as np
import pytest
import tirelake_tests_campaign_fixtures as cf  # loaded by this folder's conftest.py

from tirelake.errors import BadInputError
from tirelake.lake import store
from tirelake.lake.scan import scan_table
from tirelake.lake.schemas import Q_DROPOUT, Q_INDEX, Q_NAN, Q_SATURATED, Q_SPIKE
from tirelake.steps.ingest import ingest_campaign

CAMPAIGN = "fixture-campaign"
RUN, DAY = "FR-060-01", cf.DAY1
OTHERS = {"CO-030-01", "DR-060-01"}


def _ingest(campaign: Path, lake: Path):
    summary = ingest_campaign(campaign, lake)
    by_run = {o.run: o for o in summary.outcomes}
    return summary, by_run


def _keys(run: str = RUN, day: str = DAY) -> dict[str, object]:
    import datetime as dt

    return {"campaign": CAMPAIGN, "day": dt.date.fromisoformat(day), "run": run}


def _runs_row(lake: Path, run: str = RUN, day: str = DAY) -> dict:
    table = store.read_part(lake, "runs", _keys(run, day))
    assert table is not None, f"no runs row for {day}/{run}"
    return table.to_pylist()[0]


def _assert_quarantined(lake: Path, by_run: dict, *words: str, run: str = RUN, day: str = DAY) -> str:
    outcome = by_run[run]
    assert outcome.action == "quarantined", outcome
    reason = outcome.reason or ""
    for word in (f"campaign {CAMPAIGN}", f"run {run}", *words):
        assert word in reason, f"{word!r} not in {reason!r}"
    row = _runs_row(lake, run, day)
    assert row["status"] == "quarantined" and row["reason"] == reason
    for table in ("signals", "forces"):
        assert not store.part_path(lake, table, _keys(run, day)).exists()
    for other in OTHERS - {run}:
        assert by_run[other].status == "ingested", by_run[other]
    return reason


def _tdms(campaign: Path, run: str = RUN, day: str = DAY) -> Path:
    return campaign / day / f"{run}.tdms"


def _dat(campaign: Path, run: str = RUN, day: str = DAY) -> Path:
    return campaign / day / f"{run}.dat"


# --- the DAQ's file --------------------------------------------------------------------------------


def test_a_clean_campaign_ingests_every_run(tiny, lake):
    summary, by_run = _ingest(tiny, lake)
    assert {o.action for o in summary.outcomes} == {"ingested"}
    assert summary.exit_code == 0
    assert set(by_run) == OTHERS | {RUN}


def test_truncated_tdms_is_quarantined(tiny, lake):
    path = _tdms(tiny)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, f"{DAY}/{RUN}.tdms", "truncated")


def test_tdms_cut_in_its_header_is_called_truncated_not_a_missing_property(tiny, lake):
    path = _tdms(tiny)
    path.write_bytes(path.read_bytes()[:300])
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, "truncated")


def test_corrupt_tdms_is_quarantined(tiny, lake):
    _tdms(tiny).write_bytes(b"this is not a TDMS file" * 100)
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, f"{RUN}.tdms", "corrupt")


def test_missing_channel_is_quarantined(tiny, lake):
    cf.rewrite_tdms(_tdms(tiny), drop="ay")
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, "channel 'ay'", "missing")


def test_channels_of_different_lengths_are_quarantined(tiny, lake):
    cf.rewrite_tdms(_tdms(tiny), lengths={"sync": 1000})
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, "different lengths")


def test_daq_rate_other_than_the_campaigns_is_quarantined(tiny, lake):
    cf.rewrite_tdms(_tdms(tiny), rate_hz=5000.0)
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, "5000 Hz", "daq.sample_rate_hz")


def test_tdms_of_another_run_is_quarantined(tiny, lake):
    cf.rewrite_tdms(_tdms(tiny), properties={"run_id": "CO-030-01"})
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, "run_id", "CO-030-01")


def test_nans_are_stored_as_null_and_flagged(tiny, lake):
    def nans(rec):
        rec.ax[1000:1010] = np.nan
        rec.sync[5] = np.nan

    cf.rewrite_tdms(_tdms(tiny), nans)
    _, by_run = _ingest(tiny, lake)
    assert by_run[RUN].status == "ingested"
    assert "nan_samples" in by_run[RUN].flags
    signals = scan_table(lake, "signals", runs=RUN).collect()
    assert signals["ax_g"].null_count() == 10
    assert signals["ax_g"].is_nan().sum() == 0  # NaN never stored as a value
    assert signals["sync_v"].null_count() == 1
    assert (signals["quality"] & Q_NAN > 0).sum() == 11
    assert _runs_row(lake)["nan_samples"] == 11


def test_nan_in_flattrac_forces_is_null_and_flagged(tiny, lake):
    def nans(rec):
        rec.channels["FZ"][10:13] = np.nan

    cf.rewrite_dat(_dat(tiny), nans)
    _, by_run = _ingest(tiny, lake)
    assert by_run[RUN].status == "ingested"
    assert "forces_nan" in by_run[RUN].flags
    forces = scan_table(lake, "forces", runs=RUN).collect()
    assert forces["fz_n"].null_count() == 3 and forces["fz_n"].is_nan().sum() == 0


def test_an_all_nan_channel_is_quarantined(tiny, lake):
    def nans(rec):
        rec.az[:] = np.nan

    cf.rewrite_tdms(_tdms(tiny), nans)
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, "channel 'az'", "only NaN")


def test_saturated_accelerometer_is_flagged(tiny, lake):
    def rail(rec):
        rec.az[2000:2004] = 500.0
        rec.ax[3000] = -500.0

    cf.rewrite_tdms(_tdms(tiny), rail)
    _, by_run = _ingest(tiny, lake)
    assert by_run[RUN].status == "ingested" and "saturated" in by_run[RUN].flags
    signals = scan_table(lake, "signals", runs=RUN).collect()
    assert (signals["quality"] & Q_SATURATED > 0).sum() == 5


def test_slip_ring_dropouts_zeros_and_spikes_are_flagged(tiny, lake):
    def slip_ring(rec):
        for axis in (rec.ax, rec.ay, rec.az):
            axis[4000:4007] = 0.0  # contact open: zeros
        rec.ax[9000:9003], rec.ay[9000:9003], rec.az[9000:9003] = 300.0, -280.0, 400.0  # contact bounce
        rec.ay[12000] = rec.ay[11999] + 350.0  # a one-sample spike on one axis

    cf.rewrite_tdms(_tdms(tiny), slip_ring)
    _, by_run = _ingest(tiny, lake)
    assert by_run[RUN].status == "ingested"
    assert {"dropouts", "spikes"} <= set(by_run[RUN].flags)
    quality = scan_table(lake, "signals", runs=RUN).collect()["quality"]
    assert (quality & Q_DROPOUT > 0).sum() == 7
    assert (quality & Q_SPIKE > 0).sum() == 4
    row = _runs_row(lake)
    assert row["dropout_samples"] == 7 and row["spike_samples"] == 4


def test_clean_runs_have_no_false_flags(tiny, lake):
    summary, _ = _ingest(tiny, lake)
    assert all(not o.flags for o in summary.outcomes)


@pytest.mark.parametrize("kind", ["missing", "extra"])
def test_missing_or_extra_index_pulse_is_flagged(tiny, lake, kind):
    def damage(rec):
        pulses = np.flatnonzero(rec.index)
        if kind == "missing":
            rec.index[pulses[3]] = 0
        else:
            rec.index[(pulses[3] + pulses[4]) // 2] = 1

    cf.rewrite_tdms(_tdms(tiny), damage)
    _, by_run = _ingest(tiny, lake)
    assert by_run[RUN].status == "ingested" and "index_irregular" in by_run[RUN].flags
    quality = scan_table(lake, "signals", runs=RUN).collect()["quality"]
    assert (quality & Q_INDEX > 0).sum() == (1 if kind == "missing" else 2)


# --- the Flat-Trac's file ---------------------------------------------------------------------------


def test_flattrac_wrong_header_is_quarantined(tiny, lake):
    cf.edit_dat(_dat(tiny), lambda lines: [lines[0].replace("FZ", "FZZ"), *lines[1:]])
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, f"{RUN}.dat, line 1", "wrong header")


def test_flattrac_wrong_units_are_quarantined(tiny, lake):
    cf.edit_dat(
        _dat(tiny), lambda lines: [lines[0], lines[1].replace("N\tN\tN\t", "lbf\tlbf\tlbf\t"), *lines[2:]]
    )
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, f"{RUN}.dat, line 2", "unit 'lbf'")


def test_flattrac_unparsable_row_is_quarantined(tiny, lake):
    def garble(lines):
        lines[40] = lines[40].replace("\t", "\tabc", 1)
        return lines

    cf.edit_dat(_dat(tiny), garble)
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, f"{RUN}.dat, line 41", "not a number")


def test_flattrac_rate_other_than_the_campaigns_is_quarantined(tiny, lake):
    def slow(rec):
        rec.channels["ET"] = rec.channels["ET"] * 2.0

    cf.rewrite_dat(_dat(tiny), slow)
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, "100 Hz", "flattrac.sample_rate_hz")


# --- the clocks ---------------------------------------------------------------------------------------


def _assert_unlabelled(lake: Path, by_run: dict, *words: str) -> None:
    outcome = by_run[RUN]
    assert outcome.action == "unlabelled" and outcome.status == "unlabelled", outcome
    for word in (f"campaign {CAMPAIGN}", f"run {RUN}", "clocks cannot be aligned", *words):
        assert word in (outcome.reason or ""), f"{word!r} not in {outcome.reason!r}"
    assert store.part_path(lake, "signals", _keys()).exists()
    assert not store.part_path(lake, "forces", _keys()).exists()
    assert scan_table(lake, "signals", runs=RUN).collect().height > 0  # visible: signals are committed
    assert scan_table(lake, "forces", runs=RUN).collect().height == 0
    for other in OTHERS:
        assert by_run[other].status == "ingested"


def test_no_sync_pulses_leaves_the_run_unlabelled(tiny, lake):
    def flat(rec):
        rec.sync[:] = 0.0

    cf.rewrite_tdms(_tdms(tiny), flat)
    _, by_run = _ingest(tiny, lake)
    _assert_unlabelled(lake, by_run, f"{DAY}/{RUN}.tdms (channel sync)", "no sync pulses")


def test_no_start_pulse_leaves_the_run_unlabelled(tiny, lake):
    def no_start(rec):
        ft = rec.channels["SYNC"]
        high = ft > 2.5
        runs = np.flatnonzero(np.diff(high.astype(np.int8)) == 1) + 1
        for r in runs:
            width = np.argmax(~high[r:])
            ft[r + 2 : r + width] = 0.0  # every pulse cut to 10 ms

    cf.rewrite_dat(_dat(tiny), no_start)
    _, by_run = _ingest(tiny, lake)
    _assert_unlabelled(lake, by_run, f"{RUN}.dat (channel SYNC)", "no test-start pulse")


def test_wheel_speed_contradicting_the_fit_leaves_the_run_unlabelled(tiny, lake):
    def wrong_wheel(rec):
        rec.channels["N"] = rec.channels["N"] * 1.2  # not this run's wheel

    cf.rewrite_dat(_dat(tiny), wrong_wheel)
    _, by_run = _ingest(tiny, lake)
    _assert_unlabelled(lake, by_run, "wheel speed N", "differ by")


# --- the folder and the plan -----------------------------------------------------------------------------


def test_missing_dat_file_is_quarantined(tiny, lake):
    _dat(tiny).unlink()
    _, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, f"{RUN}.dat is missing from {DAY}/")


def test_plan_row_with_no_files_is_quarantined(tiny, lake):
    _tdms(tiny).unlink()
    _dat(tiny).unlink()
    _, by_run = _ingest(tiny, lake)
    reason = _assert_quarantined(lake, by_run, "neither", f"{RUN}.tdms", f"{RUN}.dat")
    assert "copy the missing file" in reason


def test_extra_recording_not_in_the_plan_is_quarantined(tiny, lake):
    shutil.copy(_tdms(tiny), tiny / DAY / "XX-999.tdms")
    shutil.copy(_dat(tiny), tiny / DAY / "XX-999.dat")
    (tiny / DAY / "notes.txt").write_text("operator notes")
    summary, by_run = _ingest(tiny, lake)
    _assert_quarantined(lake, by_run, "XX-999.tdms", "not in test_plan.csv", run="XX-999")
    assert by_run[RUN].status == "ingested"
    assert any("notes.txt" in n.where for n in summary.notes)


def test_a_run_recorded_twice_keeps_the_good_copy(tiny, lake):
    _ingest(tiny, lake)
    before = {p: p.read_bytes() for p in lake.rglob("*.parquet")}
    other_day = tiny / cf.DAY2
    shutil.copy(_tdms(tiny), other_day / f"{RUN}.tdms")
    shutil.copy(_dat(tiny), other_day / f"{RUN}.dat")
    summary, _ = _ingest(tiny, lake)
    outcomes = {o.day.isoformat(): o for o in summary.outcomes if o.run == RUN}
    # the planned copy is untouched and still ingested …
    assert outcomes[DAY].action == "skipped" and outcomes[DAY].status == "ingested"
    for path, data in before.items():
        assert path.read_bytes() == data, path
    # … the second recording is quarantined on its own day, with a reason that says so
    assert outcomes[cf.DAY2].status == "quarantined"
    row = _runs_row(lake, RUN, cf.DAY2)
    assert "second recording" in row["reason"] and f"run {RUN}" in row["reason"]
    days = scan_table(lake, "signals", runs=RUN).collect()["day"].unique().to_list()
    assert [d.isoformat() for d in days] == [DAY]


def test_a_run_planned_twice_keeps_what_was_ingested(tiny, lake):
    _ingest(tiny, lake)
    before = {p: p.read_bytes() for p in lake.rglob("*.parquet")}
    plan = tiny / "test_plan.csv"
    lines = plan.read_text().splitlines()
    row = next(line for line in lines if line.startswith(RUN))
    plan.write_text("\n".join([*lines, row.replace(DAY, cf.DAY2)]) + "\n")
    summary, _ = _ingest(tiny, lake)
    outcomes = [o for o in summary.outcomes if o.run == RUN]
    kept = [o for o in outcomes if o.day.isoformat() == DAY]
    assert kept and kept[0].action == "kept" and kept[0].status == "ingested"
    assert "planned twice" in (kept[0].reason or "")
    for path, data in before.items():
        assert path.read_bytes() == data, path
    assert _runs_row(lake, RUN, cf.DAY2)["status"] == "quarantined"


def test_a_bad_new_version_of_an_ingested_run_keeps_the_good_one(tiny, lake):
    _ingest(tiny, lake)
    before = {p: p.read_bytes() for p in lake.rglob("*.parquet")}
    path = _tdms(tiny)
    path.write_bytes(path.read_bytes()[:-5000])
    _, by_run = _ingest(tiny, lake)
    assert by_run[RUN].action == "kept" and by_run[RUN].status == "ingested"
    assert "truncated" in (by_run[RUN].reason or "")
    for p, data in before.items():
        assert p.read_bytes() == data, p
    assert scan_table(lake, "signals", runs=RUN).collect().height > 0


def test_missing_campaign_folder_is_bad_input(tmp_path, lake):
    with pytest.raises(BadInputError, match="does not exist"):
        ingest_campaign(tmp_path / "nowhere", lake)
    assert not lake.exists()


def test_folder_without_campaign_yaml_is_bad_input(tiny, lake):
    (tiny / "campaign.yaml").unlink()
    with pytest.raises(BadInputError, match=r"no campaign\.yaml"):
        ingest_campaign(tiny, lake)


def test_read_only_lake_is_a_clear_error(tiny, tmp_path, monkeypatch):
    lake = tmp_path / "ro-lake"
    lake.mkdir()
    real = Path.write_bytes

    def read_only(self, data):  # what a read-only mount answers
        if self.parent == lake:
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", read_only)
    with pytest.raises(store.LakeNotWritableError, match="read-only file system"):
        ingest_campaign(tiny, lake)


@pytest.mark.skipif(__import__("os").geteuid() == 0, reason="root ignores file permissions")
def test_lake_without_write_permission_is_a_clear_error(tiny, tmp_path):
    lake = tmp_path / "locked"
    lake.mkdir()
    lake.chmod(0o555)
    try:
        with pytest.raises(store.LakeNotWritableError, match="not writable"):
            ingest_campaign(tiny, lake)
    finally:
        lake.chmod(0o755)


def test_lake_path_that_is_a_file_is_a_clear_error(tiny, tmp_path):
    lake = tmp_path / "a-file"
    lake.write_text("not a folder")
    with pytest.raises(store.LakeNotWritableError, match="not a folder"):
        ingest_campaign(tiny, lake)


def test_tdms_cut_at_a_segment_boundary_is_flagged(tiny, lake):
    """A file cut exactly between segments reads as a valid, shorter run: only the other clock tells."""
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    from tirelake.rig.tdms_io import CHANNELS, read_daq_tdms

    path = _tdms(tiny)
    rec = read_daq_tdms(path)
    third = rec.n_samples // 3
    props = {
        "run_id": rec.run_id,
        "campaign_id": rec.campaign_id,
        "start_time": rec.start_time,
        "sensor_serial": rec.sensor_serial,
    }
    with TdmsWriter(str(path)) as writer:  # three segments, as a DAQ writing in blocks does
        for part in (slice(0, third), slice(third, 2 * third), slice(2 * third, None)):
            objects = [RootObject(properties=props), GroupObject("tire")]
            for name, (dtype, _, unit) in CHANNELS.items():
                data = np.ascontiguousarray(rec.channel(name)[part], dtype=dtype)
                cprops = {"wf_increment": 1e-4, "wf_start_offset": 0.0, "unit_string": unit}
                objects.append(ChannelObject("tire", name, data, properties=cprops))
            writer.write_segment(objects)
    data = path.read_bytes()
    last_segment = data.rindex(b"TDSm")  # the third segment's lead-in
    path.write_bytes(data[:last_segment])
    assert read_daq_tdms(path).n_samples == 2 * third  # nptdms: a valid, shorter file
    _, by_run = _ingest(tiny, lake)
    assert by_run[RUN].status == "ingested"
    assert "daq_ends_early" in by_run[RUN].flags


def test_dat_cut_at_a_line_boundary_is_flagged(tiny, lake):
    cf.edit_dat(_dat(tiny), lambda lines: lines[: len(lines) // 2])
    _, by_run = _ingest(tiny, lake)
    assert by_run[RUN].status == "ingested"
    assert "flattrac_ends_early" in by_run[RUN].flags


def test_missing_test_plan_is_bad_input(tiny, lake):
    (tiny / "test_plan.csv").unlink()
    with pytest.raises(BadInputError, match=r"test_plan\.csv"):
        ingest_campaign(tiny, lake)


def test_slip_ring_flags_match_the_simulators_truth(sim_template):
    """Every simulated dropout sample (zeros or a spike) is flagged, every clipped sample saturated."""
    import polars as pl

    lake = sim_template / "lake-flags"
    ingest_campaign(sim_template / "campaign", lake)
    runs = scan_table(lake, "runs").collect()
    truth = pl.read_parquet(sim_template / "truth" / "runs.parquet")
    joined = runs.join(
        truth.select("run", pl.col("dropout_samples").alias("true_dropouts"), "clipped_samples"), on="run"
    )
    assert joined["true_dropouts"].sum() > 0  # the seed was chosen to have some
    for row in joined.iter_rows(named=True):
        assert row["dropout_samples"] + row["spike_samples"] == row["true_dropouts"], row["run"]
        assert row["saturated_samples"] == row["clipped_samples"], row["run"]
