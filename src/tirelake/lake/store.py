"""Writing the lake: one Parquet file per partition, written atomically, with deterministic bytes.

Why this shape:

* **Atomic per partition.** A part is written to a hidden temporary file in its own partition
  folder (``.part-0.parquet.<pid>-<random>.tmp``) and moved over ``part-0.parquet`` with
  ``os.replace``, which is atomic on one file system. A reader globbing ``*.parquet`` never sees a
  half-written file, and a process killed mid-write leaves only a temporary file, which the next
  ingest of that campaign removes.
* **Unique temporary names, no shared file.** Two ingests of different campaigns write disjoint
  folders; an ingest of one campaign holds a per-campaign lock (``<lake>/.locks/``), released by
  the kernel even if the process is killed.
* **Same input, same bytes.** Nothing time- or host-dependent goes into the files, so re-running an
  ingest reproduces the lake byte for byte and content hashes can decide what changed.

A lake is a ``Path`` (everything above) or an ``S3Lake`` (``lake.location``): each public function
here takes either and sends an ``S3Lake`` to ``lake.objectstore`` (one atomic PUT per part, no
temporary objects) and its lock to ``lake.lease`` (a lease object taken with a conditional PUT).
The local code paths are the ones that were here before object storage: same calls, same bytes.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import mmap
import os
import secrets
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from tirelake.errors import BadInputError, TirelakeError
from tirelake.lake import objectstore
from tirelake.lake.lease import LakeBusyError, campaign_lease  # LakeBusyError: still caught from here
from tirelake.lake.location import Lake, S3Lake
from tirelake.lake.schemas import PART_FILE, check_table, table_spec

TEMP_SUFFIX = ".tmp"
INGEST_TABLES = ("campaigns", "runs", "signals", "forces")
LOCK_DIR = ".locks"


class LakeNotWritableError(BadInputError):
    """The lake folder cannot be written (read-only, not a folder, no permission)."""


@dataclass(frozen=True)
class PartInfo:
    path: Path | str  # a file, or an s3:// URL
    sha256: str
    bytes: int


def key_value(value: object) -> str:
    """The folder spelling of a partition key (dates as YYYY-MM-DD)."""
    return value.isoformat() if hasattr(value, "isoformat") else str(value)


def partition_parts(table: str, keys: Mapping[str, object]) -> tuple[str, ...]:
    """A partition's path inside the lake as segments: ``(table, "campaign=…", "day=…", "run=…")``."""
    spec = table_spec(table)
    if set(keys) != set(spec.keys):
        raise TirelakeError(f"table '{table}' is partitioned by {spec.keys}, got keys {tuple(keys)}")
    return (table, *(f"{name}={key_value(keys[name])}" for name in spec.keys))


def part_parts(table: str, keys: Mapping[str, object]) -> tuple[str, ...]:
    return (*partition_parts(table, keys), PART_FILE)


def partition_dir(lake: Path, table: str, keys: Mapping[str, object]) -> Path:
    return Path(lake).joinpath(*partition_parts(table, keys))


def part_path(lake: Path, table: str, keys: Mapping[str, object]) -> Path:
    return partition_dir(lake, table, keys) / PART_FILE


