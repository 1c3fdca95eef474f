"""``tirelake verify``: check every part of the lake, like ``git fsck`` checks a repository.

Two checks, each naming the file and its run in one sentence:

* **every part reads**: each ``part-0.parquet`` of every table is read in full (footer, every
  page decompressed and decoded), which finds a truncated file and most damaged bytes;
* **every committed part is the one its commit record names**: a run's ``runs`` row records the
  content hash of its ``signals`` and ``forces`` parts; a part whose bytes hash otherwise was
  changed after the ingest wrote it (flipped bits, a copy gone wrong) even where it still reads.

Nothing is changed: the ingest rebuilds a damaged run from its raw files (docs/ingest.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from tirelake.errors import first_line
from tirelake.lake import objectstore, store
from tirelake.lake.location import Lake, S3Lake, as_lake
from tirelake.lake.schemas import PART_FILE, RUNS

HASHED = ("signals", "forces")  # the parts a runs row records the content hash of


@dataclass(frozen=True)
class Damage:
    """One damaged part: where it is, which run, and what is wrong."""

    path: str
    run: str | None
    problem: str

    def sentence(self) -> str:
        of_run = f" (run {self.run})" if self.run else ""
        return f"{self.path}{of_run}: {self.problem}"


@dataclass(frozen=True)
class Verification:
    parts: int  # parts read
    hashed: int  # parts checked against their recorded hash
    damage: tuple[Damage, ...]

    @property
    def clean(self) -> bool:
        return not self.damage


def _parts(lake: Lake) -> list[tuple[str, ...]]:
    """Every part's path segments relative to the lake (table, key=value…, part-0.parquet)."""
    if isinstance(lake, S3Lake):
        keys = (k for k, _ in lake.list_objects())
        segments = [tuple(k.split("/")) for k in keys]
    else:
        root = Path(lake)
        segments = [p.relative_to(root).parts for p in root.rglob(PART_FILE)] if root.is_dir() else []
    return sorted(s for s in segments if s[-1] == PART_FILE and not s[0].startswith((".", "_")))


def _read(lake: Lake, segments: tuple[str, ...]) -> pa.Table:
    if isinstance(lake, S3Lake):
        body = objectstore.get_object(lake, segments)
        return pq.read_table(pa.BufferReader(body or b""))
    return pq.read_table(Path(lake).joinpath(*segments))


def _keys(segments: tuple[str, ...]) -> dict[str, str]:
    return dict(s.split("=", 1) for s in segments[1:-1] if "=" in s)


def verify_lake(lake: str | Lake) -> Verification:
    """Read every part and check every committed part's hash; nothing is written."""
    lake = as_lake(lake)
    damage: list[Damage] = []
    parts = _parts(lake)
    commits: dict[tuple[str, str, str], dict] = {}
    unreadable: set[tuple[str, ...]] = set()
    for segments in parts:
        keys = _keys(segments)
        try:
            table = _read(lake, segments)
        except Exception as exc:  # pyarrow raises several types for a damaged file
            first = first_line(exc)
            damage.append(Damage("/".join(segments), keys.get("run"), f"cannot be read ({first})"))
            unreadable.add(segments)
            continue
        if segments[0] == RUNS.name and table.num_rows:
            row = table.to_pylist()[0]
            commits[(keys.get("campaign", ""), keys.get("day", ""), keys.get("run", ""))] = row
    hashed = 0
    for (campaign, day, run), row in sorted(commits.items()):
        for name in HASHED:
            recorded = row.get(f"{name}_sha256")
            if not recorded:
                continue
            keys = {"campaign": campaign, "day": day, "run": run}
            segments = store.part_parts(name, keys)
            if segments in unreadable:
                continue  # already named
            found = store.part_sha256(lake, name, keys)
            hashed += 1
            if found is None:
                problem = "is missing: its runs row commits it"
            elif found != recorded:
                problem = "does not match the content hash its runs row records: changed after the ingest"
            else:
                continue
            damage.append(Damage("/".join(segments), run, problem))
    return Verification(len(parts), hashed, tuple(damage))
