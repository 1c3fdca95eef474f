"""The featurize step on the lake: the revolutions table as the ingest's tables are (partitions, atomic,
visible through scans and SQL), skipping what did not change, the CLI, and the Prefect flow."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest
import typer
from typer.testing import CliRunner

from tirelake.features.params import FeatureParams
from tirelake.features.table import FLAG_COLUMNS, TABLE
from tirelake.lake.scan import scan_table

RUNS = ["d1_fr_v060_step", "d2_co_v030_fz4160_step", "d3_dr_v060_step"]


@pytest.fixture(scope="module")
def lake(tmp_path_factory: pytest.TempPathFactory, smoke_dir: Path) -> Path:
    """Three smoke runs ingested, then featurized once."""
    import shutil

    from tirelake.rig.test_plan import read_test_plan, write_test_plan
    from tirelake.steps.featurize import featurize_campaign, lake_campaigns
    from tirelake.steps.ingest import ingest_campaign

    root = tmp_path_factory.mktemp("features-lake")
    campaign = root / "campaign"
    campaign.mkdir()
    shutil.copy(smoke_dir / "campaign.yaml", campaign / "campaign.yaml")
    rows = [r for r in read_test_plan(smoke_dir / "test_plan.csv").rows if r.run_id in RUNS]
    write_test_plan(rows, campaign / "test_plan.csv")
    for row in rows:
        (campaign / row.day_folder).mkdir(exist_ok=True)
        for ext in ("tdms", "dat"):
            shutil.copy(smoke_dir / row.day_folder / f"{row.run_id}.{ext}", campaign / row.day_folder)
    lake = root / "lake"
    ingest_campaign(campaign, lake)
    (name,) = lake_campaigns(lake)
    summary = featurize_campaign(lake, name, FeatureParams())
    assert summary.actions()["featurized"] == len(RUNS)
    return lake


def test_revolutions_are_a_lake_table(lake: Path) -> None:
    frame = scan_table(lake, TABLE).collect()
    assert set(frame["run"].unique()) == set(RUNS)
    assert frame.schema["day"] == pl.Date and frame.schema["ax_win"] == pl.Array(pl.Float32, 71)
    parts = sorted(p.relative_to(lake).as_posix() for p in (lake / TABLE).rglob("*.parquet"))
    assert len(parts) == len(RUNS) and all(p.endswith("/part-0.parquet") for p in parts)
    assert not list((lake / TABLE).rglob("*.tmp"))
    usable = frame.filter(pl.col("usable"))
    assert usable.height > 0.8 * frame.height
    assert usable.select(*FLAG_COLUMNS).sum_horizontal().sum() == 0
    assert usable["fz_n"].null_count() == 0 and usable["ax_win"].null_count() == 0
    assert (usable["fz_n"] > 1000).all()  # lake signs: Fz > 0 under load


def test_revolutions_are_visible_through_sql(lake: Path) -> None:
    from tirelake.cli.query import run_query

    result = run_query(
        "SELECT run, count(*) AS n, sum(usable::INT) AS ok FROM revolutions GROUP BY run", lake
    )
    assert result is not None and set(result["run"]) == set(RUNS)
    assert result["n"].sum() == scan_table(lake, TABLE).collect().height


def test_unchanged_runs_are_skipped_and_changed_knobs_redo_them(lake: Path) -> None:
    from tirelake.steps.featurize import featurize_campaign, lake_campaigns

    (name,) = lake_campaigns(lake)
    before = {p: p.stat().st_mtime_ns for p in (lake / TABLE).rglob("*.parquet")}
    again = featurize_campaign(lake, name, FeatureParams())
    assert again.actions()["skipped"] == len(RUNS)
    assert {p: p.stat().st_mtime_ns for p in (lake / TABLE).rglob("*.parquet")} == before
    assert again.usable == scan_table(lake, TABLE).collect()["usable"].sum()
    changed = featurize_campaign(lake, name, FeatureParams(cutoff_hz=500.0))
    assert changed.actions()["featurized"] == len(RUNS)
    featurize_campaign(lake, name, FeatureParams())  # back to the defaults for the other tests


def test_partitions_of_runs_no_longer_in_the_lake_are_removed(lake: Path) -> None:
    from tirelake.steps.featurize import featurize_campaign, lake_campaigns

    (name,) = lake_campaigns(lake)
    ghost = lake / TABLE / f"campaign={name}" / "day=2019-06-10" / "run=gone"
    ghost.mkdir(parents=True)
    first = next((lake / TABLE).rglob("part-0.parquet"))
    (ghost / "part-0.parquet").write_bytes(first.read_bytes())
    summary = featurize_campaign(lake, name, FeatureParams())
    assert summary.actions()["removed"] == 1 and not ghost.exists()


def test_a_damaged_signals_part_fails_its_run_by_name(lake: Path, tmp_path: Path) -> None:
    """Issue 20: featurize said "internal error ComputeError" with no file for a truncated part."""
    import shutil

    from tirelake.steps.featurize import featurize_campaign, lake_campaigns

    copy = Path(shutil.copytree(lake, tmp_path / "lake"))
    part = next(copy.glob(f"signals/*/*/run={RUNS[0]}/part-0.parquet"))
    part.write_bytes(part.read_bytes()[:200])
    (name,) = lake_campaigns(copy)
    summary = featurize_campaign(copy, name, FeatureParams(), force=True)
    by_run = {r.run: r for r in summary.results}
    failed = by_run[RUNS[0]]
    assert failed.action == "failed" and not failed.internal
    assert str(part.relative_to(copy)) in failed.reason and "tirelake verify" in failed.reason
    assert all(by_run[r].action == "featurized" for r in RUNS[1:])


def test_featurize_writes_nothing_in_a_fresh_home(lake: Path, tmp_path: Path) -> None:
    """Issue 20: featurize created ``~/.prefect`` — outside the project and the folders it was given."""
    import os
    import shutil
    import subprocess
    import sys

    copy = Path(shutil.copytree(lake, tmp_path / "lake"))
    home, project = tmp_path / "home", tmp_path / "project"
    home.mkdir()
    project.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(HOME=str(home), TIRELAKE_ROOT=str(project))
    proc = subprocess.run(
        [sys.executable, "-m", "tirelake.cli", "featurize", "--lake", str(copy), "--force"],
        env=env, capture_output=True, text=True, check=False, cwd=project,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert list(home.iterdir()) == []


def _cli() -> typer.Typer:
    from tirelake.cli import featurize

    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    featurize.register(app)
    return app


def test_cli_featurize_prints_what_was_flagged_and_why(lake: Path) -> None:
    result = CliRunner().invoke(_cli(), ["featurize", "--lake", str(lake), "--force"])
    assert result.exit_code == 0, result.output
    assert "revolutions" in result.output and "usable" in result.output
    assert "flag_incomplete" in result.output
    bad = CliRunner().invoke(_cli(), ["featurize", "--lake", str(lake), "--campaign", "nope"])
    assert bad.exit_code == 2 and "nope" in bad.output


def test_cli_plot_window_draws_figure_6(lake: Path, tmp_path: Path) -> None:
    out = tmp_path / "fig6.png"
    result = CliRunner().invoke(_cli(), ["plot-window", RUNS[0], "--lake", str(lake), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    missing = CliRunner().invoke(
        _cli(), ["plot-window", RUNS[0], "--lake", str(lake), "--revolution", "9999"]
    )
    assert missing.exit_code == 2 and "no revolution 9999" in missing.output


@pytest.mark.slow
def test_the_prefect_flow_publishes_the_flag_counts(lake: Path) -> None:
    from prefect.artifacts import Artifact
    from prefect.testing.utilities import prefect_test_harness

    from tirelake.flows.featurize import FLAGS_KEY, build_features

    with prefect_test_harness(server_startup_timeout=60):
        result = build_features(lake=str(lake))
        (campaign,) = result["campaigns"]
        assert campaign["actions"]["skipped"] == len(RUNS)
        artifact = Artifact.get(FLAGS_KEY)
        assert artifact is not None and "flag_incomplete" in str(artifact.data)