def sha256_file(path: Path) -> str:
    """Content hash of a file, hashed straight from the page cache through ``mmap``.

    Measured 30 % cheaper than reading it into a buffer (one memory copy fewer), and hashlib
    releases the GIL while it hashes, so the hashes of parallel runs overlap.
    """
    with open(path, "rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        if size == 0:
            return hashlib.sha256(b"").hexdigest()
        with mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as view:
            return hashlib.sha256(view).hexdigest()


def campaign_hash(lake: Lake, table: str, campaign: str) -> str:
    """Content hash of one campaign's files of ``table``: each file's name, then its bytes, in path order.

    The same files give the same digest in a folder and in an ``s3://`` lake, so a training session
    (keyed by it) is the same session wherever the lake lives.
    """
    files: Iterator[tuple[str, bytes | None]]
    if isinstance(lake, S3Lake):
        keys = [k for k in lake.list_keys(table, f"campaign={campaign}") if k.endswith(".parquet")]
        keys.sort(key=lambda k: tuple(k.split("/")))  # the order ``sorted`` gives the same paths
        files = ((k.rsplit("/", 1)[-1], objectstore.get_object(lake, tuple(k.split("/")))) for k in keys)
    else:
        paths = sorted((lake / table / f"campaign={campaign}").rglob("*.parquet"))
        files = ((path.name, path.read_bytes()) for path in paths)
    digest = hashlib.sha256()
    for name, body in files:
        if body is not None:  # an object deleted between the listing and the read
            digest.update(name.encode())
            digest.update(body)
    return digest.hexdigest()


def _write_options(table: str) -> dict[str, object]:
    spec = table_spec(table)
    return {
        "compression": spec.compression,
        "compression_level": spec.compression_level,
        "row_group_size": spec.row_group_size,
        "write_statistics": list(spec.statistics) if isinstance(spec.statistics, tuple) else spec.statistics,
        "use_dictionary": list(spec.dictionary) if spec.dictionary else False,
        "column_encoding": dict(spec.encodings) if spec.encodings else None,
    }


def write_part(
    lake: Lake, table: str, keys: Mapping[str, object], data: pa.Table, fsync: bool = False
) -> PartInfo:
    """Check ``data`` against the table's schema and put it in its partition atomically.

    Returns the final file's content hash and size, which the runs row records. On object
    storage the part is one PUT (atomic, and durable once acknowledged: ``fsync`` has no meaning).
    """
    check_table(table, data)
    if isinstance(lake, S3Lake):
        parts = part_parts(table, keys)
        digest, size = objectstore.put_part(lake, parts, data, _write_options(table))
        return PartInfo(lake.url_of(*parts), digest, size)
    folder = partition_dir(lake, table, keys)
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / PART_FILE
    temp = folder / f".{PART_FILE}.{os.getpid()}-{secrets.token_hex(6)}{TEMP_SUFFIX}"
    try:
        pq.write_table(data, temp, **_write_options(table))  # type: ignore[arg-type]
        digest = sha256_file(temp)
        size = temp.stat().st_size
        if fsync:
            with open(temp, "rb") as handle:
                os.fsync(handle.fileno())
        os.replace(temp, final)
        if fsync:
            _fsync_dir(folder)
    except BaseException:
        with contextlib.suppress(OSError):
            temp.unlink()
        raise
    return PartInfo(final, digest, size)


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_part(lake: Lake, table: str, keys: Mapping[str, object]) -> bool:
    """Delete a partition's file (and its folder if that leaves it empty); True if there was one."""
    if isinstance(lake, S3Lake):
        return objectstore.delete_object(lake, part_parts(table, keys))
    path = part_path(lake, table, keys)
    try:
        path.unlink()
    except FileNotFoundError:
        return False
    _prune_empty(path.parent, Path(lake) / table)
    return True


def _prune_empty(folder: Path, stop: Path) -> None:
    while folder != stop and stop in folder.parents:
        try:
            folder.rmdir()
        except OSError:
            return
        folder = folder.parent


def read_part(lake: Lake, table: str, keys: Mapping[str, object]) -> pa.Table | None:
    """One partition's file, or None if the partition holds none."""
    if isinstance(lake, S3Lake):
        return objectstore.read_table(lake, part_parts(table, keys))
    path = part_path(lake, table, keys)
    try:
        return pq.read_table(path)
    except FileNotFoundError:
        return None


def part_size(lake: Lake, table: str, keys: Mapping[str, object]) -> int | None:
    """The size in bytes of a partition's file, or None if it has none."""
    if isinstance(lake, S3Lake):
        return objectstore.object_size(lake, part_parts(table, keys))
    try:
        return part_path(lake, table, keys).stat().st_size
    except FileNotFoundError:
        return None


def part_sha256(lake: Lake, table: str, keys: Mapping[str, object]) -> str | None:
    """The content hash of a partition's file (what ``write_part`` returned), or None if it has none."""
    if isinstance(lake, S3Lake):
        body = objectstore.get_object(lake, part_parts(table, keys))
        return None if body is None else hashlib.sha256(body).hexdigest()
    path = part_path(lake, table, keys)
    return sha256_file(path) if path.is_file() else None


def read_part_metadata(lake: Lake, table: str, keys: Mapping[str, object]) -> dict[bytes, bytes] | None:
    """A partition file's key-value metadata (from its footer only), or None if it has no readable file."""
    if isinstance(lake, S3Lake):
        schema = objectstore.read_schema(lake, part_parts(table, keys))
        return None if schema is None else dict(schema.metadata or {})
    try:
        return dict(pq.read_schema(part_path(lake, table, keys)).metadata or {})
    except (FileNotFoundError, OSError):
        return None


def check_writable(lake: Lake) -> None:
    """Fail early, with a sentence an engineer can act on, when the lake cannot be written."""
    if isinstance(lake, S3Lake):
        objectstore.check_writable(lake)
        return
    lake = Path(lake)
    try:
        lake.mkdir(parents=True, exist_ok=True)
        probe = lake / f".write-probe.{os.getpid()}-{secrets.token_hex(4)}{TEMP_SUFFIX}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        why = {
            errno.EROFS: "is on a read-only file system",
            errno.EACCES: "is not writable by this user",
            errno.EPERM: "is not writable by this user",
            errno.ENOTDIR: "is not a folder (a file is in the way)",
            errno.EEXIST: "is not a folder (a file is in the way)",
            errno.ENOSPC: "is on a full disk",
        }.get(exc.errno or 0, f"cannot be written ({exc.strerror or exc})")
        raise LakeNotWritableError(
            f"the lake {lake} {why}; pass a writable folder with --lake or fix its permissions"
        ) from exc


