"""The Prefect UI in headless Chromium: a ``tire-force-pipeline`` run's page lists its three subflow
runs and its ``nrms-table`` artifact, whose page renders the report's table with the run's numbers.

Why: the pipeline's stages are subflow runs and its NRMS table is a markdown artifact so that a person
sees them on the flow run's page (flows/pipeline.py); tests/flows/test_serve.py finds them through
the API, this test in the page the UI renders.

What: a real ``prefect server start`` (tirelake.flows.services, 127.0.0.1, a free port) in a temporary
project; the pipeline runs against it in a process of its own (``PREFECT_API_URL`` in its
environment, as in a served flow run), on the smoke campaign, with the cheapest training (Fz, the
physics baseline, 3 folds) and its lake, report and MLflow store in the project.
Then, in Prefect's default UI (V2: ``/`` redirects to ``/v2/``), the flow run's page on its
"Subflow Runs" tab (``?tab=SubflowRuns``) and on its "Artifacts" tab (``?tab=Artifacts``), and the
artifact page the ``nrms-table`` card links to.

Not the V1 UI (``/runs/flow-run/<id>``, the link Prefect logs as "View at"): on a fresh load it resets
``?tab=`` to Logs (its run tabs are hidden until the run is fetched, and a hidden tab falls back to the
first), and it shows the subflows only in its run graph, a canvas, with nothing in the DOM to check.
Chromium is driven from its command line (headless.py); the screenshots and DOMs are kept in
``reports/test-artifacts/browser/prefect-*``. The server and the pipeline's process are stopped by
their pids afterwards.
"""

from __future__ import annotations

import html
import json
import os
import re
import subprocess
import sys
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest

from tirelake.flows import services

from .headless import dom, needs_chromium, page, reap

pytestmark = [pytest.mark.slow, needs_chromium]
SUBFLOWS = ("ingest-campaign", "build-features", "train-models")  # the stage flows, as they run alone too


@dataclass(frozen=True)
class PipelineRun:
    s: services.Settings
    flow_run: object  # prefect.client.schemas.objects.FlowRun
    subflows: dict[str, object]  # flow name -> its subflow run
    artifacts: dict[str, object]  # key -> the artifact of the pipeline's own flow run
    result: dict

    @property
    def url(self) -> str:
        return f"{self.s.prefect_url}/v2/runs/flow-run/{self.flow_run.id}"


def _read_run(flow_run_id) -> tuple[object, dict[str, object], dict[str, object]]:
    """The flow run, its subflow runs by flow name and its artifacts by key, through the API."""
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import (
        ArtifactFilter,
        ArtifactFilterFlowRunId,
        FlowRunFilter,
        FlowRunFilterParentFlowRunId,
    )

    with get_client(sync_client=True) as client:
        flow_run = client.read_flow_run(flow_run_id)
        children = client.read_flow_runs(
            flow_run_filter=FlowRunFilter(parent_flow_run_id=FlowRunFilterParentFlowRunId(any_=[flow_run_id]))
        )
        subflows = {client.read_flow(run.flow_id).name: run for run in children}
        artifacts = client.read_artifacts(
            artifact_filter=ArtifactFilter(flow_run_id=ArtifactFilterFlowRunId(any_=[flow_run_id]))
        )
    return flow_run, subflows, {a.key: a for a in artifacts}


# The pipeline as a process of its own, as the serving process starts a flow run: Prefect reads
# PREFECT_API_URL from its environment (in this process a setting would not reach the threads that
# log the training's progress, and Prefect would start a temporary server for them).
RUN_PIPELINE = """
import json, sys
from tirelake.config import quiet_telemetry
quiet_telemetry()
from tirelake.flows.pipeline import tire_force_pipeline
state = tire_force_pipeline(**json.loads(sys.argv[1]), return_state=True)
done = {"flow_run_id": str(state.state_details.flow_run_id), "message": state.message}
if state.is_completed():
    done["result"] = state.result()
open(sys.argv[2], "w").write(json.dumps(done, default=str))
"""


