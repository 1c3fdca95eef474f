"""The lake on S3-compatible object storage, against a real S3 server (moto's, on 127.0.0.1).

The smoke campaign goes into an ``s3://`` lake and into a local one; everything downstream must
not tell them apart: the same tables and rows, the same bytes in every part, the same training
input and its hash, the same answers to ``tirelake query``.
"""

from __future__ import annotations

import hashlib
import json
import socket
import time
from pathlib import Path

import polars as pl
import pytest
import typer
from typer.testing import CliRunner

from tirelake.config import DEFAULTS
from tirelake.errors import BadInputError
from tirelake.features.params import FeatureParams
from tirelake.lake.location import S3Lake, as_lake, resolve_lake

REV_POINTS = 71


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _cli() -> typer.Typer:
    """The console script's sub-commands the tests call (as tests/ingest/test_cli.py builds it)."""
    from tirelake.cli import featurize, ingest, query

    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    for module in (ingest, featurize, query):
        module.register(app)
    return app


def _feature_params() -> FeatureParams:
    return FeatureParams.from_mapping(DEFAULTS["featurize"])


def _objects(lake: S3Lake) -> dict[str, str]:
    """Every object of the lake but its locks, with its ETag (changes whenever it is rewritten)."""
    client = lake.client()
    out = {}
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=lake.bucket, Prefix=lake.key("")):
        for item in page.get("Contents", ()):
            if "/.locks/" not in f"/{item['Key']}":
                out[lake.relative(item["Key"])] = item["ETag"]
    return out


def _object_sha(lake: S3Lake, key: str) -> str:
    body = lake.client().get_object(Bucket=lake.bucket, Key=lake.key(key))["Body"].read()
    return hashlib.sha256(body).hexdigest()


