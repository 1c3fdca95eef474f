"""The featurize step: the lake's committed runs in, their ``revolutions`` partitions out.

The science is in ``tirelake.features`` (pure: arrays in, a polars frame out). This module does the
I/O around it, once, for every front door: ``featurize_campaign`` is what ``tirelake featurize``
(and so the DVC stage ``featurize``) and the Prefect flow ``build-features`` call; the flow hands it
a run map that makes each run a task run.

Per run: read its committed ``signals`` (and ``forces``, if the ingest labelled it), its ``runs`` row
and the ``campaigns`` row (rates, counts per revolution, sensor range and radius come from there,
never from constants); compute; write its partition of ``revolutions`` atomically
(``lake.store.write_part``: a reader sees the old file or the new one, never half of one). A
run whose inputs and knobs are unchanged (the input key, stored in the file's metadata) is
skipped; partitions of runs no longer committed are removed.

The lake may be a folder or an ``s3://`` lake (``lake.location``): every read and write goes
through ``lake.scan`` / ``lake.store``, which take either. On object storage a part is one PUT to
its final key, so there are no temporary files to clean up.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import math
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow as pa

from tirelake.config import load_params, project_root
from tirelake.errors import BadInputError, TirelakeError, first_line
from tirelake.features import installation
from tirelake.features.extract import FeatureError
from tirelake.features.inputs import FORCE_CHANNELS, RunForces, RunInfo, RunSignals
from tirelake.features.installation import TABLE as CALIBRATION_TABLE
from tirelake.features.params import FEATURES_VERSION, FeatureParams
from tirelake.features.run import featurize_run
from tirelake.features.table import FLAG_COLUMNS, FLAG_MEANING, TABLE, register_revolutions, to_arrow
from tirelake.lake import store
from tirelake.lake.location import Lake, is_remote, lake_exists, resolve_lake, source, storage_options
from tirelake.lake.scan import read_campaign, scan_raw, scan_table
from tirelake.lake.schemas import INGESTED, PART_FILE, UNLABELLED
from tirelake.rig.test_plan import Setpoints
from tirelake.steps import RunMap, in_threads

INPUT_KEY = b"tirelake.featurize.input_key"

ACTION_FEATURIZED = "featurized"
ACTION_SKIPPED = "skipped"  # unchanged inputs and knobs: the stored partition is kept
ACTION_FAILED = "failed"  # the run cannot be featurized (the reason says why) or an internal error
ACTION_REMOVED = "removed"  # the run is no longer committed in the lake: its revolutions are gone


@dataclass(frozen=True)
class RunJob:
    """One committed run of the lake, with what its revolutions derive from."""

    campaign: str
    day: dt.date
    run: str
    status: str
    row: dict[str, Any]  # the runs table's row
    campaign_row: dict[str, Any]

    @property
    def keys(self) -> dict[str, object]:
        return {"campaign": self.campaign, "day": self.day, "run": self.run}

    def input_key(self, params: FeatureParams) -> str:
        """Everything the run's revolutions depend on: stored data hashes, plan row, campaign, knobs."""
        doc = {
            "version": FEATURES_VERSION,
            "params": params.fingerprint(),
            "status": self.status,
            "run": {
                k: self.row.get(k)
                for k in ("signals_sha256", "forces_sha256", "maneuver", "profile", "load_n")
            },
            "campaign": self.campaign_row.get("campaign_yaml_sha256"),
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


@dataclass
class RunResult:
    day: dt.date
    run: str
    action: str
    revolutions: int = 0
    usable: int = 0
    flag_counts: dict[str, int] = field(default_factory=dict)
    reasons: dict[str, int] = field(default_factory=dict)
    reason: str | None = None
    seconds: float = 0.0
    daq_samples: int = 0
    internal: bool = False  # failed on a bug or the machine, not on the data
    patch_doubt: str | None = None  # why the run's contact patch as a whole is not trusted

    def row(self) -> dict[str, Any]:
        return {
            "day": self.day.isoformat(),
            "run": self.run,
            "action": self.action,
            "revolutions": self.revolutions,
            "usable": self.usable,
            "flagged": self.revolutions - self.usable,
            "why": ", ".join(f"{k} {v}" for k, v in sorted(self.reasons.items())),
            "reason": self.reason or "",
            "patch_doubt": self.patch_doubt or "",
        }


@dataclass
class FeaturizeSummary:
    """What one featurize of one campaign did; the CLI prints it, the flow publishes it."""

    campaign: str
    lake: Lake
    results: list[RunResult]
    seconds: float = 0.0
    installations: pl.DataFrame | None = None  # the campaign's sensor_calibration rows, time order

    def installation_lines(self) -> list[str]:
        """What the sensor's installation did over the campaign, one line per change, drift or failure."""
        frame = self.installations
        if frame is None or frame.height == 0:
            return []
        corrected = int(frame["corrected"].sum())
        n = int(frame["installation"].max() or 0)
        lines = [
            f"sensor self-calibration: {corrected} of {frame.height} runs corrected; "
            f"{n} installation{'s' if n != 1 else ''} found"
        ]
        for row in frame.iter_rows(named=True):
            where = f"  {row['day']} {row['run']}"
            if row["installation_change"]:
                change = row["installation_change"]
                lines.append(f"{where}: installation {row['installation']} starts: {change}")
            if row["drift"]:
                lines.append(f"{where}: {row['drift']}")
            if row["problem"]:
                lines.append(f"{where}: calibration not applied: {row['problem']}")
        return lines

    def flag_counts(self) -> dict[str, int]:
        """Revolutions per flag, over the runs whose partition is in the lake now (skipped ones included)."""
        total: Counter[str] = Counter()
        for r in self.results:
            total.update(r.flag_counts)
        return {name: total.get(name, 0) for name in (*FLAG_COLUMNS, "usable")}

    def reasons(self) -> dict[str, int]:
        total: Counter[str] = Counter()
        for r in self.results:
            total.update(r.reasons)
        return dict(sorted(total.items()))

    @property
    def revolutions(self) -> int:
        return sum(r.revolutions for r in self.results)

    @property
    def usable(self) -> int:
        return sum(r.usable for r in self.results)

    def doubtful(self) -> list[RunResult]:
        """The runs whose patch as a whole cannot be trusted (their revolutions are not usable)."""
        return [r for r in self.results if r.patch_doubt]

    @property
    def exit_code(self) -> int:
        return 1 if any(r.internal for r in self.results) else 0

    def actions(self) -> dict[str, int]:
        found = Counter(r.action for r in self.results)
        return {
            a: found.get(a, 0) for a in (ACTION_FEATURIZED, ACTION_SKIPPED, ACTION_FAILED, ACTION_REMOVED)
        }

    def headline(self) -> str:
        acts = ", ".join(f"{v} {k}" for k, v in self.actions().items() if v)
        samples = sum(r.daq_samples for r in self.results)
        rate = samples / self.seconds / 1e6 if self.seconds > 0 else 0.0
        return (
            f"campaign {self.campaign}: {len(self.results)} runs ({acts or 'nothing to do'}), "
            f"{self.revolutions} revolutions, {self.usable} usable, {self.revolutions - self.usable} flagged "
            + (f"({_runs(len(self.doubtful()))} with a doubtful patch) " if self.doubtful() else "")
            + f"in {self.seconds:.1f} s ({rate:.1f} M samples/s featurized)"
        )

    def flag_rows(self) -> list[dict[str, Any]]:
        """One row per flag (and per cause of irregular / patch-not-found): the flow's table artifact."""
        counts = self.flag_counts()
        rows = [
            {"flag": name, "revolutions": counts[name], "meaning": FLAG_MEANING[name]}
            for name in FLAG_COLUMNS
        ]
        rows.append(
            {"flag": "usable", "revolutions": counts["usable"], "meaning": "no flag set: used for training"}
        )
        rows += [{"flag": f"  {k}", "revolutions": v, "meaning": "cause"} for k, v in self.reasons().items()]
        return rows

    def to_dict(self) -> dict[str, Any]:
        return {
            "campaign": self.campaign,
            "lake": str(self.lake),
            "actions": self.actions(),
            "revolutions": self.revolutions,
            "usable": self.usable,
            "flags": self.flag_counts(),
            "reasons": self.reasons(),
            "runs": [r.row() for r in self.results],
            "doubtful_runs": [
                {"day": r.day.isoformat(), "run": r.run, "why": r.patch_doubt} for r in self.doubtful()
            ],
            "seconds": self.seconds,
            "installations": self.installation_lines(),
        }


def _runs(n: int) -> str:
    return f"{n} run" if n == 1 else f"{n} runs"


# ------------------------------------------------------------------------------------- the lake


def lake_campaigns(lake: Lake) -> list[str]:
    """The campaigns the lake holds (the ``campaigns`` table)."""
    frame = scan_table(lake, "campaigns", columns=[]).collect()
    return sorted(frame["campaign"].to_list())


def plan_runs(lake: Lake, campaign: str) -> list[RunJob]:
    """The committed runs of a campaign (ingested or unlabelled), in day and run order."""
    try:
        campaign_row = read_campaign(lake, campaign)
    except LookupError as exc:
        raise BadInputError(f"{exc}: run `tirelake ingest` on its folder first, or pass --campaign") from None
    runs = scan_raw(lake, "runs", campaign).filter(pl.col("status").is_in([INGESTED, UNLABELLED])).collect()
    jobs = [
        RunJob(campaign, row["day"], row["run"], row["status"], row, campaign_row)
        for row in runs.sort("day", "run").to_dicts()
    ]
    return jobs


def _collect_part(lake: Lake, job: RunJob, table: str, columns: list[str]) -> pl.DataFrame:
    """One run's columns of a table; a part polars cannot read is named (not "ComputeError")."""
    try:
        return scan_table(
            lake, table, campaign=job.campaign, days=job.day, runs=job.run, columns=columns
        ).collect()
    except TirelakeError:
        raise
    except Exception as exc:  # polars raises ComputeError / OSError / … for a damaged file
        part = "/".join(store.part_parts(table, job.keys))
        first = first_line(exc)
        raise FeatureError(
            f"campaign {job.campaign}, run {job.run} ({job.day}): the lake's part {part} cannot be read "
            f"({first}); `tirelake verify` checks the lake, `tirelake ingest` rebuilds the run"
        ) from None


def load_run(lake: Lake, job: RunJob) -> tuple[RunSignals, RunForces | None, RunInfo]:
    """A committed run's arrays from the lake (nulls become NaN for the numeric core)."""
    c = job.campaign_row
    signals = _collect_part(
        lake, job, "signals", ["sample", "ax_g", "ay_g", "az_g", "encoder", "index", "quality"]
    )
    if signals.height == 0:
        raise FeatureError(
            f"campaign {job.campaign}, run {job.run} ({job.day}): the lake holds no signals for it"
        )
    signals = signals.sort("sample")
    run_signals = RunSignals(
        ax=signals["ax_g"].to_numpy(),
        ay=signals["ay_g"].to_numpy(),
        az=signals["az_g"].to_numpy(),
        encoder=signals["encoder"].to_numpy(),
        index=signals["index"].to_numpy(),
        sample_rate_hz=float(c["daq_rate_hz"]),
        counts_per_rev=int(c["encoder_counts_per_rev"]),
        range_g=float(c["sensor_range_g"]),
        quality=signals["quality"].to_numpy(),
        liner_radius_m=float(c["liner_radius_m"]),
    )
    forces = None
    if job.status == INGESTED:
        frame = _collect_part(lake, job, "forces", ["t_s", *FORCE_CHANNELS])
        if frame.height >= 2:
            frame = frame.sort("t_s")
            forces = RunForces(
                frame["t_s"].to_numpy(),
                {name: frame[name].cast(pl.Float64).to_numpy() for name in FORCE_CHANNELS},
            )
    row = job.row
    load = None
    with contextlib.suppress(ValueError, TypeError):
        load = Setpoints.parse(row["load_n"]) if row.get("load_n") else None
    info = RunInfo(
        job.campaign,
        job.day,
        job.run,
        row.get("maneuver"),
        row.get("profile"),
        load,
        float(c["unloaded_radius_m"]),
    )
    return run_signals, forces, info


def _stored_key(lake: Lake, job: RunJob) -> str | None:
    """The input key both of the run's parts (revolutions, sensor_calibration) were written with."""
    keys = set()
    for table in (TABLE, CALIBRATION_TABLE):
        metadata = store.read_part_metadata(lake, table, job.keys)
        value = metadata.get(INPUT_KEY) if metadata is not None else None
        keys.add(value.decode() if value else None)
    return keys.pop() if len(keys) == 1 else None


def _start_time_s(job: RunJob) -> float:
    """The run's first DAQ sample in seconds after midnight (orders a day's runs; NaN if unknown)."""
    text = job.row.get("daq_start_time")
    try:
        moment = dt.datetime.fromisoformat(str(text).replace("Z", "+00:00"))
    except ValueError:
        return math.nan
    return moment.hour * 3600.0 + moment.minute * 60.0 + moment.second + moment.microsecond * 1e-6


def _write_calibration(lake: Lake, job: RunJob, row: dict[str, Any], key: str) -> None:
    row = {**row, "start_time_s": _start_time_s(job)}
    table = pa.Table.from_pylist([row], schema=installation.SPEC.schema)
    table = table.replace_schema_metadata({INPUT_KEY: key.encode()})
    store.write_part(lake, CALIBRATION_TABLE, job.keys, table)


def update_installations(lake: Lake, campaign: str) -> pl.DataFrame:
    """Assign the campaign's runs to installations and rewrite the rows whose assignment changed.

    Campaign-wide, so it runs after every run is featurized; returns the campaign's rows in time order.
    """
    frame = scan_table(lake, CALIBRATION_TABLE, campaign=campaign).collect()
    if frame.height == 0:
        return frame
    assigned = installation.installations_frame(frame)
    columns = ("installation", "installation_change", "drift")
    before = {(r["day"], r["run"]): tuple(r[c] for c in columns) for r in frame.iter_rows(named=True)}
    for row in assigned.iter_rows(named=True):
        keys = {"campaign": campaign, "day": row["day"], "run": row["run"]}
        if before[(row["day"], row["run"])] == tuple(row[c] for c in columns):
            continue
        metadata = store.read_part_metadata(lake, CALIBRATION_TABLE, keys) or {}
        body = {k: v for k, v in row.items() if k not in ("campaign", "day", "run")}
        table = pa.Table.from_pylist([body], schema=installation.SPEC.schema)
        store.write_part(lake, CALIBRATION_TABLE, keys, table.replace_schema_metadata(metadata))
    return assigned


def _stored_counts(lake: Lake, job: RunJob) -> RunResult:
    """What a kept partition holds, for the summary (flags are re-counted from the file)."""
    columns = [*FLAG_COLUMNS, "usable", "irregular_reason", "patch_problem", "run_patch_problem"]
    frame = pl.read_parquet(
        source(lake, *store.part_parts(TABLE, job.keys)),
        columns=columns,
        storage_options=storage_options(lake),
    )
    doubts = frame["run_patch_problem"].drop_nulls()
    counts = {name: int(frame[name].sum()) for name in (*FLAG_COLUMNS, "usable")}
    reasons: Counter[str] = Counter()
    for column in ("irregular_reason", "patch_problem"):
        for text in frame[column].drop_nulls().to_list():
            reasons.update(part.strip() for part in text.split(","))
    return RunResult(
        job.day, job.run, ACTION_SKIPPED, frame.height, counts["usable"], counts, dict(reasons),
        patch_doubt=doubts[0] if doubts.len() else None,
    )  # fmt: skip


def featurize_lake_run(lake: Lake, job: RunJob, params: FeatureParams, force: bool = False) -> RunResult:
    """One run: read, compute, write its partition of ``revolutions`` atomically (or skip it if unchanged).

    A run that cannot be featurized ends as a 'failed' result with its reason, never as an
    exception: one bad run does not stop the others.
    """
    started = time.perf_counter()
    key = job.input_key(params)
    try:
        if not force and _stored_key(lake, job) == key:
            result = _stored_counts(lake, job)
            result.seconds = time.perf_counter() - started
            return result
        signals, forces, info = load_run(lake, job)
        features = featurize_run(signals, forces, info, params)
        table = to_arrow(features.frame)
        table = table.replace_schema_metadata({INPUT_KEY: key.encode()})
        store.write_part(lake, TABLE, job.keys, table)
        _write_calibration(lake, job, features.calibration, key)
    except TirelakeError as exc:
        return RunResult(
            job.day, job.run, ACTION_FAILED, reason=str(exc), seconds=time.perf_counter() - started
        )
    except Exception as exc:  # an internal error: reported per run, the others go on
        return RunResult(
            job.day, job.run, ACTION_FAILED,
            reason=f"campaign {job.campaign}, run {job.run}: internal error {type(exc).__name__}: {exc}",
            seconds=time.perf_counter() - started, internal=True,
        )  # fmt: skip
    return RunResult(
        job.day, job.run, ACTION_FEATURIZED, features.revolutions, features.usable, features.flag_counts,
        features.reasons, None, time.perf_counter() - started, signals.n_samples,
        patch_doubt=features.run_problem or None,
    )  # fmt: skip


def remove_stale(lake: Lake, campaign: str, jobs: list[RunJob]) -> list[RunResult]:
    """Remove revolutions partitions of runs that are no longer committed (quarantined or gone)."""
    wanted = {(j.day.isoformat(), j.run) for j in jobs}
    removed = []
    for keys in store.list_partitions(lake, TABLE, campaign):
        if (keys["day"], keys["run"]) not in wanted and store.remove_part(lake, TABLE, keys):
            removed.append(RunResult(dt.date.fromisoformat(keys["day"]), keys["run"], ACTION_REMOVED))
    for keys in store.list_partitions(lake, CALIBRATION_TABLE, campaign):
        if (keys["day"], keys["run"]) not in wanted:
            store.remove_part(lake, CALIBRATION_TABLE, keys)
    return removed


def remove_dead_temp_files(lake: Lake, campaign: str) -> int:
    """Delete temporary files a killed featurize left in this campaign's revolutions partitions.

    A temporary file names the process that writes it (``.part-0.parquet.<pid>-<random>.tmp``):
    only those of processes that are gone are removed, so a featurize running beside this one is safe.
    An object-store lake has none (a part is one PUT).
    """
    if is_remote(lake):
        return 0
    root = Path(lake) / TABLE / f"campaign={campaign}"
    removed = 0
    if not root.is_dir():
        return 0
    for temp in root.rglob(f".{PART_FILE}.*{store.TEMP_SUFFIX}"):
        pid_text = temp.name.removeprefix(f".{PART_FILE}.").split("-", 1)[0]
        with contextlib.suppress(ValueError, ProcessLookupError, PermissionError, FileNotFoundError):
            os.kill(int(pid_text), 0)
            continue  # its writer is alive
        with contextlib.suppress(FileNotFoundError):
            temp.unlink()
            removed += 1
    return removed


def resolve_defaults(
    lake: str | Path | None, params: dict[str, Any] | None = None, *, flows: bool = False
) -> tuple[Lake, FeatureParams]:
    """Lake (a folder or s3://…) and knobs from the arguments, else params.yaml: ``featurize.lake``
    (the CLI's and DVC's), or with ``flows`` the Prefect flows' ``flows.lake``."""
    root = project_root()
    loaded = params if params is not None else load_params(root)
    section = dict(loaded.get("featurize", {}) or {})
    default = loaded["flows"]["lake"] if flows else section.get("lake") or loaded["ingest"]["lake"]
    lake_dir = resolve_lake(lake or default, root)
    section.pop("lake", None)
    feature_params = FeatureParams.from_mapping(section)
    if not lake_exists(lake_dir):
        raise BadInputError(
            f"the lake {lake_dir} does not exist: run `tirelake ingest` first, or pass --lake"
        )
    return lake_dir, feature_params


@dataclass(frozen=True)
class FeaturizeContext:
    """What every run of one featurize needs (it pickles: a run may be computed in another process)."""

    lake: Lake
    params: FeatureParams
    force: bool = False


def featurize_job(job: RunJob, ctx: FeaturizeContext) -> RunResult:
    """One run of a ``RunMap``: ``featurize_lake_run`` with the featurize's shared context."""
    return featurize_lake_run(ctx.lake, job, ctx.params, ctx.force)


def featurize_campaign(
    lake: Lake,
    campaign: str,
    params: FeatureParams,
    *,
    workers: int | None = None,
    force: bool = False,
    on_start: Callable[[list[RunJob]], None] | None = None,
    on_result: Callable[[RunResult, int, int], None] | None = None,
    run_map: RunMap | None = None,
) -> FeaturizeSummary:
    """Every committed run of one campaign into the ``revolutions`` table.

    Runs go through ``run_map`` (default: ``workers`` threads, params' ``workers``, 0 = one per
    core); ``on_start(jobs)`` is called once the runs are planned, ``on_result(result, done,
    total)`` as each run finishes.
    """
    started = time.perf_counter()
    register_revolutions(params.n_points)
    installation.register()
    store.check_writable(lake)
    jobs = plan_runs(lake, campaign)
    remove_dead_temp_files(lake, campaign)
    if on_start is not None:
        on_start(jobs)
    runs = run_map or in_threads(featurize_job, params.workers if workers is None else workers, "featurize")
    results: list[RunResult] = []
    for result in runs(jobs, FeaturizeContext(lake, params, force)):
        results.append(result)
        if on_result is not None:
            on_result(result, len(results), len(jobs))
    results += remove_stale(lake, campaign, jobs)
    results.sort(key=lambda r: (r.day, r.run))
    installations = update_installations(lake, campaign)
    return FeaturizeSummary(campaign, lake, results, time.perf_counter() - started, installations)


__all__ = [
    "ACTION_FAILED",
    "FeaturizeContext",
    "FeaturizeSummary",
    "RunJob",
    "RunResult",
    "featurize_campaign",
    "featurize_job",
    "featurize_lake_run",
    "lake_campaigns",
    "load_run",
    "plan_runs",
    "remove_stale",
    "resolve_defaults",
]
