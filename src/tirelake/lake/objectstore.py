"""The lake's partition files on S3-compatible object storage: ``lake.store``'s object-store branch.

Why this shape:

* **One PUT per part, straight to its final key.** An object store has no rename, but a PUT is
  atomic: a reader sees the whole new object, the old one, or none, never half of one (a multipart
  upload, too, only appears once completed). So a part is encoded in memory (the same writer and
  options as a local file: the same bytes, the same SHA-256), then put under
  ``.../part-0.parquet``. A temporary key plus a server-side copy would add a request and a
  window in which a temporary object must be cleaned up, and buy nothing: the copy is no more
  atomic than the PUT. Consequences: no temporary objects exist to repair (``remove_temp_files``
  has nothing to do), and a process killed mid-upload leaves nothing visible (an unfinished
  multipart upload is invisible; a bucket lifecycle rule aborting them after a day reclaims the
  space). One PUT holds up to 5 GiB: a run's partition is a few MB.
* **The commit-record protocol is unchanged.** The ``runs`` row is still written last and removed
  first, so a killed ingest leaves uncommitted objects that readers ignore and the next ingest
  removes, exactly as on a local disk.
* **Deletes through botocore**, not pyarrow: pyarrow's ``delete_file`` leaves an empty "folder"
  marker object behind to keep the parent "directory" alive; the lake has no folders to keep.

Every error of the store becomes a ``LakeStorageError`` naming the lake's URL and the problem.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from tirelake.lake.location import S3Lake, error_code, storage_error

_MISSING = ("NoSuchKey", "404", "NotFound")


def put_part(
    lake: S3Lake, key_parts: tuple[str, ...], data: pa.Table, options: Mapping[str, Any]
) -> tuple[str, int]:
    """Encode ``data`` as Parquet and PUT it under its final key; its content hash and size."""
    sink = pa.BufferOutputStream()
    pq.write_table(data, sink, **options)  # type: ignore[arg-type]
    body = sink.getvalue().to_pybytes()
    digest = hashlib.sha256(body).hexdigest()
    try:
        lake.client().put_object(Bucket=lake.bucket, Key=lake.key(*key_parts), Body=body)
    except Exception as exc:
        raise storage_error(lake, exc, f"cannot store {'/'.join(key_parts)}") from None
    return digest, len(body)


def object_size(lake: S3Lake, key_parts: tuple[str, ...]) -> int | None:
    """The size of one object, or None if there is none."""
    try:
        head = lake.client().head_object(Bucket=lake.bucket, Key=lake.key(*key_parts))
    except Exception as exc:
        if error_code(exc) in _MISSING:
            return None
        raise storage_error(lake, exc, f"cannot read {'/'.join(key_parts)}") from None
    return int(head["ContentLength"])


def delete_object(lake: S3Lake, key_parts: tuple[str, ...]) -> bool:
    """Delete one object; True if there was one."""
    if object_size(lake, key_parts) is None:
        return False
    try:
        lake.client().delete_object(Bucket=lake.bucket, Key=lake.key(*key_parts))
    except Exception as exc:
        raise storage_error(lake, exc, f"cannot delete {'/'.join(key_parts)}") from None
    return True


def get_object(lake: S3Lake, key_parts: tuple[str, ...]) -> bytes | None:
    """One object's bytes, or None if there is none."""
    try:
        response = lake.client().get_object(Bucket=lake.bucket, Key=lake.key(*key_parts))
        return response["Body"].read()
    except Exception as exc:
        if error_code(exc) in _MISSING:
            return None
        raise storage_error(lake, exc, f"cannot read {'/'.join(key_parts)}") from None


def read_table(lake: S3Lake, key_parts: tuple[str, ...]) -> pa.Table | None:
    body = get_object(lake, key_parts)
    return None if body is None else pq.read_table(pa.BufferReader(body))


def read_schema(lake: S3Lake, key_parts: tuple[str, ...]) -> pa.Schema | None:
    """A Parquet object's schema (with its metadata), read from its footer by range requests."""
    try:
        return pq.read_schema(f"{lake.bucket}/{lake.key(*key_parts)}", filesystem=lake.arrow_fs())
    except FileNotFoundError:
        return None


def list_partitions(lake: S3Lake, table: str, campaign: str, names: tuple[str, ...]) -> list[dict[str, str]]:
    """Key values of every partition of one campaign in a table that holds an object.

    An object store has no empty folders, so "every partition folder" is every key prefix
    ``name=value/…`` under the campaign with at least one object below it.
    """
    found: dict[tuple[str, ...], dict[str, str]] = {}
    for key in lake.list_keys(table, f"campaign={campaign}"):
        parts = key.split("/")[2:]
        if len(parts) <= len(names):
            continue
        keys = {"campaign": campaign}
        for name, part in zip(names, parts, strict=False):
            if not part.startswith(f"{name}="):
                break
            keys[name] = part.split("=", 1)[1]
        else:
            found[tuple(parts[: len(names)])] = keys
    return [found[k] for k in sorted(found)]


def check_writable(lake: S3Lake) -> None:
    """The bucket answers and takes a write: a probe object is put and deleted again."""
    client = lake.client()
    try:
        client.head_bucket(Bucket=lake.bucket)
    except Exception as exc:
        raise storage_error(lake, exc, "cannot be reached") from None
    probe = lake.key(".write-probe")
    try:
        client.put_object(Bucket=lake.bucket, Key=probe, Body=b"")
        client.delete_object(Bucket=lake.bucket, Key=probe)
    except Exception as exc:
        raise storage_error(lake, exc, "cannot be written") from None
