"""Where the lake lives: a local folder (a ``Path``) or an S3-compatible bucket (an ``S3Lake``).

A lake is named by one string, on the command line (``--lake``), in a Prefect flow's ``lake``
parameter or in params.yaml: a path (relative ones are taken against the project root), or
``s3://bucket/prefix`` for S3-compatible object storage (AWS, MinIO, Ceph …). ``resolve_lake``
turns that string into what the steps pass around: **a local lake stays a plain ``Path``**, so
every local code path, and every byte it writes, is exactly what it was before object storage
was supported; only an ``S3Lake`` takes the object-store branches in ``lake.store``,
``lake.scan`` and ``lake.catalog``.

Credentials and the endpoint come from the standard AWS environment, read when a client is made
(in each process: a Dask worker uses its own), never stored in the ``S3Lake`` itself, so a lake
travels as a Prefect task parameter without secrets: ``AWS_ACCESS_KEY_ID``,
``AWS_SECRET_ACCESS_KEY`` (``AWS_SESSION_TOKEN``), ``AWS_ENDPOINT_URL_S3`` or ``AWS_ENDPOINT_URL``
(a MinIO / Ceph / test server; leave unset for AWS), ``AWS_REGION`` (or ``AWS_DEFAULT_REGION``).
Without the key variables each library falls back to its own default chain (``~/.aws``).

Three clients read and write one bucket, each where it is best, all configured from the same
``S3Settings`` (endpoint, region, keys, path-style addressing for a custom endpoint):

* **botocore** for every write, delete and listing: it sends conditional requests
  (``If-None-Match`` / ``If-Match``, which the lease lock needs and pyarrow's filesystem cannot),
  deletes without leaving the empty "folder" marker objects pyarrow's ``delete_file`` creates, and
  its error codes (``NoSuchBucket``, ``InvalidAccessKeyId`` …) become clear messages here;
* **polars** reads ``s3://`` natively (``storage_options``): lazy scans keep their push-down;
* **pyarrow's ``S3FileSystem``** (built into pyarrow), wrapped for fsspec by ``ArrowFSWrapper``, is
  the filesystem DuckDB reads through (``register_filesystem``), since DuckDB's ``httpfs``
  extension would have to be downloaded at run time. It also reads Parquet footers by range.

No ``s3fs``: with these three nothing needs it.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from tirelake.errors import BadInputError

S3_SCHEME = "s3://"
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")
_BUCKET = re.compile(r"^[a-z0-9][a-z0-9.-]{1,61}[a-z0-9]$")
DEFAULT_REGION = "us-east-1"


class LakeStorageError(BadInputError):
    """The lake's object store cannot be used: no answer, no such bucket, credentials refused."""


@dataclass(frozen=True)
class S3Lake:
    """A lake under ``s3://bucket/prefix``: the URL only (credentials come from the environment)."""

    bucket: str
    prefix: str = ""  # without leading or trailing slash; "" for the bucket's root

    @property
    def url(self) -> str:
        return f"{S3_SCHEME}{self.bucket}/{self.prefix}".rstrip("/")

    def __str__(self) -> str:
        return self.url

    def key(self, *parts: str) -> str:
        """The object key of a path inside the lake (``key("runs", "campaign=x")``)."""
        return "/".join(p for p in (self.prefix, *parts) if p)

    def url_of(self, *parts: str) -> str:
        return f"{S3_SCHEME}{self.bucket}/{self.key(*parts)}"

    def relative(self, key: str) -> str:
        """A key made relative to the lake's root (the inverse of ``key``)."""
        return key[len(self.prefix) + 1 :] if self.prefix else key

    def client(self) -> Any:
        return _botocore_client(S3Settings.from_environment())

    def arrow_fs(self) -> Any:
        return _arrow_fs(S3Settings.from_environment())

    def fsspec(self) -> Any:
        """An fsspec filesystem for ``s3://`` paths (for DuckDB's ``register_filesystem``)."""
        return _fsspec_fs(S3Settings.from_environment())

    def storage_options(self) -> dict[str, str]:
        """polars' ``storage_options`` for this lake."""
        return S3Settings.from_environment().polars_options()

    def endpoint(self) -> str:
        return S3Settings.from_environment().endpoint_url or "AWS S3"

    def list_objects(self, *parts: str) -> Iterator[tuple[str, int]]:
        """(key relative to the lake's root, size) of every object under a folder of the lake."""
        folder = self.key(*parts)
        prefix = f"{folder}/" if folder else ""
        try:
            pages = self.client().get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=prefix)
            for page in pages:
                for item in page.get("Contents", ()):
                    yield self.relative(item["Key"]), int(item["Size"])
        except Exception as exc:
            raise storage_error(self, exc, "cannot be listed") from None

    def list_keys(self, *parts: str) -> Iterator[str]:
        """Every object key under a folder of the lake, relative to the lake's root, in key order."""
        for key, _ in self.list_objects(*parts):
            yield key

    def list_folders(self, *parts: str) -> list[str]:
        """The names of the "folders" right under a folder of the lake (common prefixes)."""
        folder = self.key(*parts)
        prefix = f"{folder}/" if folder else ""
        names: list[str] = []
        try:
            pages = self.client().get_paginator("list_objects_v2")
            for page in pages.paginate(Bucket=self.bucket, Prefix=prefix, Delimiter="/"):
                names += [p["Prefix"][len(prefix) :].rstrip("/") for p in page.get("CommonPrefixes", ())]
        except Exception as exc:
            raise storage_error(self, exc, "cannot be listed") from None
        return sorted(names)


