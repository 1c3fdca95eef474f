"""One run, from its two raw files to its three lake partitions: the per-run step.

Order of work, and why:

1. Hash the raw files. The run's ``input_key`` (raw hashes + plan row + campaign.yaml + the
   ingest's parameters and version) decides whether anything changed: an unchanged run whose
   stored partitions are intact is skipped without reading it.
2. Read and check everything in memory: nothing is written until the run's fate is known.
3. Commit. A quarantined run never replaces a stored good one (a bad copy appearing later must not
   wipe the good one). Otherwise the old commit record is removed first, the data partitions are
   written, and the new ``runs`` row, holding the data files' content hashes, is written last. A
   process killed anywhere in between leaves a run without a commit record: invisible to readers,
   and redone by the next ingest.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from tirelake.errors import RawFormatError
from tirelake.ingest import reasons
from tirelake.ingest.clock import ClockAlignmentError, ClockFit, fit_clocks
from tirelake.ingest.convert import forces_table, signals_table
from tirelake.ingest.discover import RunJob
from tirelake.ingest.params import IngestParams
from tirelake.ingest.validate import (
    DAQ_ENDS_EARLY,
    FLATTRAC_ENDS_EARLY,
    SYNC_PULSES_REJECTED,
    assess_daq,
    assess_flattrac,
    tdms_truncation,
)
from tirelake.ingest.wheel_speed import check_wheel_speed
from tirelake.lake import store
from tirelake.lake.location import Lake, S3Lake
from tirelake.lake.schemas import INGESTED, QUARANTINED, RUNS, UNLABELLED, check_table
from tirelake.rig.campaign import CampaignSpec
from tirelake.rig.flattrac_io import CHANNELS as DAT_CHANNELS
from tirelake.rig.flattrac_io import read_flattrac_dat
from tirelake.rig.tdms_io import CHANNELS as TDMS_CHANNELS
from tirelake.rig.tdms_io import DaqRecording, read_daq_tdms

INGEST_VERSION = "1"  # bump when the same input would give a different lake

# what happened to a run in this ingest (the summary's vocabulary)
ACTION_INGESTED = "ingested"
ACTION_UNLABELLED = "unlabelled"
ACTION_QUARANTINED = "quarantined"
ACTION_REPLACED = "replaced"  # a changed input replaced a stored good run
ACTION_SKIPPED = "skipped"  # unchanged input, stored partitions intact
ACTION_KEPT = "kept"  # a bad input for a run stored earlier: the stored run is kept untouched
ACTION_FAILED = "failed"  # an internal error (a bug or the machine, not the data)

# nptdms logs a warning for every damaged file it reads; the ingest reports those itself
logging.getLogger("nptdms").setLevel(logging.ERROR)


@dataclass(frozen=True)
class IngestContext:
    lake: Lake  # a folder or an s3:// lake
    campaign_dir: Path
    spec: CampaignSpec
    params: IngestParams
    campaign_sha256: str


@dataclass(frozen=True)
class RunOutcome:
    day: dt.date
    run: str
    action: str
    status: str | None  # the run's status in the lake afterwards (None: no row)
    reason: str | None
    flags: tuple[str, ...] = ()
    daq_samples: int = 0
    flattrac_samples: int = 0
    seconds: float = 0.0

    @property
    def channel_samples(self) -> int:
        """Samples read, over all channels of both files: the throughput figure's unit."""
        return self.daq_samples * len(TDMS_CHANNELS) + self.flattrac_samples * len(DAT_CHANNELS)


@dataclass
class _Evaluation:
    status: str
    reason: str | None
    row: dict[str, Any]
    flags: list[str] = field(default_factory=list)
    signals: pa.Table | None = None
    forces: pa.Table | None = None
    daq_samples: int = 0
    flattrac_samples: int = 0


def campaign_sha256(spec: CampaignSpec) -> str:
    return hashlib.sha256(json.dumps(spec.raw, sort_keys=True, default=str).encode()).hexdigest()


