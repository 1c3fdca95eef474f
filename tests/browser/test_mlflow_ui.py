"""The MLflow UI in headless Chromium: the campaign's experiment lists its runs with the NRMS metric,
a run shows its plots, the registry shows the champion alias.

The UI (``mlflow server``, started by tirelake.services on a free port) reads a temporary store the
training step wrote for the smoke campaign. Chromium (the first of chromium, chromium-browser,
google-chrome on PATH, or ``$TIRELAKE_CHROMIUM``) is driven from its command line: ``--dump-dom``
for what the React app rendered, ``--screenshot`` for a person. Without a Chromium the tests are
skipped, saying so. The screenshots (and the DOMs) are kept in ``reports/test-artifacts/browser/``
(ignored by git; or ``$TIRELAKE_TEST_ARTIFACTS/browser/``) for CI to upload.
"""

from __future__ import annotations

import contextlib
import html
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import psutil
import pytest
import yaml

from tirelake import services

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("TIRELAKE_TEST_ARTIFACTS") or REPO / "reports" / "test-artifacts") / "browser"
FORCES = ["Fx", "Fy", "Fz"]
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> Path | None:
    """``$TIRELAKE_CHROMIUM`` if set, else the first of BROWSERS on PATH (Debian's is /usr/bin/chromium)."""
    named = os.environ.get("TIRELAKE_CHROMIUM")
    for candidate in [named] if named else BROWSERS:
        found = shutil.which(candidate)
        if found:
            return Path(found)
    return None


CHROMIUM = find_chromium()

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        CHROMIUM is None,
        reason=(
            f"no Chromium binary found ({os.environ.get('TIRELAKE_CHROMIUM') or ', '.join(BROWSERS)}"
            " on PATH): install it (CI does: apt-get install -y chromium) or set TIRELAKE_CHROMIUM"
        ),
    ),
]

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--window-size=1920,1080",
]


def chromium(url: str, name: str, budget_ms: int = 30000) -> str:
    """Load ``url`` in a fresh headless Chromium; keep ``<name>.png`` and ``<name>.html``; return the text."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    png, dom = ARTIFACTS / f"{name}.png", ARTIFACTS / f"{name}.html"
    with tempfile.TemporaryDirectory(prefix="tirelake-chromium-") as profile:
        cmd = [
            str(CHROMIUM),
            *FLAGS,
            f"--user-data-dir={profile}",
            f"--virtual-time-budget={budget_ms}",  # the React app renders before the DOM is dumped
            f"--screenshot={png}",
            "--dump-dom",
            url,
        ]
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True
        )
        try:
            out, _ = proc.communicate(timeout=180)
        finally:
            _reap(proc)
    dom.write_text(out, encoding="utf-8")
    text = re.sub(r"<(script|style)[^>]*>.*?</\1>", " ", out, flags=re.S)
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", " ", text)))


def _reap(proc: subprocess.Popen) -> None:
    """Chromium and the helpers it started, by their pids, if anything is left."""
    try:
        family = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        family = []
    if proc.poll() is None:
        proc.kill()
    for child in family:
        with contextlib.suppress(psutil.NoSuchProcess):
            child.kill()
    proc.wait(timeout=30)


def page(url: str, name: str, expect: list[str]) -> str:
    """The page's text once every expected string shows in its text or its DOM (two retries, each
    with more virtual time: the UI fetches its data after it has rendered, slowly on a busy machine)."""
    text = ""
    for attempt in range(3):
        text = chromium(url, name, budget_ms=30000 + 30000 * attempt)
        dom = (ARTIFACTS / f"{name}.html").read_text(encoding="utf-8")
        if all(e in text or e in dom for e in expect):
            break
    return text


@pytest.fixture(scope="module")
def ui(smoke_lake: Path, tmp_path_factory: pytest.TempPathFactory):
    """A project whose MLflow store holds the smoke campaign's training, and the MLflow UI on it."""
    from mlflow.tracking import MlflowClient

    from tirelake import tracking
    from tirelake.config import load_params
    from tirelake.flows.training import train_all

    root = tmp_path_factory.mktemp("ui-project")
    params = load_params(REPO)
    params["train"]["n_splits"] = 3
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False), encoding="utf-8")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TIRELAKE_ROOT", str(root))
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        results = train_all(smoke_lake, FORCES, ["physics"], out_root=root / "models", params=params)
        # no publish step: the training itself gives the experiment its kind and the 'nrms' view
        experiment = MlflowClient(uri).get_experiment_by_name(tracking.experiment_name(results[0].campaign))
        s = services.settings(root, mlflow_port=services.free_port(), timeout_s=240)
    try:
        services.start(s, ["mlflow"], echo=lambda _: None)
        yield s, experiment.experiment_id, results
    finally:
        record = services.read_record(s, "mlflow")
        services.stop(s, ["mlflow"], echo=lambda _: None)
        assert record is None or record.process() is None