@contextlib.contextmanager
def campaign_lock(lake: Lake, campaign: str) -> Iterator[None]:
    """Hold the lake's lock for one campaign; a second ingest of it fails instead of interleaving.

    ``flock`` is released by the kernel when the process dies, so a killed ingest never leaves a
    stale lock behind. Other campaigns use other lock files: they ingest concurrently. On object
    storage the lock is a lease object (``lake.lease``).
    """
    if isinstance(lake, S3Lake):
        with campaign_lease(lake, campaign):
            yield
        return
    folder = Path(lake) / LOCK_DIR
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"campaign={campaign}.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise LakeBusyError(
                f"another ingest of campaign {campaign} into the lake {lake} is running; "
                "wait for it to finish and run this one again"
            ) from None
        yield
    finally:
        os.close(fd)


def list_partitions(lake: Lake, table: str, campaign: str) -> list[dict[str, str]]:
    """The key values of every partition folder of one campaign in a table (files or not)."""
    spec = table_spec(table)
    if isinstance(lake, S3Lake):
        return objectstore.list_partitions(lake, table, campaign, spec.keys[1:])
    root = Path(lake) / table / f"campaign={campaign}"
    if not root.is_dir():
        return []
    found: list[dict[str, str]] = []
    depth = len(spec.keys) - 1

    def walk(folder: Path, level: int, keys: dict[str, str]) -> None:
        if level == depth:
            found.append(keys)
            return
        name = spec.keys[level + 1]
        for child in sorted(folder.iterdir()):
            if child.is_dir() and child.name.startswith(f"{name}="):
                walk(child, level + 1, {**keys, name: child.name.split("=", 1)[1]})

    walk(root, 0, {"campaign": campaign})
    return found


def remove_temp_files(lake: Lake, campaign: str) -> int:
    """Delete temporary files a killed ingest left in this campaign's partitions.

    Only the ingest's own tables: another step (featurize) may be writing its table right now.
    Object storage has none: a part is one PUT to its final key.
    """
    if isinstance(lake, S3Lake):
        return 0
    removed = 0
    for table in INGEST_TABLES:
        root = Path(lake) / table / f"campaign={campaign}"
        if not root.is_dir():
            continue
        for temp in root.rglob(f".*{TEMP_SUFFIX}"):
            with contextlib.suppress(FileNotFoundError):
                temp.unlink()
                removed += 1
    return removed
