"""What a campaign folder holds, matched against its test plan, before any run is read.

Every run the ingest will decide on becomes a ``RunJob``: a planned run with its two files, or a
run already known to be wrong (a file missing, a file not in the plan, a run recorded on two days,
a plan row that cannot be read). Problems that belong to no run (a stray file, a plan row with an
unreadable run id) become ``CampaignNote``\\ s for the summary. Nothing here reads a recording.
"""

from __future__ import annotations

import contextlib
import csv
import datetime as dt
import io
import re
from dataclasses import dataclass
from pathlib import Path

from tirelake.errors import BadInputError
from tirelake.ingest.reasons import NOT_PLANNED, RECORDED_TWICE, MissingFiles, run_reason
from tirelake.rig.campaign import CampaignSpec, read_campaign_yaml
from tirelake.rig.test_plan import COLUMNS, DAY, RUN_ID, PlanRow, TestPlan, read_test_plan

CAMPAIGN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
RUN_SUFFIXES = (".tdms", ".dat")
# files a rig legitimately leaves beside the recordings
_IGNORED_SUFFIXES = (".tdms_index",)


@dataclass(frozen=True)
class RunJob:
    campaign_id: str
    day: dt.date
    run_id: str
    plan: PlanRow | None
    tdms: Path | None  # absolute; None if the file is not there
    dat: Path | None
    problem: str | None = None  # decided before reading: the run is quarantined with this reason

    @property
    def keys(self) -> dict[str, object]:
        return {"campaign": self.campaign_id, "day": self.day, "run": self.run_id}

    @property
    def label(self) -> str:
        return f"{self.day.isoformat()}/{self.run_id}"

    def size_hint(self) -> int:
        return sum(p.stat().st_size for p in (self.tdms, self.dat) if p is not None and p.exists())


@dataclass(frozen=True)
class CampaignNote:
    """Something of the campaign folder or the lake no run's outcome can carry.

    ``lost``: a planned run or stored data is not in the lake as it should be (a plan row that
    cannot become a run, a damaged part), which ``ingest --strict`` refuses; an ignored stray file
    is not.
    """

    where: str
    problem: str
    lost: bool = False


@dataclass(frozen=True)
class CampaignScan:
    folder: Path
    spec: CampaignSpec
    plan: TestPlan
    jobs: tuple[RunJob, ...]
    notes: tuple[CampaignNote, ...]


def open_campaign(folder: Path) -> tuple[CampaignSpec, TestPlan]:
    """campaign.yaml and test_plan.csv, or a BadInputError (exit 2) naming what is wrong."""
    folder = Path(folder)
    if not folder.exists():
        raise BadInputError(
            f"the campaign folder {folder} does not exist; give the folder that holds "
            "campaign.yaml, test_plan.csv and the day folders"
        )
    if not folder.is_dir():
        raise BadInputError(
            f"{folder} is a file, not a campaign folder; give the folder that holds campaign.yaml"
        )
    if not (folder / "campaign.yaml").is_file():
        raise BadInputError(
            f"{folder} has no campaign.yaml, so it is not a campaign folder; give the folder "
            "the rig exported (campaign.yaml, test_plan.csv and the day folders)"
        )
    spec = read_campaign_yaml(folder / "campaign.yaml")
    if not CAMPAIGN_ID.match(spec.campaign_id):
        raise BadInputError(
            f"{folder / 'campaign.yaml'}, key 'campaign_id': '{spec.campaign_id}' "
            "cannot name a lake partition; "
            "use letters, digits, '.', '_' and '-' only"
        )
    plan = read_test_plan(folder / "test_plan.csv", strict=False)
    return spec, plan


def _day_folders(folder: Path, notes: list[CampaignNote]) -> dict[dt.date, Path]:
    days: dict[dt.date, Path] = {}
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith(".") or entry.name in ("campaign.yaml", "test_plan.csv"):
            continue
        if entry.is_dir() and DAY.match(entry.name):
            try:
                days[dt.date.fromisoformat(entry.name)] = entry
                continue
            except ValueError:
                pass
        kind = "folder" if entry.is_dir() else "file"
        notes.append(
            CampaignNote(
                entry.name,
                f"{kind} ignored: a campaign folder holds campaign.yaml, "
                "test_plan.csv and day folders named YYYY-MM-DD",
            )
        )
    return days


