"""``tirelake query`` reads the lake and nothing else (issue 20, item 2).

Each case is one a user tried on a local lake: a COPY that rewrote a run's status, an ATTACH that
wrote a database file, a read outside the lake, an extension download. Each must be refused with
exit 2 and a sentence, and leave every byte of the lake as it was; a truncated part must be named.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from tirelake.cli import query as query_cli
from tirelake.lake.catalog import DamagedPartError, WritingQueryError, connect, read_only


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    query_cli.register(app)
    return app


@pytest.fixture
def copy(lake, tmp_path) -> Path:
    return Path(shutil.copytree(lake, tmp_path / "lake"))


def _runs_part(lake: Path) -> Path:
    return next(lake.glob("runs/*/*/*/part-0.parquet"))


@pytest.mark.parametrize(
    "sql",
    [
        "COPY (SELECT * FROM runs_all) TO '{part}' (FORMAT parquet)",
        "ATTACH '{tmp}/written.duckdb' AS other; CREATE TABLE other.t AS SELECT 1",
        "CREATE TABLE copied AS SELECT * FROM runs",
        "INSTALL httpfs",
        "LOAD httpfs",
        "SET enable_external_access = true",
        "SELECT 1; COPY (SELECT 1) TO '{tmp}/out.csv'",
    ],
)
def test_a_writing_statement_is_refused_and_the_lake_is_unchanged(copy, tmp_path, sql):
    before = _digest(copy)
    con = connect(copy)
    with pytest.raises(WritingQueryError, match="only reads the lake"):
        read_only(con, sql.format(part=_runs_part(copy), tmp=tmp_path))
    con.close()
    assert _digest(copy) == before
    assert not (tmp_path / "written.duckdb").exists() and not (tmp_path / "out.csv").exists()


def test_files_outside_the_lake_cannot_be_read(copy, tmp_path):
    outside = tmp_path / "secret.csv"
    outside.write_text("a\n1\n")
    con = connect(copy)
    with pytest.raises(Exception, match="disabled by configuration"):
        read_only(con, f"SELECT * FROM read_csv('{outside}')").fetchall()
    with pytest.raises(Exception, match="disabled by configuration"):
        read_only(con, "SELECT * FROM glob('/etc/*')").fetchall()
    # the lake's own files stay readable, ad hoc too
    part = _runs_part(copy)
    assert read_only(con, f"SELECT count(*) FROM read_parquet('{part}')").fetchall()[0][0] >= 1


def test_reading_statements_still_work(copy):
    con = connect(copy)
    assert read_only(con, "WITH r AS (SELECT * FROM runs) SELECT count(*) FROM r").fetchall()[0][0] == 4
    assert read_only(con, "DESCRIBE runs").fetchall()
    assert read_only(con, "SHOW TABLES").fetchall()
    assert read_only(con, "EXPLAIN SELECT * FROM signals").fetchall()
    assert read_only(con, "SELECT 1; SELECT 2").fetchall() == [(2,)]


def test_the_cli_refuses_with_exit_2_and_a_sentence(app, copy):
    runner = CliRunner()
    before = _digest(copy)
    sql = f"COPY (SELECT 'quarantined' AS status) TO '{_runs_part(copy)}'"
    result = runner.invoke(app, [sql, "--lake", str(copy)])  # the one command of the app
    assert result.exit_code == 2
    assert "COPY statement" in result.output and "only reads the lake" in result.output
    assert "Traceback" not in result.output
    assert _digest(copy) == before


def test_a_truncated_part_is_named_not_a_traceback(app, copy):
    part = _runs_part(copy)
    part.write_bytes(part.read_bytes()[:100])
    with pytest.raises(DamagedPartError, match=str(part.name)) as info:
        connect(copy)
    assert str(part.relative_to(copy).parent) in str(info.value)
    result = CliRunner().invoke(app, ["SELECT 1", "--lake", str(copy)])
    assert result.exit_code == 2
    assert "cannot be read" in result.output and "part-0.parquet" in result.output
    assert "Traceback" not in result.output