def ingest_run(job: RunJob, ctx: IngestContext) -> RunOutcome:
    """Ingest one run into the lake and say what happened. Raises only on internal failures."""
    started = time.perf_counter()
    existing = _existing_row(ctx.lake, job.keys)
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="hash") as pool:
        hashes = {
            suffix: pool.submit(_file_facts, path)
            for suffix, path in ((".tdms", job.tdms), (".dat", job.dat))
        }
        row = _base_row(job, ctx)
        if existing is not None:  # only then can the run be unchanged: settle that before reading
            _apply_hashes(row, hashes)
            key = _input_key(job, ctx, row)
            if existing.get("input_key") == key and _intact(ctx.lake, job.keys, existing):
                return RunOutcome(
                    job.day,
                    job.run_id,
                    ACTION_SKIPPED,
                    existing["status"],
                    existing.get("reason"),
                    tuple(existing.get("flags") or ()),
                    seconds=time.perf_counter() - started,
                )
        evaluation = _evaluate(job, ctx, row)  # reads while the hashes are computed
        _apply_hashes(row, hashes)
    row["input_key"] = _input_key(job, ctx, row)
    action = _commit(ctx, job, existing, evaluation)
    status = existing["status"] if action == ACTION_KEPT else evaluation.status
    return RunOutcome(
        day=job.day,
        run=job.run_id,
        action=action,
        status=status,
        reason=evaluation.reason,
        flags=tuple(evaluation.flags),
        daq_samples=evaluation.daq_samples,
        flattrac_samples=evaluation.flattrac_samples,
        seconds=time.perf_counter() - started,
    )


# --- input facts --------------------------------------------------------------------------------


def _file_facts(path: Path | None) -> tuple[str, int] | None:
    if path is None:
        return None
    return store.sha256_file(path), path.stat().st_size


def _apply_hashes(row: dict[str, Any], hashes: dict[str, Future]) -> None:
    for suffix, column in ((".tdms", "tdms"), (".dat", "dat")):
        facts = hashes[suffix].result()
        row[f"{column}_sha256"], row[f"{column}_bytes"] = facts if facts else (None, None)


