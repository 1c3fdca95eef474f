"""The per-campaign ingest lock on object storage: a lease object created with a conditional PUT.

A local lake locks a campaign with ``flock``, which the kernel releases when the process dies. An
object store has no locks, so the lock is an object, ``<lake>/.locks/campaign=<id>.lock``:

* **Taking it** is a PUT with ``If-None-Match: *``: the store creates the object only if there is
  none, atomically, so of two ingests racing for a campaign exactly one gets it; the other gets
  412 and a ``LakeBusyError`` naming the holder (host, pid) and when its lease runs out.
* **A lease, not a forever lock.** A killed process cannot release anything, so the lock carries a
  lease (``LEASE_SECONDS``): the holder renews it every third of that in a background thread
  with a PUT ``If-Match: <its ETag>``. A lock not renewed for a whole lease (judged on the
  store's own clock, its ``Date`` header against the object's ``Last-Modified``, so the machines'
  clocks do not matter) is stale and taken over with a PUT ``If-Match: <the stale ETag>``; two
  ingests taking over the same stale lock again race on a conditional request, and one wins.
* **Releasing it** is a DELETE ``If-Match: <its ETag>``: it never removes a lock someone else took.

Limits, honestly:

* After a ``kill -9`` the campaign stays locked for up to one lease (60 s): a new ingest says
  busy until then. ``flock`` had no such wait.
* A holder that stalls longer than a lease (a suspended laptop, a stopped VM) loses the lock
  without knowing it until its next renewal; meanwhile another ingest may start on the same
  campaign. The holder then learns it on renewal or release, and ``campaign_lease`` raises
  ``LeaseLostError`` at the end, so the run is reported as failed and is to be run again (the
  other ingest's commit records stay consistent: each run is still committed by one PUT).
* It needs an object store that honours conditional writes (AWS S3 since 2024, recent MinIO,
  moto). A store that ignores ``If-None-Match`` would let two ingests in, so the first lock taken
  in a bucket checks it: a second conditional create of the same key must be refused, or the
  ingest stops with a message saying the store cannot hold the lake's lock.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import secrets
import socket
import threading
from collections.abc import Iterator
from email.utils import parsedate_to_datetime
from typing import Any

from tirelake.errors import BadInputError, TirelakeError
from tirelake.lake.location import LakeStorageError, S3Lake, error_code, storage_error

LEASE_SECONDS = 60.0
LOCK_DIR = ".locks"
_REFUSED = ("PreconditionFailed", "412", "ConditionalRequestConflict", "409")
_CHECKED: set[tuple[str, str]] = set()  # (endpoint, bucket) where conditional creates were seen to work


class LakeBusyError(BadInputError):
    """Another ingest of the same campaign into the same lake is running.

    Raised by both locks, the local ``flock`` (``lake.store``) and this lease; it lives here, in the
    lower of the two modules, so that neither has to import the other to raise it.
    """


class LeaseLostError(TirelakeError):
    """The ingest's lease expired while it ran (the process stalled) and another ingest may have run."""


def lock_key(campaign: str) -> tuple[str, str]:
    return LOCK_DIR, f"campaign={campaign}.lock"


@contextlib.contextmanager
def campaign_lease(lake: S3Lake, campaign: str, lease_seconds: float = LEASE_SECONDS) -> Iterator[None]:
    """Hold the campaign's lease in ``lake`` for the block; ``LakeBusyError`` if someone else holds it."""
    lease = _Lease(lake, campaign, lease_seconds)
    lease.acquire()
    try:
        yield
    finally:
        lease.release()