Lake = Path | S3Lake


@dataclass(frozen=True)
class S3Settings:
    """The connection, as the standard AWS environment variables give it."""

    endpoint_url: str | None
    region: str
    access_key: str | None
    secret_key: str | None
    session_token: str | None

    @classmethod
    def from_environment(cls) -> S3Settings:
        env = os.environ
        return cls(
            endpoint_url=env.get("AWS_ENDPOINT_URL_S3") or env.get("AWS_ENDPOINT_URL") or None,
            region=env.get("AWS_REGION") or env.get("AWS_DEFAULT_REGION") or DEFAULT_REGION,
            access_key=env.get("AWS_ACCESS_KEY_ID") or None,
            secret_key=env.get("AWS_SECRET_ACCESS_KEY") or None,
            session_token=env.get("AWS_SESSION_TOKEN") or None,
        )

    def polars_options(self) -> dict[str, str]:
        options = {"aws_region": self.region}
        if self.endpoint_url:
            options["aws_endpoint_url"] = self.endpoint_url
            if self.endpoint_url.startswith("http://"):
                options["aws_allow_http"] = "true"
        if self.access_key and self.secret_key:
            options["aws_access_key_id"] = self.access_key
            options["aws_secret_access_key"] = self.secret_key
        if self.session_token:
            options["aws_session_token"] = self.session_token
        return options


@functools.lru_cache(maxsize=8)
def _botocore_client(settings: S3Settings) -> Any:
    import botocore.session
    from botocore.config import Config

    config = Config(
        connect_timeout=5,
        read_timeout=60,
        retries={"max_attempts": 3, "mode": "standard"},
        # a MinIO / Ceph endpoint has no per-bucket host names
        s3={"addressing_style": "path"} if settings.endpoint_url else {},
        max_pool_connections=32,
    )
    keys = (
        {"aws_access_key_id": settings.access_key, "aws_secret_access_key": settings.secret_key}
        if settings.access_key and settings.secret_key
        else {}
    )
    if settings.session_token:
        keys["aws_session_token"] = settings.session_token
    return botocore.session.get_session().create_client(
        "s3", region_name=settings.region, endpoint_url=settings.endpoint_url, config=config, **keys
    )


@functools.lru_cache(maxsize=8)
def _arrow_fs(settings: S3Settings) -> Any:
    from pyarrow import fs

    options: dict[str, Any] = {
        "region": settings.region,
        "connect_timeout": 5,
        "request_timeout": 60,
        "retry_strategy": fs.AwsStandardS3RetryStrategy(max_attempts=3),
    }
    if settings.endpoint_url:
        parts = urlsplit(settings.endpoint_url)
        options.update(
            endpoint_override=parts.netloc + parts.path.rstrip("/"), scheme=parts.scheme or "https"
        )
    if settings.access_key and settings.secret_key:
        options.update(
            access_key=settings.access_key,
            secret_key=settings.secret_key,
            session_token=settings.session_token,
        )
    return fs.S3FileSystem(**options)


@functools.lru_cache(maxsize=8)
def _fsspec_fs(settings: S3Settings) -> Any:
    from fsspec.implementations.arrow import ArrowFSWrapper

    class S3ArrowFS(ArrowFSWrapper):
        protocol = ("s3",)  # DuckDB hands paths of this protocol to the filesystem

    return S3ArrowFS(_arrow_fs(settings))


def parse_s3_url(text: str) -> S3Lake:
    parts = urlsplit(text)
    bucket, prefix = parts.netloc, parts.path.strip("/")
    if not bucket or not _BUCKET.match(bucket) or parts.query or parts.fragment:
        raise BadInputError(
            f"the lake URL {text!r} is not s3://bucket/prefix (a bucket name is 3 to 63 lower-case "
            "letters, digits, dots and dashes)"
        )
    return S3Lake(bucket, prefix)


