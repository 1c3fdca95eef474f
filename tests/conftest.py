"""Test-wide set-up: telemetry off and every tool on a temporary home, before anything imports them."""

from __future__ import annotations

import os
import sys
import tempfile

for _key, _value in {
    "DO_NOT_TRACK": "true",
    "MLFLOW_DISABLE_TELEMETRY": "true",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DVC_NO_ANALYTICS": "1",
}.items():
    os.environ[_key] = _value
# Prefect keeps its database and result cache under PREFECT_HOME: never the developer's own.
os.environ["PREFECT_HOME"] = tempfile.mkdtemp(prefix="tirelake-prefect-")
os.environ.pop("PREFECT_API_URL", None)

from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import yaml  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def smoke_campaign(tmp_path_factory: pytest.TempPathFactory):
    """The simulator's smoke campaign with its ground truth, simulated once per test session.

    Tests must not modify it: copy it first (``shutil.copytree``) to damage it.
    """
    from tirelake.rig.simulator import simulate

    root = tmp_path_factory.mktemp("smoke")
    return simulate("smoke", seed=7, out=root / "campaign", truth=root / "truth")


@pytest.fixture(scope="session")
def smoke_dir(smoke_campaign) -> Path:
    return smoke_campaign.campaign_dir


@pytest.fixture(scope="session")
def smoke_truth(smoke_campaign) -> Path:
    return smoke_campaign.truth_dir


@pytest.fixture(scope="session")
def smoke_lake(smoke_campaign, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke campaign ingested and featurized into a lake (read-only for tests: copy to change it)."""
    from tirelake.config import DEFAULTS
    from tirelake.features.params import FeatureParams
    from tirelake.steps.featurize import featurize_campaign
    from tirelake.steps.ingest import ingest_campaign

    lake = tmp_path_factory.mktemp("smoke-lake") / "lake"
    ingest_campaign(smoke_campaign.campaign_dir, lake)
    featurize_campaign(
        lake, smoke_campaign.campaign.campaign_id, FeatureParams.from_mapping(DEFAULTS["featurize"])
    )
    return lake


def _write_project(root: Path, forces: Sequence[str], methods: Sequence[str]) -> Path:
    from tirelake.config import load_params

    params = load_params(REPO)
    train = params["train"]
    train.update(forces=list(forces), methods=list(methods), n_splits=3)
    train["nn"] = {**(train.get("nn") or {}), "max_epochs": 150}
    root.mkdir(parents=True, exist_ok=True)
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False), encoding="utf-8")
    return root


@pytest.fixture(scope="session")
def cheap_project() -> Callable[[Path, Sequence[str], Sequence[str]], Path]:
    """``cheap_project(root, forces, methods)``: a project folder whose params.yaml is the
    repository's with only those forces and methods, 3 folds and a short NN budget."""
    return _write_project


_SESSION_REGISTRY_URI = os.environ.get("MLFLOW_REGISTRY_URI")


@pytest.fixture(autouse=True)
def _isolated_mlflow_uris():
    """Undo what ``mlflow.set_tracking_uri`` / ``set_registry_uri`` leave behind after each test.

    Both set module globals *and* export MLFLOW_TRACKING_URI / MLFLOW_REGISTRY_URI into
    ``os.environ``, which monkeypatch does not see; a later test (or a server it starts, which
    inherits the environment) would otherwise read or register models in an earlier test's store.
    The registry variable goes back to what the session started with even when a module-scoped
    fixture set it (before this fixture's snapshot): without it the registry follows the tracking
    URI, which each test sets itself.
    """
    before = os.environ.get("MLFLOW_TRACKING_URI")
    yield
    if "mlflow" in sys.modules:  # a test that never imported mlflow cannot have set them
        from mlflow.tracking._model_registry import utils as registry_utils
        from mlflow.tracking._tracking_service import utils as tracking_utils

        tracking_utils._tracking_uri = None
        registry_utils._registry_uri = None
    for key, value in (("MLFLOW_TRACKING_URI", before), ("MLFLOW_REGISTRY_URI", _SESSION_REGISTRY_URI)):
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture
def mlflow_store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A temporary SQLite MLflow store (and artifact root) for one test."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.setenv("TIRELAKE_ROOT", str(tmp_path))
    return uri