class _Lease:
    def __init__(self, lake: S3Lake, campaign: str, lease_seconds: float):
        self.lake, self.campaign, self.seconds = lake, campaign, lease_seconds
        self.key = lake.key(*lock_key(campaign))
        self.etag: str | None = None
        self.lost = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._body = json.dumps(
            {
                "campaign": campaign,
                "host": socket.gethostname(),
                "pid": os.getpid(),
                "token": secrets.token_hex(8),
                "lease_seconds": lease_seconds,
            },
            sort_keys=True,
        ).encode()

    # -- the requests

    def _put(self, **condition: str) -> str:
        response = self.lake.client().put_object(
            Bucket=self.lake.bucket,
            Key=self.key,
            Body=self._body,
            ContentType="application/json",
            **condition,
        )
        return str(response["ETag"])

    def acquire(self) -> None:
        try:
            self.etag = self._put(IfNoneMatch="*")
        except Exception as exc:
            if error_code(exc) not in _REFUSED:
                raise storage_error(
                    self.lake, exc, f"cannot hold the lock of campaign {self.campaign}"
                ) from None
            self.etag = self._take_over_if_stale()
        else:
            self._check_conditional_writes()
        self._thread = threading.Thread(target=self._renew_loop, name=f"lease-{self.campaign}", daemon=True)
        self._thread.start()

    def _check_conditional_writes(self) -> None:
        where = (self.lake.endpoint(), self.lake.bucket)
        if where in _CHECKED:
            return
        try:
            self.etag = self._put(IfNoneMatch="*")
        except Exception as exc:
            if error_code(exc) in _REFUSED:
                _CHECKED.add(where)
                return
            self._delete()
            raise storage_error(self.lake, exc, f"cannot hold the lock of campaign {self.campaign}") from None
        self._delete()
        raise LakeStorageError(
            f"the lake {self.lake.url} (endpoint {self.lake.endpoint()}) cannot hold the ingest's lock: "
            "the object store ignores conditional writes (If-None-Match), so two ingests of one campaign "
            "could interleave; use an object store that supports them (AWS S3, a recent MinIO)"
        )

    def _take_over_if_stale(self) -> str:
        client = self.lake.client()
        try:
            head = client.head_object(Bucket=self.lake.bucket, Key=self.key)
            holder = json.loads(client.get_object(Bucket=self.lake.bucket, Key=self.key)["Body"].read())
        except Exception as exc:
            if error_code(exc) in ("NoSuchKey", "404", "NotFound"):  # released meanwhile: try once more
                try:
                    return self._put(IfNoneMatch="*")
                except Exception:
                    holder, head = {}, None
            else:
                raise storage_error(
                    self.lake, exc, f"cannot read the lock of campaign {self.campaign}"
                ) from None
        age = _age_seconds(head) if head is not None else 0.0
        lease = float(holder.get("lease_seconds", self.seconds)) if isinstance(holder, dict) else self.seconds
        if head is not None and age > lease:
            try:
                return self._put(IfMatch=str(head["ETag"]))
            except Exception as exc:
                if error_code(exc) not in _REFUSED:
                    raise storage_error(
                        self.lake, exc, f"cannot take the lock of campaign {self.campaign}"
                    ) from None
        who = (
            f" (held by {holder.get('host')}, pid {holder.get('pid')})"
            if isinstance(holder, dict) and holder
            else ""
        )
        left = max(0.0, lease - age)
        raise LakeBusyError(
            f"another ingest of campaign {self.campaign} into the lake {self.lake.url} is running{who}; "
            f"wait for it to finish and run this one again (a lock left by a killed ingest expires within "
            f"{left:.0f} s)"
        )

    def _renew_loop(self) -> None:
        while not self._stop.wait(self.seconds / 3):
            try:
                self.etag = self._put(IfMatch=str(self.etag))
            except Exception as exc:
                if error_code(exc) in _REFUSED:
                    self.lost = True
                    return
                # a network blip: keep trying; the lease survives two missed renewals

    def _delete(self) -> None:
        with contextlib.suppress(Exception):
            self.lake.client().delete_object(Bucket=self.lake.bucket, Key=self.key, IfMatch=str(self.etag))

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.lost:
            raise LeaseLostError(
                f"the ingest of campaign {self.campaign} into the lake {self.lake.url} lost its lock: it "
                f"was not renewed for {self.seconds:.0f} s (the process stalled) and another ingest may "
                "have taken the campaign; run the ingest again once no other one is running"
            )
        self._delete()


def _age_seconds(head: dict[str, Any]) -> float:
    """How long ago the lock was last written, on the object store's own clock."""
    modified = head["LastModified"]
    date = (head.get("ResponseMetadata", {}).get("HTTPHeaders", {}) or {}).get("date")
    now = parsedate_to_datetime(date) if date else dt.datetime.now(dt.UTC)
    return (now - modified).total_seconds()


__all__ = ["LEASE_SECONDS", "LeaseLostError", "campaign_lease"]
