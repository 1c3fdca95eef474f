"""The ingest step: a campaign folder into the lake, run by run, on all cores.

``ingest_campaign`` is what the CLI (and so the DVC stage ``ingest``), the Prefect flow
``ingest-campaign`` and the pipeline's ingest call; the flow hands it a ``RunMap`` that runs
``ingest_job`` per run as a mapped task. The validation, clock alignment and writing of one run
are ``tirelake.ingest`` (the core); this module is the session around them.

A session holds the lake's lock for its campaign for its whole life, cleans up what an
interrupted ingest of that campaign left (temporary files, partitions no commit record covers),
writes the ``campaigns`` row, and then lets the runs go, in any order and in parallel: each run
writes only its own partitions.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from tirelake.errors import first_line
from tirelake.ingest.discover import CampaignNote, CampaignScan, RunJob, scan_campaign
from tirelake.ingest.params import IngestParams
from tirelake.ingest.run import (
    ACTION_FAILED,
    ACTION_INGESTED,
    ACTION_KEPT,
    ACTION_QUARANTINED,
    ACTION_REPLACED,
    ACTION_SKIPPED,
    ACTION_UNLABELLED,
    IngestContext,
    RunOutcome,
    campaign_sha256,
    ingest_run,
    outcome_for_failure,
)
from tirelake.lake import store
from tirelake.lake.location import Lake, as_lake
from tirelake.lake.schemas import CAMPAIGNS, INGESTED, UNLABELLED, conform
from tirelake.rig.campaign import CampaignSpec
from tirelake.steps import RunMap, in_threads

ACTIONS = (
    ACTION_INGESTED,
    ACTION_REPLACED,
    ACTION_UNLABELLED,
    ACTION_QUARANTINED,
    ACTION_KEPT,
    ACTION_SKIPPED,
    ACTION_FAILED,
)


@dataclass
class IngestSummary:
    """What one ingest did, run by run; the CLI prints it, the flow publishes it as an artifact."""

    campaign_id: str
    campaign_dir: Path
    lake: Lake
    outcomes: list[RunOutcome]
    notes: list[CampaignNote] = field(default_factory=list)
    repaired: int = 0
    seconds: float = 0.0

    def counts(self) -> dict[str, int]:
        found = Counter(o.action for o in self.outcomes)
        return {action: found.get(action, 0) for action in ACTIONS}

    @property
    def channel_samples(self) -> int:
        return sum(o.channel_samples for o in self.outcomes)

    @property
    def exit_code(self) -> int:
        return 1 if any(o.action == ACTION_FAILED for o in self.outcomes) else 0

    def problems(self) -> list[RunOutcome]:
        """Runs that are not cleanly in the lake, this time or from before (skipped but quarantined)."""
        return [o for o in self.outcomes if o.reason]

    def headline(self) -> str:
        c = self.counts()
        parts = [f"{c[a]} {a}" for a in ACTIONS if c[a]]
        rate = self.channel_samples / self.seconds / 1e6 if self.seconds > 0 else 0.0
        return (
            f"campaign {self.campaign_id}: {len(self.outcomes)} runs — {', '.join(parts) or 'nothing to do'} "
            f"in {self.seconds:.1f} s ({rate:.1f} M channel-samples/s)"
        )

    def rows(self) -> list[dict[str, Any]]:
        """One row per run (plus one per campaign note), for a table artifact or a printed table."""
        rows = [
            {
                "day": o.day.isoformat(),
                "run": o.run,
                "action": o.action,
                "status": o.status or "",
                "flags": ", ".join(o.flags),
                "reason": o.reason or "",
            }
            for o in self.outcomes
        ]
        rows += [
            {
                "day": "",
                "run": "",
                "action": "note",
                "status": "",
                "flags": "",
                "reason": f"{n.where}: {n.problem}",
            }
            for n in self.notes
        ]
        return rows

    def to_dict(self) -> dict[str, Any]:
        return {
            "campaign": self.campaign_id,
            "campaign_dir": str(self.campaign_dir),
            "lake": str(self.lake),
            "counts": self.counts(),
            "runs": self.rows(),
            "repaired": self.repaired,
            "seconds": self.seconds,
            "channel_samples": self.channel_samples,
        }


class IngestSession:
    """One ingest of one campaign into one lake: holds the campaign's lock until ``finish``."""

    def __init__(
        self,
        scan: CampaignScan,
        ctx: IngestContext,
        stack: contextlib.ExitStack,
        repaired: int,
        damage: list[CampaignNote] | None = None,
    ):
        self.scan = scan
        self.damage = damage or []
        self.ctx = ctx
        self._stack = stack
        self.repaired = repaired
        self._started = time.perf_counter()

    @property
    def jobs(self) -> list[RunJob]:
        """The runs, biggest first: with several workers the long ones start early."""
        return sorted(self.scan.jobs, key=lambda j: (-j.size_hint(), j.day, j.run_id))

    def finish(self, outcomes: list[RunOutcome]) -> IngestSummary:
        self._stack.close()
        ordered = sorted(outcomes, key=lambda o: (o.day, o.run))
        return IngestSummary(
            self.ctx.spec.campaign_id,
            self.ctx.campaign_dir,
            self.ctx.lake,
            ordered,
            [*self.scan.notes, *self.damage],
            self.repaired,
            time.perf_counter() - self._started,
        )

    def close(self) -> None:
        self._stack.close()


