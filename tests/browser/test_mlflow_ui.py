"""The MLflow UI in headless Chromium: the campaign's experiment lists its runs with the NRMS metric,
a run shows its plots, the registry shows the champion alias.

The UI (``mlflow server``, started by tirelake.flows.services on a free port) reads a temporary store the
training step wrote for the smoke campaign. Chromium is driven from its command line (headless.py:
``--dump-dom`` for what the React app rendered, ``--screenshot`` for a person); without a Chromium
the tests are skipped, saying so. The screenshots (and the DOMs) are kept in
``reports/test-artifacts/browser/mlflow-*`` (ignored by git; or ``$TIRELAKE_TEST_ARTIFACTS/browser/``)
for CI to upload.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from tirelake.flows import services

from .headless import ARTIFACTS, REPO, dom, needs_chromium, page

FORCES = ["Fx", "Fy", "Fz"]
pytestmark = [pytest.mark.slow, needs_chromium]


@pytest.fixture(scope="module")
def ui(smoke_lake: Path, tmp_path_factory: pytest.TempPathFactory):
    """A project whose MLflow store holds the smoke campaign's training, and the MLflow UI on it."""
    from mlflow.tracking import MlflowClient

    from tirelake import tracking
    from tirelake.config import load_params
    from tirelake.steps.train import train_all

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
    assert 'alt="plots/measured_vs_estimated.png"' in dom("mlflow-run-plot")
    text = page(f"{s.mlflow_url}/#/models", "mlflow-models", ["tire-fx", "tire-fy", "tire-fz", "champion"])
    for name in ("tire-fx", "tire-fy", "tire-fz"):
        assert name in text
    assert text.count("@ champion") >= 3
