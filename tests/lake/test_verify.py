"""``tirelake verify`` names every damaged part with its run (issue 20, item 1).

A part with flipped bytes was never detected; a truncated one broke every query. The ingest's
side (a rerun rebuilds a part with flipped bytes instead of skipping it) is in
tests/ingest/test_incremental.py.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from tirelake.cli import verify as verify_cli
from tirelake.lake.verify import verify_lake


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    verify_cli.register(app)
    return app


@pytest.fixture
def copy(lake, tmp_path) -> Path:
    return Path(shutil.copytree(lake, tmp_path / "lake"))


def _flip(path: Path, at: int) -> None:
    data = bytearray(path.read_bytes())
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))


def _signals_part(lake: Path, run: str = "FR-060-01") -> Path:
    return next(lake.glob(f"signals/*/*/run={run}/part-0.parquet"))


def test_a_whole_lake_is_whole(app, copy):
    result = verify_lake(copy)
    assert result.clean and result.parts >= 10 and result.hashed == 5  # 3 signals + 2 forces parts
    out = CliRunner().invoke(app, ["--lake", str(copy)])
    assert out.exit_code == 0 and "whole" in out.output


def test_flipped_bytes_and_a_truncated_part_are_each_named_with_their_run(app, copy):
    signals = _signals_part(copy)
    _flip(signals, signals.stat().st_size // 2)  # inside a data page: may still decode
    runs = next(copy.glob("runs/*/*/run=DR-060-01/part-0.parquet"))
    runs.write_bytes(runs.read_bytes()[:50])
    result = verify_lake(copy)
    by_path = {d.path: d for d in result.damage}
    rel_signals, rel_runs = str(signals.relative_to(copy)), str(runs.relative_to(copy))
    assert set(by_path) == {rel_signals, rel_runs}
    assert by_path[rel_signals].run == "FR-060-01" and by_path[rel_runs].run == "DR-060-01"
    assert "cannot be read" in by_path[rel_runs].problem
    assert by_path[rel_signals].problem.startswith(("cannot be read", "does not match the content hash"))
    out = CliRunner().invoke(app, ["--lake", str(copy)])
    assert out.exit_code == 3
    assert f"damaged: {rel_signals} (run FR-060-01)" in out.output and rel_runs in out.output


def test_a_missing_lake_is_exit_2(app, tmp_path):
    out = CliRunner().invoke(app, ["--lake", str(tmp_path / "nowhere")])
    assert out.exit_code == 2 and "does not exist" in out.output