def _input_key(job: RunJob, ctx: IngestContext, row: dict[str, Any]) -> str:
    doc = {
        "version": INGEST_VERSION,
        "campaign": ctx.campaign_sha256,
        "params": ctx.params.fingerprint(),
        "plan": job.plan.to_record() if job.plan else None,
        "problem": job.problem,
        "tdms": [row.get("tdms_file"), row.get("tdms_sha256")],
        "dat": [row.get("dat_file"), row.get("dat_sha256")],
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _base_row(job: RunJob, ctx: IngestContext) -> dict[str, Any]:
    row: dict[str, Any] = {name: None for name in RUNS.schema.names}
    row.update(flags=[], ingest_version=INGEST_VERSION, input_key="")
    if job.plan is not None:
        p = job.plan
        row.update(
            maneuver=p.maneuver,
            profile=p.profile,
            speed_kph=p.speed_kph,
            pressure_kpa=p.pressure_kpa,
            load_n=p.load_n.format(),
            load_min_n=p.load_n.lo,
            load_max_n=p.load_n.hi,
            slip_angle_deg=p.slip_angle_deg.format(),
            slip_angle_min_deg=p.slip_angle_deg.lo,
            slip_angle_max_deg=p.slip_angle_deg.hi,
            torque_nm=p.torque_nm.format(),
            torque_min_nm=p.torque_nm.lo,
            torque_max_nm=p.torque_nm.hi,
            repeat=p.repeat,
            notes=p.notes,
            plan_line=p.line,
        )
    for column, path in (("tdms_file", job.tdms), ("dat_file", job.dat)):
        if path is not None:
            row[column] = reasons.file_label(path, ctx.campaign_dir)
    spec = ctx.spec
    row.update(
        daq_rate_hz=spec.daq_rate_hz,
        flattrac_rate_hz=spec.flattrac_rate_hz,
        encoder_counts_per_rev=spec.encoder_counts_per_rev,
    )
    return row


# --- reading and checking -------------------------------------------------------------------------


def _evaluate(job: RunJob, ctx: IngestContext, row: dict[str, Any]) -> _Evaluation:
    cid, run = ctx.spec.campaign_id, job.run_id

    def quarantine(reason: str, **extra: Any) -> _Evaluation:
        return _Evaluation(QUARANTINED, reason, row, **extra)

    if job.problem:
        return quarantine(job.problem)
    assert job.tdms is not None and job.dat is not None
    tdms_name = row["tdms_file"]
    truncated = tdms_truncation(job.tdms)
    if truncated:
        return quarantine(reasons.run_reason(cid, run, tdms_name, truncated, reasons.REEXPORT_TDMS))
    try:
        daq = read_daq_tdms(job.tdms, expected_rate_hz=ctx.spec.daq_rate_hz)
    except RawFormatError as exc:
        return quarantine(reasons.raw_format_reason(cid, run, exc, ctx.campaign_dir))
    mismatch = _identity_problem(daq, cid, run)
    if mismatch:
        return quarantine(reasons.run_reason(cid, run, tdms_name, mismatch, reasons.MISMATCH))
    quality = assess_daq(daq, ctx.spec.sensor_range_g, ctx.spec.encoder_counts_per_rev, ctx.params.quality)
    flags = list(quality.flags)
    row.update(
        daq_start_time=daq.start_time,
        sensor_serial=daq.sensor_serial,
        daq_rate_hz=daq.sample_rate_hz,
        daq_samples=daq.n_samples,
        daq_duration_s=daq.duration_s,
        nan_samples=quality.nan_samples,
        saturated_samples=quality.saturated_samples,
        dropout_samples=quality.dropout_samples,
        spike_samples=quality.spike_samples,
        index_pulses=quality.index_pulses,
        index_irregular=quality.index_irregular,
    )
    counts = {"daq_samples": daq.n_samples}
    if quality.all_nan_channel:
        return quarantine(
            reasons.run_reason(
                cid,
                run,
                f"{tdms_name}, channel '{quality.all_nan_channel}':",
                "holds only NaN (no data was recorded)",
                reasons.REEXPORT_TDMS,
            ),
            flags=flags,
            **counts,
        )
    try:
        ft = read_flattrac_dat(job.dat, expected_rate_hz=ctx.spec.flattrac_rate_hz)
    except RawFormatError as exc:
        return quarantine(reasons.raw_format_reason(cid, run, exc, ctx.campaign_dir), flags=flags, **counts)
    ft_quality = assess_flattrac(ft)
    flags += ft_quality.flags
    counts["flattrac_samples"] = ft.n_samples
    row.update(
        flattrac_samples=ft.n_samples,
        flattrac_measured_rate_hz=ft.sample_rate_hz,
        flattrac_duration_s=float(ft["ET"][-1] - ft["ET"][0]) + 1.0 / ft.sample_rate_hz,
        forces_nan_samples=ft_quality.nan_samples,
    )
    signals = signals_table(daq, quality.quality, quality.nan_masks)
    try:
        fit = fit_clocks(
            daq.sync,
            daq.sample_rate_hz,
            ft["SYNC"],
            ft["ET"],
            ctx.params.sync,
            names=(tdms_name, row["dat_file"]),
        )
    except ClockAlignmentError as exc:
        return _unlabelled(cid, run, str(exc), row, flags, signals, counts)
    _record_fit(row, fit)
    if fit.rejected:
        flags.append(SYNC_PULSES_REJECTED)
    ft_end_on_daq_clock = float(fit.to_daq(ft["ET"][-1:])[0])
    flags += _end_mismatch(daq.duration_s, ft_end_on_daq_clock, ctx.params.quality.end_mismatch_s)
    wheel = check_wheel_speed(
        daq.encoder,
        daq.sample_rate_hz,
        ctx.spec.encoder_counts_per_rev,
        ft["N"],
        ft["ET"],
        fit,
        ctx.params.wheel_speed,
    )
    row.update(
        wheel_speed_rel_diff=wheel.rel_diff,
        wheel_speed_lag_s=wheel.lag_s,
        wheel_speed_correlation=wheel.correlation,
    )
    if wheel.problem:
        return _unlabelled(cid, run, wheel.problem, row, flags, signals, counts)
    forces = forces_table(ft, fit, ctx.spec.force_sign_convention)
    return _Evaluation(INGESTED, None, row, flags, signals, forces, **counts)


def _unlabelled(
    cid: str,
    run: str,
    why: str,
    row: dict[str, Any],
    flags: list[str],
    signals: pa.Table,
    counts: dict[str, int],
) -> _Evaluation:
    reason = reasons.run_reason(cid, run, None, f"the clocks cannot be aligned: {why}", reasons.CLOCKS)
    return _Evaluation(UNLABELLED, reason, row, flags, signals, None, **counts)


def _end_mismatch(daq_end_s: float, flattrac_end_s: float, tolerance_s: float) -> list[str]:
    """Both systems stop within about a second of each other; much more suggests a file cut short
    at a boundary no format check can see (a TDMS segment, a .dat line)."""
    if flattrac_end_s - daq_end_s > tolerance_s:
        return [DAQ_ENDS_EARLY]
    if daq_end_s - flattrac_end_s > tolerance_s:
        return [FLATTRAC_ENDS_EARLY]
    return []


def _identity_problem(daq: DaqRecording, campaign: str, run: str) -> str | None:
    if daq.run_id != run:
        return f"says it records run '{daq.run_id}' (file property run_id), not {run}"
    if daq.campaign_id != campaign:
        return f"says it belongs to campaign '{daq.campaign_id}' (file property campaign_id), not {campaign}"
    return None


def _record_fit(row: dict[str, Any], fit: ClockFit) -> None:
    row.update(
        clock_method=fit.method,
        clock_offset_s=fit.offset_s,
        clock_scale=fit.scale,
        clock_drift_ppm=fit.drift_ppm,
        clock_residual_s=fit.residual_s,
        clock_max_residual_s=fit.max_residual_s,
        clock_uncertainty_s=fit.uncertainty_s,
        clock_pulses=fit.pulses,
        clock_rejected_pulses=fit.rejected,
        clock_start_daq_s=fit.start_daq_s,
        clock_start_flattrac_s=fit.start_flattrac_s,
        clock_ls_offset_s=fit.ls_offset_s,
        clock_ls_scale=fit.ls_scale,
        clock_ls_shift_s=fit.ls_shift_s,
    )


# --- the lake -----------------------------------------------------------------------------------------


def _existing_row(lake: Lake, keys: dict[str, object]) -> dict[str, Any] | None:
    try:
        table = store.read_part(lake, RUNS.name, keys)
    except Exception:  # an unreadable commit record is no commit: the run is redone
        return None
    if table is None or table.num_rows != 1:
        return None
    return table.to_pylist()[0]


def _intact(lake: Lake, keys: dict[str, object], row: dict[str, Any]) -> bool:
    """The partitions a commit record names are there, with the recorded sizes and content hashes.

    On a folder lake the hash is read through ``mmap`` from the page cache (the demo's 134 MB in
    well under a second), so flipped bytes are found; on object storage the size is compared and
    the store's own checksums guard the bytes (hashing would download the whole lake).
    """
    for table in ("signals", "forces"):
        size = row.get(f"{table}_bytes")
        if store.part_size(lake, table, keys) != size:
            return False
        local = size is not None and not isinstance(lake, S3Lake)
        if local and store.part_sha256(lake, table, keys) != row.get(f"{table}_sha256"):
            return False
    return True


def _commit(ctx: IngestContext, job: RunJob, existing: dict[str, Any] | None, ev: _Evaluation) -> str:
    keys = job.keys
    fsync = ctx.params.fsync
    row = ev.row
    row.update(status=ev.status, reason=ev.reason, flags=list(ev.flags))
    good_before = existing is not None and existing.get("status") in (INGESTED, UNLABELLED)
    if ev.status == QUARANTINED:
        if good_before:
            return ACTION_KEPT
        store.remove_part(ctx.lake, "signals", keys)
        store.remove_part(ctx.lake, "forces", keys)
        store.write_part(ctx.lake, RUNS.name, keys, _runs_table(row), fsync=fsync)
        return ACTION_QUARANTINED
    if existing is not None:
        store.remove_part(ctx.lake, RUNS.name, keys)  # un-commit before touching the data
    assert ev.signals is not None
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="write") as pool:
        signals = pool.submit(store.write_part, ctx.lake, "signals", keys, ev.signals, fsync)
        forces = (
            pool.submit(store.write_part, ctx.lake, "forces", keys, ev.forces, fsync) if ev.forces else None
        )
        if forces is None:
            store.remove_part(ctx.lake, "forces", keys)
        s = signals.result()
        row.update(signals_sha256=s.sha256, signals_bytes=s.bytes)
        if forces is not None:
            f = forces.result()
            row.update(forces_sha256=f.sha256, forces_bytes=f.bytes)
    store.write_part(ctx.lake, RUNS.name, keys, _runs_table(row), fsync=fsync)  # the commit
    if good_before:
        return ACTION_REPLACED
    return ACTION_INGESTED if ev.status == INGESTED else ACTION_UNLABELLED


def _runs_table(row: dict[str, Any]) -> pa.Table:
    clean = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}
    table = pa.Table.from_pylist([clean], schema=RUNS.schema)
    check_table(RUNS.name, table)
    return table


def outcome_for_failure(job: RunJob, exc: BaseException, seconds: float) -> RunOutcome:
    reason = reasons.run_reason(
        job.campaign_id,
        job.run_id,
        None,
        f"the ingest failed with an internal error ({type(exc).__name__}: {exc})",
        "the run stays out of the lake until an ingest of it succeeds; "
        "report this message with the campaign folder",
    )
    return RunOutcome(job.day, job.run_id, ACTION_FAILED, None, reason, seconds=seconds)


__all__ = [
    "INGEST_VERSION",
    "IngestContext",
    "RunOutcome",
    "campaign_sha256",
    "ingest_run",
    "outcome_for_failure",
]
