"""The served pipeline: a real Prefect server, the serving process and the MLflow UI (flows.services),
then ``prefect deployment run 'tire-force-pipeline/local' -p campaign=<smoke> --watch`` as a lab engineer
types it; afterwards the lake, the MLflow runs and the flow run's artifacts are checked, and every
process started is stopped by its process id, even when the test fails.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import psutil
import pytest
import yaml

from tirelake.flows import services

REPO = Path(__file__).resolve().parents[2]
FORCES = ["Fx", "Fy", "Fz"]
METHODS = ["nn", "physics"]


# ------------------------------------------------------------------------------------- fast


def test_commands_bind_loopback_and_switch_telemetry_off(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    s = services.settings(tmp_path, prefect_port=4321, mlflow_port=5321)
    assert s.tracking_uri == f"sqlite:///{tmp_path / 'mlflow.db'}"
    for name in services.SERVICES:
        line = services.command(s, name)
        if name != "serve":
            assert line[line.index("--host") + 1] == "127.0.0.1"
    assert "--analytics-off" in services.command(s, "prefect")
    mlflow = services.command(s, "mlflow")
    assert mlflow[mlflow.index("--backend-store-uri") + 1] == s.tracking_uri
    assert mlflow[mlflow.index("--default-artifact-root") + 1] == str(tmp_path / "mlruns")
    env = services.service_env(s)
    assert env["DO_NOT_TRACK"] == "true" and env["MLFLOW_DISABLE_TELEMETRY"] == "true"
    assert env["PREFECT_SERVER_ANALYTICS_ENABLED"] == "false" and env["DVC_NO_ANALYTICS"] == "1"
    assert env["PREFECT_HOME"] == str(tmp_path / ".prefect")
    assert env["PREFECT_API_URL"] == "http://127.0.0.1:4321/api"
    assert env["PREFECT_SERVER_DATABASE_CONNECTION_URL"].startswith("sqlite+aiosqlite:///")
    assert env["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] == "false"  # no job runner beside the UI
    assert env["TIRELAKE_ROOT"] == str(tmp_path) and env["MLFLOW_TRACKING_URI"] == s.tracking_uri
    assert "127.0.0.1" in env["NO_PROXY"]
    text = services.write_env_file(s).read_text()
    assert "export PREFECT_API_URL=http://127.0.0.1:4321/api" in text
    monkeypatch.setenv("TIRELAKE_PREFECT_PORT", "4400")
    assert services.settings(tmp_path).prefect_port == 4400
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://mlflow.lab:5000")
    remote = services.settings(tmp_path)
    assert not remote.mlflow_local and services.wanted(remote) == ["prefect", "serve"]


def test_stop_stops_only_the_process_its_pid_file_names(tmp_path: Path) -> None:
    s = services.settings(tmp_path)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        created = psutil.Process(sleeper.pid).create_time()
        # A pid file whose pid now belongs to another process (another creation time): not ours.
        stale = services.Record("mlflow", sleeper.pid, created - 1000, "", "", [], "")
        services._write_record(s, stale)
        assert services.stop(s, echo=lambda _: None) == []
        assert sleeper.poll() is None and services.read_record(s, "mlflow") is None
        services._write_record(s, services.Record("mlflow", sleeper.pid, created, "", "", [], ""))
        assert [st.running for st in services.status(s, ["mlflow"])] == [True]
        assert services.stop(s, echo=lambda _: None) == ["mlflow"]
        assert sleeper.wait(timeout=10) is not None
    finally:
        if sleeper.poll() is None:
            sleeper.kill()
            sleeper.wait()


def test_status_probes_the_port_a_service_was_started_on(tmp_path: Path) -> None:
    """Issue 20: `tirelake status` probed 5000 (4200) even when serve had started MLflow elsewhere."""
    import http.server
    import threading

    class Health(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # the http.server API
            body = b"OK" if self.path == "/health" else b""
            self.send_response(200 if body else 404)
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = http.server.HTTPServer(("127.0.0.1", 0), Health)
    port = server.server_address[1]
    threading.Thread(target=server.serve_forever, daemon=True).start()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        s = services.settings(tmp_path)  # the default port, not the one started on
        assert s.mlflow_port != port
        created = psutil.Process(sleeper.pid).create_time()
        record = services.Record("mlflow", sleeper.pid, created, f"http://127.0.0.1:{port}", "", [], "")
        services._write_record(s, record)
        (state,) = services.status(s, ["mlflow"])
        assert state.running and state.healthy and state.url == f"http://127.0.0.1:{port}"
    finally:
        server.shutdown()
        sleeper.kill()
        sleeper.wait()


def test_a_taken_port_is_named_and_nothing_starts(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        s = services.settings(tmp_path, prefect_port=port, timeout_s=5)
        with pytest.raises(services.BadInputError, match=rf"port {port} on 127.0.0.1 is taken"):
            services.start(s, ["prefect"], echo=lambda _: None)
    assert services.read_record(s, "prefect") is None


# ------------------------------------------------------------------------------------- slow


@pytest.fixture
def served(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cheap_project, serving):
    """The three services of a temporary project on free ports; stopped by pid afterwards, always."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    root = cheap_project(tmp_path / "project", FORCES, METHODS)
    with serving(root) as s:
        yield s