def as_lake(value: str | Path | S3Lake) -> Lake:
    """A lake from a string or path as it is, with no project root (``Path(value)`` for a local one)."""
    if isinstance(value, S3Lake):
        return value
    text = str(value)
    if isinstance(value, str) and text.lower().startswith(S3_SCHEME):
        return parse_s3_url(text)
    if isinstance(value, str) and _URL.match(text):
        if text.startswith("file://"):
            return Path(text.removeprefix("file://"))
        raise BadInputError(
            f"the lake {text!r} is a URL tirelake cannot use: give a folder, or s3://bucket/prefix for "
            "S3-compatible object storage (docs/serve.md)"
        )
    return Path(value)


def resolve_lake(value: str | Path | S3Lake, root: Path | None = None) -> Lake:
    """A lake from params.yaml or the command line: a local path made absolute against the project
    root (exactly as ``config.resolve``), or an ``S3Lake``."""
    from tirelake.config import resolve

    lake = as_lake(value)
    return resolve(lake, root) if isinstance(lake, Path) else lake


def is_remote(lake: object) -> bool:
    return isinstance(lake, S3Lake)


def source(lake: Lake, *parts: str) -> str:
    """What polars / DuckDB read for a path inside the lake: a file path or an ``s3://`` URL."""
    if isinstance(lake, S3Lake):
        return lake.url_of(*parts)
    return str(Path(lake).joinpath(*parts))


def storage_options(lake: Lake) -> dict[str, str] | None:
    """polars' ``storage_options`` for the lake (None for a local one: polars' defaults)."""
    return lake.storage_options() if isinstance(lake, S3Lake) else None


def check_reachable(lake: S3Lake) -> None:
    """The bucket answers to these credentials, or a ``LakeStorageError`` says what is wrong."""
    try:
        lake.client().head_bucket(Bucket=lake.bucket)
    except Exception as exc:
        raise storage_error(lake, exc, "cannot be reached") from None


def lake_exists(lake: Lake) -> bool:
    """The lake holds something (a local folder exists; a bucket prefix holds objects)."""
    if not isinstance(lake, S3Lake):
        return Path(lake).is_dir()
    check_reachable(lake)
    return next(iter(lake.list_keys()), None) is not None


def storage_error(lake: S3Lake, exc: BaseException, doing: str) -> LakeStorageError:
    """One sentence naming the lake's URL, the endpoint and the problem, with what to do."""
    where = f"the lake {lake.url} (endpoint {lake.endpoint()})"
    code, status = _error_code(exc)
    name = type(exc).__name__
    if name in (
        "EndpointConnectionError",
        "ConnectTimeoutError",
        "ConnectionClosedError",
        "ReadTimeoutError",
    ):
        why = (
            "the endpoint does not answer; check AWS_ENDPOINT_URL (or AWS_ENDPOINT_URL_S3) and that "
            "the object store is running and reachable from this machine"
        )
    elif name == "NoCredentialsError":
        why = "no credentials were found; set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY"
    elif code in ("NoSuchBucket",) or (code in ("404", "NotFound") and doing == "cannot be reached"):
        why = f"the bucket '{lake.bucket}' does not exist; create it (or fix the URL) and run again"
    elif code in ("InvalidAccessKeyId", "SignatureDoesNotMatch", "InvalidToken", "ExpiredToken"):
        why = (
            f"the object store refuses these credentials ({code}); check AWS_ACCESS_KEY_ID, "
            "AWS_SECRET_ACCESS_KEY (and AWS_SESSION_TOKEN)"
        )
    elif status == 403 and code in ("403", "Forbidden"):  # a HEAD's answer has no error code
        why = (
            f"the object store refuses these credentials (HTTP 403: an unknown key, a wrong secret, or "
            f"no rights on bucket '{lake.bucket}'); check AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY"
        )
    elif code == "AccessDenied":
        why = (
            f"access is denied to bucket '{lake.bucket}'; these credentials need read and write rights on it"
        )
    else:
        why = f"the object store said: {code or name}: {_first_line(exc)}"
    return LakeStorageError(f"{where} {doing}: {why}")


def _error_code(exc: BaseException) -> tuple[str | None, int | None]:
    response = getattr(exc, "response", None)
    if not isinstance(response, dict):
        return None, None
    error = response.get("Error", {}) or {}
    status = (response.get("ResponseMetadata", {}) or {}).get("HTTPStatusCode")
    return (str(error.get("Code")) if error.get("Code") is not None else None), status


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def error_code(exc: BaseException) -> str | None:
    """The S3 error code of a botocore ``ClientError`` (``NoSuchKey``, ``PreconditionFailed`` …)."""
    return _error_code(exc)[0]


__all__ = [
    "Lake",
    "LakeStorageError",
    "S3Lake",
    "S3Settings",
    "as_lake",
    "check_reachable",
    "error_code",
    "is_remote",
    "lake_exists",
    "resolve_lake",
    "source",
    "storage_error",
    "storage_options",
]