def test_the_printed_link_opens_the_runs_not_the_genai_overview(ui, monkeypatch) -> None:
    """Issue 21: the demo's experiment opened on MLflow 3's GenAI overview ("Send your first trace").

    MLflow 3.18's UI defaults to its GenAI workflow whatever the experiment's kind; the link
    `make mlflow-ui` prints (``tracking.ui_links``) asks for the model-training one.
    """
    from tirelake import tracking

    s, experiment_id, results = ui
    monkeypatch.setenv("MLFLOW_TRACKING_URI", s.tracking_uri)
    (line,) = tracking.ui_links(s.mlflow_url)
    link = line.split(": ", 1)[1]
    assert f"/#/experiments/{experiment_id}/runs?" in link and "workflowType=machine_learning" in link
    text = page(link, "mlflow-experiment-printed-link", ["matching runs"])
    assert f"{len(results) + 1} matching runs" in text and "first trace" not in text.lower()
    assert "Model training" in text and "Model registry" in text
    for result in results:
        assert f"{result.force}-{result.method}" in text


def test_the_experiment_page_lists_the_runs_and_the_nrms_metric(ui) -> None:
    from tirelake.tracking import nrms_view_url

    s, experiment_id, results = ui
    names = [f"{r.force}-{r.method}" for r in results]
    # The view `tire-force-pipeline` saves: runs sorted by test NRMS, the NRMS columns shown.
    text = page(nrms_view_url(s.mlflow_url, experiment_id), "mlflow-experiment-nrms", [*names, "test_nrms"])
    assert results[0].campaign in text and "Runs" in text  # the model-training workflow's page
    for name in names:
        assert name in text, name
    assert "test_nrms" in text and "grouped.nrms_mean" in text
    shown = [float(x) for x in re.findall(r"\d+\.\d{6,}", text)]
    for result in results:
        nrms = result.summary["test_nrms"]
        assert any(abs(v - nrms) <= 1e-9 * max(1.0, nrms) for v in shown), (result.force, nrms, shown[:12])
    # The page as it opens by default: the session's parent run with its children under it.
    text = page(f"{s.mlflow_url}/#/experiments/{experiment_id}/runs", "mlflow-experiment", ["matching runs"])
    assert f"{len(results) + 1} matching runs" in text and "training on" in text
    assert (ARTIFACTS / "mlflow-experiment-nrms.png").stat().st_size > 20_000


def test_a_run_shows_its_plots_and_the_registry_its_champions(ui) -> None:
    s, experiment_id, results = ui
    run = next(r for r in results if r.force == "Fz")
    run_page = f"{s.mlflow_url}/#/experiments/{experiment_id}/runs/{run.run_id}"
    url = f"{run_page}/artifacts/plots/measured_vs_estimated.png"
    page(url, "mlflow-run-plot", ["Fz-physics", 'alt="plots/measured_vs_estimated.png"'])
    dom = (ARTIFACTS / "mlflow-run-plot.html").read_text()
    assert 'alt="plots/measured_vs_estimated.png"' in dom
    text = page(f"{s.mlflow_url}/#/models", "mlflow-models", ["tire-fx", "tire-fy", "tire-fz", "champion"])
    for name in ("tire-fx", "tire-fy", "tire-fz"):
        assert name in text
    assert text.count("@ champion") >= 3
