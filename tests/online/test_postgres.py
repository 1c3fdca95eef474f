"""The lab deployment for real: MLflow's tracking server on PostgreSQL (docs/serve.md, issue 20 item 6).

A real PostgreSQL server (Debian's ``postgresql`` package; CI installs it) is initialised in a
temporary folder and started on 127.0.0.1, and a real ``mlflow server`` on it, exactly as
docs/serve.md tells a lab to run them. A training session logs to the server and registers its
champions, the registry's champion loads from it, and ``tirelake estimate-forces`` reads it. Both
servers are stopped by the test, by their process ids. Skipped, saying so, where PostgreSQL is
not installed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

from tirelake.flows.services import free_port

pytestmark = pytest.mark.slow


def _pg_bin() -> Path | None:
    found = shutil.which("pg_ctl")
    if found:
        return Path(found).resolve().parent
    versions = sorted(Path("/usr/lib/postgresql").glob("*/bin/pg_ctl"))
    return versions[-1].parent if versions else None


PG_BIN = _pg_bin()


def _as_postgres(cmd: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: drop to the package's ``postgres`` user there."""
    return ["runuser", "-u", "postgres", "--", *cmd] if os.geteuid() == 0 else cmd


@pytest.fixture(scope="module")
def postgres():
    if PG_BIN is None:
        pytest.skip("PostgreSQL is not installed (CI does: apt-get install -y postgresql)")
    # not under pytest's folder: that one is private to root, and the server runs as postgres
    root = Path(tempfile.mkdtemp(prefix="tirelake-postgres-"))
    data = root / "data"
    data.mkdir()
    if os.geteuid() == 0:
        shutil.chown(root, "postgres")
        shutil.chown(data, "postgres")
    port = free_port()
    subprocess.run(
        _as_postgres([str(PG_BIN / "initdb"), "-D", str(data), "-A", "trust", "-U", "tirelake"]),
        check=True, capture_output=True,
    )  # fmt: skip
    subprocess.run(
        _as_postgres([
            str(PG_BIN / "pg_ctl"), "-D", str(data), "-l", str(data / "server.log"), "-w", "start",
            "-o", f"-p {port} -h 127.0.0.1 -k {data}",
        ]),
        check=True, capture_output=True,
    )  # fmt: skip
    pid = int((data / "postmaster.pid").read_text().splitlines()[0])
    try:
        subprocess.run(
            [str(PG_BIN / "createdb"), "-h", "127.0.0.1", "-p", str(port), "-U", "tirelake", "mlflow"],
            check=True, capture_output=True,
        )  # fmt: skip
        yield f"postgresql+psycopg2://tirelake@127.0.0.1:{port}/mlflow"
    finally:
        os.kill(pid, 15)  # the postmaster, by its process id: a fast shutdown
        for _ in range(100):
            if not Path(f"/proc/{pid}").exists():
                break
            time.sleep(0.1)
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def tracking_server(postgres: str, tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("mlflow-server")
    port = free_port()
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false", "NO_PROXY": "127.0.0.1"}
    env.pop("MLFLOW_TRACKING_URI", None)
    log = open(root / "server.log", "wb")  # noqa: SIM115 (closed below)
    server = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", postgres,
         "--artifacts-destination", str(root / "artifacts"), "--serve-artifacts",
         "--host", "127.0.0.1", "--port", str(port), "--workers", "1"],
        env=env, stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        for _ in range(240):
            try:
                with opener.open(f"{url}/health", timeout=2) as answer:
                    if answer.read().strip() == b"OK":
                        break
            except OSError:
                pass
            assert server.poll() is None, (root / "server.log").read_text()[-2000:]
            time.sleep(0.5)
        else:
            raise AssertionError("mlflow server did not answer: " + (root / "server.log").read_text()[-2000:])
        yield url
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        log.close()


def test_training_logs_to_the_postgres_server_and_estimate_reads_its_champions(
    tracking_server: str, smoke_lake: Path, raw_runs, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    import typer
    from mlflow.tracking import MlflowClient
    from typer.testing import CliRunner

    from tirelake.cli import estimate as estimate_cli
    from tirelake.config import load_params
    from tirelake.model_store import load_models
    from tirelake.models.dataset import FORCES
    from tirelake.steps.train import train_force_method

    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracking_server)
    monkeypatch.setenv("TIRELAKE_ROOT", str(tmp_path))
    params = load_params(Path(__file__).resolve().parents[2])
    train = {**params["train"], "protocols": ["paper"], "nn": {"max_epochs": 400, "patience": 100}}
    for force in FORCES:
        result = train_force_method(
            smoke_lake, force, "nn", params={**params, "train": train}, out_root=tmp_path / "models"
        )
        assert result.champion is not None
    client = MlflowClient(tracking_server, registry_uri=tracking_server)
    for force in ("fx", "fy", "fz"):
        version = client.get_model_version_by_alias(f"tire-{force}", "champion")
        run = client.get_run(version.run_id)
        assert run.data.metrics  # the session's metrics are in PostgreSQL, not a local file
    assert not (tmp_path / "mlflow.db").exists()
    models = load_models()
    assert [m.force for m in models.models] == list(FORCES)
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    estimate_cli.register(app)
    run = raw_runs("d1_fr_v090_step")
    out = tmp_path / "estimates.parquet"
    answer = CliRunner().invoke(
        app, ["estimate-forces", str(run.tdms), "--dat", str(run.dat), "--out", str(out), "--no-plot"]
    )
    assert answer.exit_code == 0, answer.output
    assert out.is_file() and "usable" in answer.output