def open_session(
    campaign_dir: str | Path, lake: str | Lake, params: IngestParams | None = None
) -> IngestSession:
    """Check the campaign folder and the lake (a folder or an ``s3://`` lake), take the lock, repair,
    write the campaigns row."""
    campaign_dir = Path(campaign_dir).resolve()
    lake = as_lake(lake)
    lake = lake.resolve() if isinstance(lake, Path) else lake
    scan = scan_campaign(campaign_dir)  # BadInputError for a missing folder or campaign.yaml
    store.check_writable(lake)
    stack = contextlib.ExitStack()
    try:
        stack.enter_context(store.campaign_lock(lake, scan.spec.campaign_id))
        repaired, damage = repair(lake, scan.spec.campaign_id)
        sha = campaign_sha256(scan.spec)
        write_campaign_row(lake, scan.spec, sha)
        ctx = IngestContext(lake, campaign_dir, scan.spec, params or IngestParams(), sha)
    except BaseException:
        stack.close()
        raise
    return IngestSession(scan, ctx, stack, repaired, damage)


def ingest_job(job: RunJob, ctx: IngestContext) -> RunOutcome:
    """One run into the lake, in whichever thread or process a ``RunMap`` picks (the session and
    its lock stay with the caller; ``ctx`` pickles). An internal error becomes a 'failed' outcome:
    one bad run never stops the others."""
    started = time.perf_counter()
    try:
        return ingest_run(job, ctx)
    except Exception as exc:
        return outcome_for_failure(job, exc, time.perf_counter() - started)


def ingest_campaign(
    campaign_dir: str | Path,
    lake: str | Lake,
    params: IngestParams | None = None,
    *,
    workers: int | None = None,
    on_start: Callable[[IngestSession], None] | None = None,
    on_outcome: Callable[[RunOutcome, int, int], None] | None = None,
    run_map: RunMap | None = None,
) -> IngestSummary:
    """Ingest a campaign folder into the lake; one bad run never stops the others.

    Runs go through ``run_map`` (default: ``workers`` threads, params' ``workers``, 0 = one per
    core: reading, hashing and Parquet encoding release the GIL). ``on_start(session)`` is called
    once the lock is held and the runs are known; ``on_outcome(outcome, done, total)`` as each run
    finishes (progress bars, a flow's progress artifact).
    """
    params = params or IngestParams()
    session = open_session(campaign_dir, lake, params)
    outcomes: list[RunOutcome] = []
    try:
        jobs = session.jobs
        if on_start is not None:
            on_start(session)
        runs = run_map or in_threads(ingest_job, params.workers if workers is None else workers, "ingest")
        for outcome in runs(jobs, session.ctx):
            outcomes.append(outcome)
            if on_outcome is not None:
                on_outcome(outcome, len(outcomes), len(jobs))
    finally:
        summary = session.finish(outcomes)
    return summary