def _run_files(
    days: dict[dt.date, Path], notes: list[CampaignNote]
) -> dict[str, dict[dt.date, dict[str, Path]]]:
    """run id -> day -> {'.tdms': path, '.dat': path} for every recording found."""
    found: dict[str, dict[dt.date, dict[str, Path]]] = {}
    for day, folder in days.items():
        for entry in sorted(folder.iterdir()):
            if entry.name.startswith("."):
                continue
            suffix = entry.suffix.lower()
            if entry.is_file() and suffix in _IGNORED_SUFFIXES:
                continue
            if entry.is_file() and entry.suffix in RUN_SUFFIXES and RUN_ID.match(entry.stem):
                found.setdefault(entry.stem, {}).setdefault(day, {})[entry.suffix] = entry
                continue
            notes.append(
                CampaignNote(
                    f"{day.isoformat()}/{entry.name}",
                    "ignored: not a run recording (<run_id>.tdms or <run_id>.dat)",
                )
            )
    return found


def _plan_line_days(path: Path) -> dict[int, tuple[str, str]]:
    """line number -> (run_id, day) as written, for plan rows the plan reader could not accept."""
    out: dict[int, tuple[str, str]] = {}
    text = path.read_text(encoding="utf-8-sig")
    for line_no, values in enumerate(csv.reader(io.StringIO(text)), start=1):
        if line_no == 1 or len(values) < len(COLUMNS):
            continue
        out[line_no] = (values[0].strip(), values[1].strip())
    return out


def scan_campaign(folder: Path) -> CampaignScan:
    folder = Path(folder)
    spec, plan = open_campaign(folder)
    cid = spec.campaign_id
    notes: list[CampaignNote] = []
    days = _day_folders(folder, notes)
    found = _run_files(days, notes)
    jobs: dict[tuple[dt.date, str], RunJob] = {}

    def add(day: dt.date, run: str, plan_row: PlanRow | None, problem: str | None) -> None:
        files = found.get(run, {}).get(day, {})
        key = (day, run)
        if key in jobs:
            before = jobs[key]
            if before.problem and problem and before.problem != problem:
                problem = f"{before.problem} Also: {problem}"
            problem = problem or before.problem
            plan_row = plan_row or before.plan
        jobs[key] = RunJob(cid, day, run, plan_row, files.get(".tdms"), files.get(".dat"), problem)

    planned = plan.by_run()
    for run, row in planned.items():
        copies = found.get(run, {})
        here = copies.get(row.day, {})
        elsewhere = sorted(d for d in copies if d != row.day)
        missing = [s for s in RUN_SUFFIXES if s not in here]
        absent = MissingFiles(row.day, run, missing, elsewhere)
        problem = run_reason(cid, run, None, absent.problem(), absent.advice()) if missing else None
        add(row.day, run, row, problem)
        for other in elsewhere:
            if missing:  # the plan's day lacks the run: this copy is in the wrong folder
                what = (
                    f"is in the wrong day folder: test_plan.csv (line {row.line}) puts run {run} on {row.day}"
                )
                advice = absent.advice()
            else:
                what = (
                    f"is a second recording of run {run}, which test_plan.csv (line {row.line}) puts on "
                    f"{row.day}, where it is recorded too"
                )
                advice = RECORDED_TWICE
            add(other, run, row, run_reason(cid, run, f"{other.isoformat()}/{run}.*", what, advice))

    # plan rows the reader refused: their run (if it has an id) is quarantined where its files are
    line_days = _plan_line_days(folder / "test_plan.csv")
    problem_runs: dict[str, list[str]] = {}
    for problem in plan.problems:
        text = f"test_plan.csv, line {problem.line}: {problem.problem}"
        if problem.run_id is None:
            notes.append(CampaignNote(f"test_plan.csv, line {problem.line}", problem.problem, lost=True))
            continue
        problem_runs.setdefault(problem.run_id, []).append(text)
    for run, texts in problem_runs.items():
        places = set(found.get(run, {}))
        for line_no, (rid, day_text) in line_days.items():
            if rid == run and any(f"line {line_no}:" in t for t in texts):
                with contextlib.suppress(ValueError):  # an unreadable day: the files' days only
                    places.add(dt.date.fromisoformat(day_text))
        reason = run_reason(
            cid,
            run,
            None,
            "; ".join(texts),
            "correct test_plan.csv so that the run has exactly one valid row and run the ingest again",
        )
        if not places:
            notes.append(CampaignNote(f"run {run}", reason, lost=True))
        for day in sorted(places):
            add(day, run, None, reason)

    # recordings no plan row mentions
    for run, copies in found.items():
        if run in planned or run in problem_runs:
            continue
        for day, files in copies.items():
            names = ", ".join(f"{day.isoformat()}/{run}{s}" for s in RUN_SUFFIXES if s in files)
            add(
                day,
                run,
                None,
                run_reason(cid, run, names, "is not in test_plan.csv (an extra recording)", NOT_PLANNED),
            )
    ordered = tuple(jobs[k] for k in sorted(jobs))
    return CampaignScan(folder, spec, plan, ordered, tuple(notes))
