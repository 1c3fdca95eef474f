"""A real S3-compatible server for the object-store lake tests: moto's server on 127.0.0.1.

``moto_server`` starts ``python -m moto.server`` on a free port once per session (about a second),
waits for it to answer, and stops it by its pid at the end. ``s3_env`` points the standard AWS
variables at it for one test and gives it a fresh bucket, so tests never share objects.
"""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

ACCESS_KEY = "tirelake-test"
SECRET_KEY = "tirelake-test-secret"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@dataclass(frozen=True)
class MotoServer:
    endpoint: str
    pid: int


def start_moto(extra_env: dict[str, str] | None = None) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {**os.environ, **(extra_env or {})}
    process = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    endpoint = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            urllib.request.urlopen(f"{endpoint}/moto-api/data.json", timeout=1).close()
            return process, endpoint
        except OSError:
            if process.poll() is not None or time.monotonic() > deadline:
                stop(process)
                pytest.fail(f"moto's S3 server did not start on {endpoint}")
            time.sleep(0.1)


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.kill(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(process.pid, signal.SIGKILL)
            process.wait()


@pytest.fixture(scope="session")
def moto_server() -> Iterator[MotoServer]:
    process, endpoint = start_moto()
    try:
        yield MotoServer(endpoint, process.pid)
    finally:
        stop(process)


def point_at(monkeypatch: pytest.MonkeyPatch, endpoint: str, key: str = ACCESS_KEY) -> None:
    """The standard AWS variables, pointing at ``endpoint`` with a test key."""
    for name in ("AWS_ENDPOINT_URL_S3", "AWS_SESSION_TOKEN", "AWS_PROFILE", "AWS_DEFAULT_REGION"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("AWS_ENDPOINT_URL", endpoint)
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", key)
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", SECRET_KEY)
    monkeypatch.setenv("AWS_REGION", "us-east-1")
    monkeypatch.setenv("AWS_EC2_METADATA_DISABLED", "true")  # never ask an instance-metadata service


@pytest.fixture(scope="module")
def s3_bucket(moto_server: MotoServer) -> Iterator[str]:
    """A fresh, empty bucket on the moto server, with the AWS variables pointing there (one module)."""
    from tirelake.lake.location import S3Lake

    with pytest.MonkeyPatch.context() as patch:
        point_at(patch, moto_server.endpoint)
        bucket = f"lake-{secrets.token_hex(4)}"
        S3Lake(bucket).client().create_bucket(Bucket=bucket)
        yield bucket


@pytest.fixture
def aws_env():
    """``aws_env(monkeypatch, endpoint, key=…)``: point the AWS variables elsewhere for one test."""
    return point_at


@pytest.fixture
def guarded_moto() -> Iterator[str]:
    """A second moto server that checks credentials from the first request on (its endpoint)."""
    process, endpoint = start_moto({"INITIAL_NO_AUTH_ACTION_COUNT": "0"})
    try:
        yield endpoint
    finally:
        stop(process)