def repair(lake: Lake, campaign: str) -> tuple[int, list[CampaignNote]]:
    """Remove what an interrupted ingest of this campaign left: temp files, uncommitted partitions.

    A run's signals and forces are uncommitted when its runs part is missing or says so. A runs
    part that cannot be read says nothing: that run's data is kept (it may be all the lab has of
    it, its raw files gone), and a note names the damaged file; if the run is still in the
    campaign folder, this ingest rebuilds it. Returns the parts removed and the notes.
    """
    removed = store.remove_temp_files(lake, campaign)
    status: dict[tuple[str, str], str | None] = {}
    unreadable: set[tuple[str, str]] = set()
    notes: list[CampaignNote] = []
    for keys in store.list_partitions(lake, "runs", campaign):
        key = (keys["day"], keys["run"])
        try:
            part = store.read_part(lake, "runs", keys)
        except Exception as exc:  # truncated, not Parquet: pyarrow raises several types
            problem = first_line(exc)
            where = "/".join(store.part_parts("runs", keys))
            notes.append(
                CampaignNote(where, f"cannot be read ({problem}); run {key[1]}'s data is kept", lost=True)
            )
            unreadable.add(key)
            continue
        if part is not None and part.num_rows:
            status[key] = part.column("status")[0].as_py()
    for table, visible in (("signals", (INGESTED, UNLABELLED)), ("forces", (INGESTED,))):
        for keys in store.list_partitions(lake, table, campaign):
            key = (keys["day"], keys["run"])
            if key in unreadable:
                continue
            if status.get(key) not in visible and store.remove_part(lake, table, keys):
                removed += 1
    return removed, notes


def campaign_table(spec: CampaignSpec, sha: str) -> pa.Table:
    raw = spec.raw
    rig, sensor = raw.get("rig", {}), raw.get("sensor", {})

    def one(value: Any, kind: pa.DataType) -> pa.Array:
        return pa.array([value], type=kind)

    values: dict[str, Any] = {
        "format": raw.get("format", ""),
        "tire_size": spec.tire.size,
        "unloaded_radius_m": spec.tire.unloaded_radius_m,
        "liner_radius_m": spec.tire.liner_radius_m,
        "nominal_pressure_kpa": spec.tire.nominal_pressure_kpa,
        "machine": str(rig.get("machine", "")),
        "surface": str(rig.get("surface", "")),
        "friction_coefficient": spec.friction_coefficient,
        "force_sign_convention": spec.force_sign_convention,
        "sensor_kind": str(sensor.get("kind", "")),
        "sensor_range_g": spec.sensor_range_g,
        "sensor_axes_json": json.dumps(spec.sensor_axes, sort_keys=True),
        "daq_rate_hz": spec.daq_rate_hz,
        "encoder_counts_per_rev": spec.encoder_counts_per_rev,
        "flattrac_rate_hz": spec.flattrac_rate_hz,
        "campaign_yaml_sha256": sha,
        "document_json": json.dumps(raw, sort_keys=True, default=str),
    }
    return conform(CAMPAIGNS.name, {f.name: one(values[f.name], f.type) for f in CAMPAIGNS.schema})


def write_campaign_row(lake: Lake, spec: CampaignSpec, sha: str) -> bool:
    """Write the campaigns row if it changed (so an unchanged campaign leaves its file untouched)."""
    keys = {"campaign": spec.campaign_id}
    table = campaign_table(spec, sha)
    try:
        existing = store.read_part(lake, CAMPAIGNS.name, keys)
    except Exception:
        existing = None
    if existing is not None and existing.equals(table):
        return False
    store.write_part(lake, CAMPAIGNS.name, keys, table)
    return True
