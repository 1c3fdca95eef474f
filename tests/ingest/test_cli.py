"""``tirelake ingest`` and ``tirelake query``: the same step as the flow, exit codes, output formats."""

from __future__ import annotations

import json

import pytest
import typer
from typer.testing import CliRunner

from tirelake.cli import ingest as ingest_cli
from tirelake.cli import query as query_cli


@pytest.fixture(scope="module")
def app() -> typer.Typer:
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    ingest_cli.register(app)
    query_cli.register(app)
    return app


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


def test_ingest_prints_the_summary_and_writes_json(app, runner, tiny, lake, tmp_path):
    summary = tmp_path / "summary.json"
    result = runner.invoke(app, ["ingest", str(tiny), "--lake", str(lake), "--summary-json", str(summary)])
    assert result.exit_code == 0, result.output
    assert "3 ingested" in result.output
    data = json.loads(summary.read_text())
    assert data["counts"]["ingested"] == 3 and data["campaign"] == "fixture-campaign"
    again = runner.invoke(app, ["ingest", str(tiny), "--lake", str(lake)])
    assert again.exit_code == 0 and "3 skipped" in again.output


def test_ingest_lists_quarantined_runs_and_still_succeeds(app, runner, tiny, lake):
    (tiny / "2019-10-13" / "FR-060-01.dat").unlink()
    result = runner.invoke(app, ["ingest", str(tiny), "--lake", str(lake)])
    assert result.exit_code == 0, result.output
    assert "1 quarantined" in result.output and "FR-060-01" in result.output
    strict = runner.invoke(app, ["ingest", str(tiny), "--lake", str(lake), "--strict"])
    assert strict.exit_code == 2


@pytest.mark.parametrize("bad_id", ["FR 060 02", "FR-060-0ü"])
def test_a_plan_row_whose_run_id_cannot_be_a_run_fails_strict(app, runner, tiny, lake, bad_id):
    """Issue 20: such a row became a note only, absent from runs, and --strict still exited 0."""
    plan = tiny / "test_plan.csv"
    lines = plan.read_text(encoding="utf-8").splitlines()
    lines.append(lines[1].replace(lines[1].split(",")[0], bad_id, 1))
    plan.write_text("\n".join(lines) + "\n", encoding="utf-8")
    result = runner.invoke(app, ["ingest", str(tiny), "--lake", str(lake)])
    assert result.exit_code == 0, result.output  # the other runs are ingested
    assert "test_plan.csv, line" in result.output and "is not of the form" in result.output
    strict = runner.invoke(app, ["ingest", str(tiny), "--lake", str(lake), "--strict"])
    assert strict.exit_code == 2


def test_ingest_of_a_missing_folder_exits_2(app, runner, tmp_path):
    result = runner.invoke(app, ["ingest", str(tmp_path / "nowhere"), "--lake", str(tmp_path / "lake")])
    assert result.exit_code == 2
    assert "does not exist" in result.output


def test_ingest_of_a_folder_without_campaign_yaml_exits_2(app, runner, tmp_path):
    (tmp_path / "empty").mkdir()
    result = runner.invoke(app, ["ingest", str(tmp_path / "empty"), "--lake", str(tmp_path / "lake")])
    assert result.exit_code == 2 and "no campaign.yaml" in result.output


def test_query_formats(app, runner, tiny, lake):
    runner.invoke(app, ["ingest", str(tiny), "--lake", str(lake)])
    sql = "SELECT day, run, status, flags FROM runs ORDER BY day, run"
    as_json = runner.invoke(app, ["query", sql, "--lake", str(lake), "--format", "json"])
    assert as_json.exit_code == 0, as_json.output
    rows = json.loads(as_json.output)
    assert [r["run"] for r in rows] == ["CO-030-01", "FR-060-01", "DR-060-01"]
    assert rows[0]["day"] == "2019-10-13" and rows[0]["flags"] == []
    as_csv = runner.invoke(app, ["query", sql, "--lake", str(lake), "--format", "csv"])
    assert as_csv.output.splitlines()[0] == "day,run,status,flags"
    table = runner.invoke(app, ["query", "SELECT count(*) AS n FROM signals", "--lake", str(lake)])
    assert table.exit_code == 0 and "240000" in table.output


def test_query_errors_exit_2(app, runner, tiny, lake, tmp_path):
    missing = runner.invoke(app, ["query", "SELECT 1", "--lake", str(tmp_path / "nolake")])
    assert missing.exit_code == 2 and "does not exist" in missing.output
    runner.invoke(app, ["ingest", str(tiny), "--lake", str(lake)])
    bad = runner.invoke(app, ["query", "SELECT * FROM nope", "--lake", str(lake)])
    assert bad.exit_code == 2 and "views: campaigns" in bad.output


def test_python_dash_m_runs_the_same_command(tiny, lake):
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "tirelake.cli.ingest", str(tiny), "--lake", str(lake), "-q"],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "3 ingested" in done.stdout