def _local_files(lake: Path) -> dict[str, str]:
    return {
        str(p.relative_to(lake)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(lake.rglob("*"))
        if p.is_file() and not p.relative_to(lake).parts[0].startswith(".")
    }


@pytest.fixture(scope="module")
def s3_lake(s3_bucket: str, smoke_dir: Path) -> S3Lake:
    """The smoke campaign ingested and featurized into s3://<fresh bucket>/lake."""
    from tirelake.steps.featurize import featurize_campaign
    from tirelake.steps.ingest import ingest_campaign

    lake = resolve_lake(f"s3://{s3_bucket}/lake")
    assert isinstance(lake, S3Lake)
    summary = ingest_campaign(smoke_dir, lake)
    assert summary.exit_code == 0
    features = featurize_campaign(lake, summary.campaign_id, _feature_params())
    assert features.exit_code == 0
    return lake


def test_a_lake_string_becomes_a_path_or_an_s3_lake(tmp_path: Path) -> None:
    assert resolve_lake("data/lake", tmp_path) == tmp_path / "data/lake"
    assert as_lake(tmp_path) == tmp_path
    lake = as_lake("s3://bucket-1/a/lake/")
    assert isinstance(lake, S3Lake) and (lake.bucket, lake.prefix) == ("bucket-1", "a/lake")
    assert str(lake) == "s3://bucket-1/a/lake" and lake.url_of("runs") == "s3://bucket-1/a/lake/runs"
    with pytest.raises(BadInputError, match=r"is not s3://bucket/prefix"):
        as_lake("s3://Bad_Bucket/x")
    with pytest.raises(BadInputError, match=r"the lake 'gs://b/l' is a URL tirelake cannot use"):
        as_lake("gs://b/l")


def test_ingest_and_featurize_on_s3_equal_a_local_lake(s3_lake: S3Lake, smoke_lake: Path) -> None:
    from tirelake.lake.scan import scan_table

    local = _local_files(smoke_lake)
    remote = _objects(s3_lake)
    assert sorted(remote) == sorted(local)  # the same partitions, no temporary or marker objects
    assert {key: _object_sha(s3_lake, key) for key in remote} == local  # the same bytes
    for table in ("campaigns", "runs", "signals", "forces", "revolutions"):
        a = scan_table(s3_lake, table).collect()
        b = scan_table(smoke_lake, table).collect()
        keys = [c for c in ("campaign", "day", "run") if c in a.columns]
        order = [*keys, *(c for c in ("sample", "t_s", "revolution") if c in a.columns)]
        assert a.sort(order).equals(b.sort(order)), table
        assert a.height > 0


def test_training_reads_the_s3_lake_like_a_local_one(
    s3_lake: S3Lake, smoke_lake: Path, tmp_path: Path
) -> None:
    from tirelake.steps.train import revolutions_for, train_force_method

    remote, campaign, remote_hash = revolutions_for(s3_lake, None, REV_POINTS)
    local, _, local_hash = revolutions_for(smoke_lake, None, REV_POINTS)
    order = ["day", "run", "revolution"]
    assert remote.sort(order).equals(local.sort(order))
    assert remote_hash == local_hash  # the MLflow session key does not depend on where the lake is
    result = train_force_method(
        s3_lake, "Fz", "physics", campaign=campaign, out_root=tmp_path, params=DEFAULTS, track=False
    )
    metrics = json.loads((tmp_path / "Fz-physics" / "metrics.json").read_text())
    assert metrics["data_size"] == result.summary["data_size"] > 0


def test_query_on_s3(s3_lake: S3Lake, smoke_lake: Path) -> None:
    app = _cli()
    runner = CliRunner()
    sql = (
        "SELECT r.day, r.run, r.status, count(v.revolution) AS revolutions FROM runs AS r "
        "LEFT JOIN revolutions AS v USING (campaign, day, run) GROUP BY ALL ORDER BY r.day, r.run"
    )
    answers = []
    for lake in (str(s3_lake), str(smoke_lake)):
        result = runner.invoke(app, ["query", sql, "--lake", lake, "--format", "json"])
        assert result.exit_code == 0, result.output
        answers.append(json.loads(result.output))
    assert answers[0] == answers[1] and len(answers[0]) > 0
    count = "SELECT count(*) AS n FROM signals"
    counted = runner.invoke(app, ["query", count, "--lake", str(s3_lake), "-f", "csv"])
    assert counted.exit_code == 0 and int(counted.output.splitlines()[1]) > 0


def test_reingest_and_refeaturize_change_nothing(s3_lake: S3Lake, smoke_dir: Path) -> None:
    from tirelake.steps.featurize import featurize_campaign
    from tirelake.steps.ingest import ingest_campaign

    before = _objects(s3_lake)
    summary = ingest_campaign(smoke_dir, s3_lake)
    assert set(summary.counts()) and summary.counts()["skipped"] == len(summary.outcomes)
    features = featurize_campaign(s3_lake, summary.campaign_id, _feature_params())
    assert features.actions()["featurized"] == 0 and features.actions()["skipped"] > 0
    assert _objects(s3_lake) == before  # not one object rewritten


def test_an_interrupted_ingest_is_repaired(s3_lake: S3Lake, smoke_dir: Path) -> None:
    """A run whose commit record is gone (killed between data and commit) is invisible, then redone."""
    from tirelake.lake import store
    from tirelake.lake.scan import scan_table
    from tirelake.steps.ingest import ingest_campaign

    runs = scan_table(s3_lake, "runs").filter(pl.col("status") == "ingested").collect()
    keys = {k: runs[0, k] for k in ("campaign", "day", "run")}
    assert store.remove_part(s3_lake, "runs", keys)
    hidden = scan_table(s3_lake, "signals", runs=keys["run"]).collect()
    assert hidden.height == 0  # uncommitted data is invisible
    summary = ingest_campaign(smoke_dir, s3_lake)
    assert summary.counts()["ingested"] == 1
    assert scan_table(s3_lake, "signals", runs=keys["run"]).collect().height > 0


def test_an_unreachable_endpoint_a_missing_bucket_and_bad_credentials_are_named(
    s3_lake: S3Lake, smoke_dir: Path, monkeypatch: pytest.MonkeyPatch, aws_env, guarded_moto: str
) -> None:
    app = _cli()
    from tirelake.steps.ingest import ingest_campaign

    before = _objects(s3_lake)
    runner = CliRunner()
    endpoint = s3_lake.endpoint()

    dead = f"http://127.0.0.1:{_free_port()}"
    monkeypatch.setenv("AWS_ENDPOINT_URL", dead)
    started = time.monotonic()
    with pytest.raises(BadInputError, match=rf"the lake {s3_lake.url} \(endpoint {dead}\).*does not answer"):
        ingest_campaign(smoke_dir, s3_lake)
    assert time.monotonic() - started < 20
    result = runner.invoke(app, ["query", "SELECT 1", "--lake", s3_lake.url])
    assert result.exit_code == 2 and "does not answer" in result.output

    monkeypatch.setenv("AWS_ENDPOINT_URL", endpoint)
    missing = f"s3://no-such-bucket-{s3_lake.bucket}/lake"
    with pytest.raises(BadInputError, match=r"the bucket 'no-such-bucket-.*' does not exist"):
        ingest_campaign(smoke_dir, missing)
    result = runner.invoke(app, ["ingest", str(smoke_dir), "--lake", missing])
    assert result.exit_code == 2 and "does not exist" in result.output
    result = runner.invoke(app, ["featurize", "--lake", missing])
    assert result.exit_code == 2 and "does not exist" in result.output

    # a server that checks credentials: moto with authentication on from the first request
    aws_env(monkeypatch, guarded_moto, key="AKIA-NOT-A-KEY")
    with pytest.raises(BadInputError, match=r"refuses these credentials \((InvalidAccessKeyId|HTTP 403)"):
        ingest_campaign(smoke_dir, f"s3://{s3_lake.bucket}/lake")

    monkeypatch.undo()
    assert _objects(s3_lake) == before  # nothing stored was touched


def test_the_campaign_lock_is_a_lease_object(s3_lake: S3Lake, smoke_dir: Path) -> None:
    from tirelake.lake.lease import LeaseLostError, campaign_lease, lock_key
    from tirelake.lake.store import LakeBusyError, campaign_lock
    from tirelake.steps.ingest import open_session

    campaign = "sim-smoke"
    client, key = s3_lake.client(), s3_lake.key(*lock_key(campaign))
    with campaign_lock(s3_lake, campaign):
        holder = json.loads(client.get_object(Bucket=s3_lake.bucket, Key=key)["Body"].read())
        assert holder["campaign"] == campaign and holder["pid"] > 0
        busy = r"another ingest of campaign sim-smoke .* is running \(held by"
        with pytest.raises(LakeBusyError, match=busy), campaign_lock(s3_lake, campaign):
            pass
        with campaign_lock(s3_lake, "another-campaign"):  # other campaigns are not blocked
            pass
    assert "Contents" not in client.list_objects_v2(Bucket=s3_lake.bucket, Prefix=key)  # released

    # an ingest of the campaign is refused while another one holds it
    session = open_session(smoke_dir, s3_lake)
    try:
        with pytest.raises(LakeBusyError):
            open_session(smoke_dir, s3_lake)
    finally:
        session.close()

    # a lock a killed ingest left behind is taken over once its lease has run out
    stale = json.dumps({"campaign": campaign, "host": "gone", "pid": 1, "lease_seconds": 1}).encode()
    client.put_object(Bucket=s3_lake.bucket, Key=key, Body=stale)
    with pytest.raises(LakeBusyError, match=r"held by gone, pid 1"), campaign_lock(s3_lake, campaign):
        pass
    time.sleep(2.2)  # Last-Modified has one-second resolution
    with campaign_lock(s3_lake, campaign):
        pass

    # a holder whose lock was taken over while it stalled learns it, and says so
    thief = b'{"host": "thief"}'
    with pytest.raises(LeaseLostError, match=r"lost its lock"), campaign_lease(s3_lake, campaign, 0.6):
        client.put_object(Bucket=s3_lake.bucket, Key=key, Body=thief)
        time.sleep(0.5)
    assert json.loads(client.get_object(Bucket=s3_lake.bucket, Key=key)["Body"].read()) == {"host": "thief"}
    client.delete_object(Bucket=s3_lake.bucket, Key=key)


@pytest.mark.slow
def test_the_prefect_flows_take_an_s3_lake(s3_bucket: str, smoke_dir: Path, smoke_lake: Path) -> None:
    """``-p lake=s3://…``: the ingest and featurize flows write the same lake as the CLI does locally."""
    from prefect.testing.utilities import prefect_test_harness

    from tirelake.flows.featurize import build_features
    from tirelake.flows.ingest import ingest_campaign_flow

    url = f"s3://{s3_bucket}/flows"
    with prefect_test_harness(server_startup_timeout=60):
        ingested = ingest_campaign_flow(campaign=str(smoke_dir), lake=url)
        featurized = build_features(lake=url)
    assert ingested["lake"] == url and featurized["campaigns"][0]["lake"] == url
    lake = as_lake(url)
    assert isinstance(lake, S3Lake)
    local = _local_files(smoke_lake)
    assert {key: _object_sha(lake, key) for key in _objects(lake)} == local