@pytest.fixture(scope="module")
def run(smoke_dir: Path, tmp_path_factory: pytest.TempPathFactory, cheap_project):
    """The Prefect server of a temporary project, and one pipeline run on it (Fz, physics)."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    root = cheap_project(tmp_path_factory.mktemp("prefect-ui") / "project", ["Fz"], ["physics"])
    s = services.settings(root, prefect_port=services.free_port(), timeout_s=240)
    parameters = {
        "campaign": str(smoke_dir),
        "lake": str(root / "lake"),
        "forces": "Fz",
        "methods": "physics",
        "report_out": str(root / "report"),
    }
    env = {**os.environ, **services.client_env(s)}
    env.pop("TIRELAKE_MLFLOW_UI_URL", None)  # no MLflow UI: no link artifact
    out, log = root / "pipeline.json", root / "pipeline.log"
    try:
        services.start(s, ["prefect"], echo=lambda _: None)
        with log.open("w", encoding="utf-8") as sink:
            proc = subprocess.Popen(
                [sys.executable, "-c", RUN_PIPELINE, json.dumps(parameters), str(out)],
                cwd=root,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=sink,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
            try:
                proc.wait(timeout=900)
            finally:
                reap(proc)
        tail = log.read_text(encoding="utf-8", errors="replace")[-4000:]
        assert proc.returncode == 0 and out.is_file(), tail
        done = json.loads(out.read_text(encoding="utf-8"))
        assert "result" in done, (done["message"], tail)
        with temporary_settings({PREFECT_API_URL: s.api_url}):
            flow_run, subflows, artifacts = _read_run(done["flow_run_id"])
        yield PipelineRun(s, flow_run, subflows, artifacts, done["result"])
    finally:
        record = services.read_record(s, "prefect")
        services.stop(s, ["prefect"], echo=lambda _: None)
        assert record is None or record.process() is None


def test_prefect_serves_the_v2_ui_by_default(run: PipelineRun) -> None:
    """The URLs below are V2's: if Prefect's default UI changes, this says so first."""
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    with opener.open(f"{run.s.prefect_url}/ui-settings", timeout=30) as response:
        ui = json.loads(response.read())
    assert ui["default_ui"] == "v2" and ui["v2_base_url"] == "/v2", ui


def test_the_flow_run_page_lists_its_subflow_runs(run: PipelineRun) -> None:
    assert set(run.subflows) == set(SUBFLOWS), run.subflows
    rows = {flow: f"{flow} / {sub.name}" for flow, sub in run.subflows.items()}
    text = page(f"{run.url}?tab=SubflowRuns", "prefect-flow-run-subflows", [*rows.values()])
    assert f"Runs {run.flow_run.name} Completed" in text  # the breadcrumb and the run's state
    assert "tire-force-pipeline" in text and "3 Subflow runs" in text
    for flow, sub in run.subflows.items():
        assert f"{rows[flow]} Completed" in text, (rows[flow], text[-2000:])
        assert f'href="/v2/runs/flow-run/{sub.id}"' in dom("prefect-flow-run-subflows")
    # newest first: the stages ran one after another
    assert [text.index(rows[flow]) for flow in reversed(SUBFLOWS)] == sorted(
        text.index(row) for row in rows.values()
    )


def test_the_flow_run_page_shows_the_nrms_artifact_and_it_renders_the_table(run: PipelineRun) -> None:
    nrms = run.artifacts["nrms-table"]
    assert nrms.type == "markdown"
    text = page(f"{run.url}?tab=Artifacts", "prefect-flow-run-artifacts", ["nrms-table"])
    assert "MARKDOWN nrms-table" in text and nrms.description in text
    assert "PROGRESS pipeline-progress" in text and "TABLE ingest-summary" in text
    # the card links to the artifact's page: follow it as a person would click it
    cards = re.findall(
        r'<a href="(/v2/artifacts/artifact/[0-9a-f-]{36})">(.*?)</a>', dom("prefect-flow-run-artifacts")
    )
    (link,) = [href for href, card in cards if ">nrms-table</h3>" in card]
    assert link == f"/v2/artifacts/artifact/{nrms.id}"

    campaign = run.result["campaign"]
    title = f"Tire-force estimators: NRMS (the paper's Table 2) — campaign {campaign}"
    text = page(f"{run.s.prefect_url}{link}", "prefect-nrms-artifact", [title, "<table>"])
    assert "Artifact: nrms-table" in text and title in text
    # the markdown rendered as a table, its Fz row with this run's numbers
    (row,) = run.result["training"]["rows"]
    header, fz = _table(dom("prefect-nrms-artifact"), "Test NRMS (%)", "Fz")
    assert fz[1].startswith("Physics baseline") and fz[1].endswith("★")  # the force's champion
    assert fz[header.index("Test NRMS (%)")] == f"{row['test_nrms']:.2f}", (fz, row)
    assert fz[header.index("Runs held out NRMS (%)")] == f"{row['grouped_nrms_mean']:.2f}", (fz, row)
    assert 0 < float(fz[header.index("Test NRMS (%)")]) < 100


def _table(document: str, column: str, force: str) -> tuple[list[str], list[str]]:
    """The header cells of the first rendered table with ``column``, and the cells of its ``force`` row."""
    for table in re.findall(r"<table>(.*?)</table>", document, flags=re.S):
        cells = [
            [
                html.unescape(re.sub(r"<[^>]+>", "", cell)).strip()
                for cell in re.findall(r"<t[hd]>(.*?)</t[hd]>", tr)
            ]
            for tr in re.findall(r"<tr>(.*?)</tr>", table, flags=re.S)
        ]
        if cells and column in cells[0]:
            return cells[0], next(row for row in cells[1:] if row and row[0] == force)
    raise AssertionError(f"no rendered table with a column {column!r}")
