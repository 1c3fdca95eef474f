"""Fixtures of the flow tests: the project's services (Prefect server, serving process, MLflow UI)
started and stopped by pid, and `prefect deployment run` (``cheap_project`` is in tests/conftest.py)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import psutil
import pytest

from tirelake.flows import services

PREFECT = Path(sys.executable).with_name("prefect")


def two_free_ports() -> tuple[int, int]:
    first = services.free_port()
    second = services.free_port()
    while second == first:
        second = services.free_port()
    return first, second


def gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


@contextlib.contextmanager
def _serving(root: Path) -> Iterator[services.Settings]:
    """The three services of the project at ``root`` on free ports; stopped by pid afterwards, always,
    and every process they started (flow runs, the UI's workers) checked gone."""
    prefect_port, mlflow_port = two_free_ports()
    s = services.settings(root, prefect_port=prefect_port, mlflow_port=mlflow_port, timeout_s=300, poll_s=2)
    lines: list[str] = []
    try:
        services.start(s, echo=lines.append)
        yield s
    finally:
        records = [r for r in (services.read_record(s, n) for n in services.SERVICES) if r is not None]
        family = {r.pid: r.name for r in records}
        for record in records:  # what the services started themselves: flow runs, the UI's worker
            with contextlib.suppress(psutil.NoSuchProcess):
                family |= {
                    c.pid: f"a child of {record.name}" for c in psutil.Process(record.pid).children(True)
                }
        services.stop(s, echo=lines.append)
        left = {pid: name for pid, name in family.items() if not gone(pid)}
        assert not left, f"still running after stop: {left}"


@pytest.fixture(scope="session")
def process_gone() -> Callable[[int], bool]:
    """``process_gone(pid)``: the process has ended (or is a zombie waiting to be reaped)."""
    return gone


@pytest.fixture(scope="session")
def serving() -> Callable[[Path], contextlib.AbstractContextManager[services.Settings]]:
    """``with serving(root) as s:`` the project's services, as `make serve` starts them."""
    return _serving


def _deployment_runs(
    s: services.Settings, *runs: list[str], deployment: str = "tire-force-pipeline/local"
) -> list[tuple[int, str]]:
    """``prefect deployment run '<deployment>' -p … --watch``, one command per parameter list, all at
    once (the serving process runs the flow runs side by side); (exit status, output) of each. A
    command still running when the test gives up is killed, by its pid."""
    env = {**os.environ, **services.client_env(s), "COLUMNS": "250"}  # rich wraps at 80 otherwise
    procs: list[subprocess.Popen[str]] = []
    try:
        for params in runs:
            cmd = [str(PREFECT), "deployment", "run", deployment, "--watch", "--watch-timeout", "900"]
            for p in params:
                cmd += ["-p", p]
            procs.append(
                subprocess.Popen(
                    cmd, env=env, cwd=s.root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
                )
            )
        outputs = [proc.communicate(timeout=1000)[0] for proc in procs]
        return [(proc.returncode, out) for proc, out in zip(procs, outputs, strict=True)]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.fixture(scope="session")
def deployment_runs() -> Callable[..., list[tuple[int, str]]]:
    """``deployment_runs(settings, [params…], …, deployment=…)``: `prefect deployment run … --watch`."""
    return _deployment_runs