def _api(s: services.Settings, path: str, body: dict) -> list[dict]:
    request = urllib.request.Request(
        f"{s.api_url}{path}", data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}
    )
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    with opener.open(request, timeout=30) as response:
        return json.loads(response.read())


@pytest.mark.slow
def test_the_served_pipeline_from_prefect_deployment_run(
    served: services.Settings, smoke_dir: Path, deployment_runs, process_gone
) -> None:
    from mlflow.tracking import MlflowClient

    from tirelake.flows.pipeline import NRMS_VIEW
    from tirelake.lake.scan import scan_table

    s = served
    assert all(st.running and st.healthy for st in services.status(s))
    assert (s.home / "prefect.db").is_file() and (s.run_dir / "serve.pid").is_file()
    assert {p.name for p in s.log_dir.iterdir()} == {"prefect.log", "serve.log", "mlflow.log"}

    # The run a lab engineer starts, and beside it three with a wrong parameter each.
    missing = s.root / "no-such-campaign"
    (code, output), *wrong = deployment_runs(
        s,
        [f"campaign={smoke_dir}"],
        [f"campaign={missing}"],
        [f"campaign={smoke_dir}", "methods=nn,svm"],
        [f"campaign={smoke_dir}", "task_runner=tcp://127.0.0.1:9"],
    )
    assert code == 0, output[-4000:]
    assert "Flow run finished successfully in 'Completed'" in output
    # --watch shows the training's progress (logged to the run it watches, not only to subflows):
    # at least each pair's last line, every pair
    done = set(re.findall(r"train (F[xyz]-\w+): fits (\d+) of \2, \d+:\d\d elapsed", output))
    assert {pair for pair, _ in done} == {f"{f}-{m}" for f in FORCES for m in METHODS}, output[-4000:]
    flow_run_id = re.search(r"UUID: ([0-9a-f-]{36})", output).group(1)

    # The lake: runs and revolutions of the campaign, in the flows' own lake (params.yaml flows.lake),
    # and nothing in the lake, models and reports the DVC pipeline versions.
    from tirelake.config import load_params

    campaign = yaml.safe_load((smoke_dir / "campaign.yaml").read_text())["campaign_id"]
    area = load_params(s.root)["flows"]
    lake = s.root / area["lake"]
    assert not (s.root / "data" / "lake").exists() and not (s.root / "models").exists()
    assert (s.root / area["models"] / campaign / "Fz-nn" / "metrics.json").is_file()
    runs = scan_table(lake, "runs", campaign=campaign).collect()
    assert runs.height == len(list(smoke_dir.glob("*/*.tdms")))
    assert set(runs["status"]) <= {"ingested", "unlabelled"} and (runs["status"] == "ingested").sum() > 40
    revolutions = scan_table(lake, "revolutions", campaign=campaign).collect()
    assert revolutions.height > 1000 and revolutions["usable"].sum() > 1000

    # MLflow: one parent for this flow run, a child per (force, method) with the NRMS metrics.
    client = MlflowClient(s.tracking_uri, registry_uri=s.tracking_uri)
    experiment = client.get_experiment_by_name(f"tirelake/{campaign}")
    assert experiment is not None and f"mlflow.sharedViewState.{NRMS_VIEW}" in experiment.tags
    found = client.search_runs([experiment.experiment_id], max_results=200)
    parents = [
        r
        for r in found
        if r.data.tags.get("prefect_flow_run") == flow_run_id and not r.data.tags.get("mlflow.parentRunId")
    ]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    children = [r for r in found if r.data.tags.get("mlflow.parentRunId") == parents[0].info.run_id]
    assert {r.info.run_name for r in children} == {f"{f}-{m}" for f in FORCES for m in METHODS}
    for run in children:
        assert {
            "test_nrms",
            "kfold.nrms_mean",
            "grouped.nrms_mean",
            "lodo.nrms_mean",
        } <= run.data.metrics.keys()
        assert 0 < run.data.metrics["test_nrms"] < 100
    for name in ("tire-fx", "tire-fy", "tire-fz"):
        assert client.get_model_version_by_alias(name, "champion").run_id in {r.info.run_id for r in children}

    # The flow run's artifacts, through the Prefect API.
    artifacts = _api(s, "/artifacts/filter", {"artifacts": {"flow_run_id": {"any_": [flow_run_id]}}})
    by_key = {a["key"]: a for a in artifacts}
    assert {"pipeline-progress", "ingest-summary", "nrms-table", "mlflow-nrms-view"} <= by_key.keys()
    assert (
        by_key["pipeline-progress"]["type"] == "progress"
        and float(by_key["pipeline-progress"]["data"]) == 100
    )
    table = by_key["ingest-summary"]
    rows = table["data"] if isinstance(table["data"], list) else json.loads(table["data"])
    assert (
        table["type"] == "table"
        and len(rows) >= runs.height
        and {"run", "action", "reason"} <= rows[0].keys()
    )
    nrms = by_key["nrms-table"]
    assert nrms["type"] == "markdown" and "NRMS" in nrms["data"] and "| Fz |" in nrms["data"]
    assert s.mlflow_url in by_key["mlflow-nrms-view"]["data"]
    assert (s.root / area["reports"] / campaign / "nrms_table.md").is_file()
    subflows = _api(s, "/flow_runs/filter", {"flow_runs": {"parent_flow_run_id": {"any_": [flow_run_id]}}})
    assert len(subflows) == 3

    # A wrong parameter fails the run before any work, and --watch shows why.
    expected = [
        f"the campaign folder {missing} does not exist",
        "unknown method 'svm': choose from nn, rf, rnn, gbm, physics",
        "the Dask scheduler at tcp://127.0.0.1:9 does not answer",
    ]
    for (bad_code, bad_output), message in zip(wrong, expected, strict=True):
        said = " ".join(bad_output.split())
        assert bad_code == 1 and "Flow run finished in state 'Failed'" in said, bad_output[-3000:]
        assert message in said, bad_output[-3000:]
    assert not missing.exists()

    # `tirelake stop` stops exactly the recorded processes (the fixture checks they are gone).
    import typer
    from typer.testing import CliRunner

    from tirelake.cli import serve as serve_cli

    app = typer.Typer()
    serve_cli.register(app)
    pids = {n: services.read_record(s, n).pid for n in services.SERVICES}
    children = [c.pid for pid in pids.values() for c in psutil.Process(pid).children(recursive=True)]
    result = CliRunner().invoke(app, ["stop", "--project", str(s.root)])
    assert result.exit_code == 0, result.output
    assert all(f"{n}: stopped (pid {pid}" in result.output for n, pid in pids.items()), result.output
    assert all(process_gone(pid) for pid in [*pids.values(), *children])
    assert not list(s.run_dir.glob("*.pid"))
