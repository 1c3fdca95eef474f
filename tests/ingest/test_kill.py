"""An ingest killed at any moment: the rerun gives the same lake as an uninterrupted ingest.

Two ways to die: SIGKILL from outside while ``python -m tirelake.cli.ingest`` is writing, and
SIGKILL from inside at chosen points of the commit protocol (a temp file written but not yet
renamed; the data renamed but the commit record not yet written).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pytest
import tirelake_tests_campaign_fixtures as cf  # loaded by this folder's conftest.py

from tirelake.lake.scan import scan_table
from tirelake.steps.ingest import ingest_campaign

lake_files = cf.lake_files

_KILL_AT_REPLACE = """
import os, signal, sys
limit, count = int(sys.argv[1]), [0]
real = os.replace
def replace(src, dst):
    count[0] += 1
    if count[0] == limit:
        os.kill(os.getpid(), signal.SIGKILL)  # dies with the temp file written, not renamed
    real(src, dst)
os.replace = replace
sys.argv = ["tirelake-ingest", *sys.argv[2:]]
from tirelake.cli.ingest import _main
_main()
"""


def _tables(lake: Path) -> dict[str, pl.DataFrame]:
    return {
        name: scan_table(lake, name)
        .collect()
        .sort(
            [
                c
                for c in ("campaign", "day", "run", "sample", "t_s")
                if c in scan_table(lake, name).collect_schema()
            ]
        )
        for name in ("campaigns", "runs", "signals", "forces")
    }


def _assert_same_lake(lake: Path, reference: Path) -> None:
    got, want = _tables(lake), _tables(reference)
    for name in want:
        assert got[name].equals(want[name]), name
    assert lake_files(lake) == lake_files(reference)


@pytest.fixture
def reference(sim, tmp_path) -> Path:
    lake = tmp_path / "reference"
    ingest_campaign(sim, lake)
    return lake


# with one worker: replace 1 is the campaigns row; 2-3 a run's signals and forces; 4 its commit record
@pytest.mark.parametrize(
    "kill_at", [pytest.param(2, marks=pytest.mark.slow), 4, pytest.param(6, marks=pytest.mark.slow)]
)
def test_killed_inside_the_commit_protocol_then_rerun(sim, tmp_path, reference, kill_at):
    lake = tmp_path / "killed"
    args = [str(sim), "--lake", str(lake), "--workers", "1", "--quiet"]
    killed = subprocess.run(
        [sys.executable, "-c", _KILL_AT_REPLACE, str(kill_at), *args],
        check=False,
        capture_output=True,
        timeout=120,
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()
    assert any(p.name.endswith(".tmp") for p in lake.rglob("*"))  # it really died mid-write
    rerun = subprocess.run(
        [sys.executable, "-m", "tirelake.cli.ingest", *args], check=False, capture_output=True, timeout=120
    )
    assert rerun.returncode == 0, rerun.stderr.decode()
    _assert_same_lake(lake, reference)


def _start_and_kill(args: list[str], lake: Path) -> int:
    """Start an ingest, SIGKILL it once the first run's data is on disk; the runs it committed."""
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    signals = lake / "signals"
    while time.monotonic() < deadline and proc.poll() is None:
        if signals.is_dir() and any(signals.rglob("*.parquet")):  # the first run's data is in
            break
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    return scan_table(lake, "runs").collect().height if (lake / "runs").is_dir() else 0


def test_killed_from_outside_mid_write_then_rerun(sim, tmp_path, reference):
    for attempt in range(5):  # on a busy machine the ingest may finish before the kill lands
        lake = tmp_path / f"killed-{attempt}"
        args = [
            sys.executable,
            "-m",
            "tirelake.cli.ingest",
            str(sim),
            "--lake",
            str(lake),
            "--workers",
            "1",
            "-q",
        ]
        if _start_and_kill(args, lake) < 3:
            break
    else:
        pytest.fail("the ingest always finished before it could be killed")
    rerun = subprocess.run(args, check=False, capture_output=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr.decode()
    _assert_same_lake(lake, reference)
