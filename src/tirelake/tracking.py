"""MLflow, the way the whole product uses it: one store, one experiment per campaign, linked runs.

* The store defaults to ``sqlite:///<project>/mlflow.db`` with artifacts under ``<project>/mlruns``
  (absolute paths: a Prefect worker or a DVC stage may run from another directory).
  ``MLFLOW_TRACKING_URI`` or params.yaml's ``train.mlflow_uri`` point it elsewhere (a tracking
  server on PostgreSQL, for a lab: ``http://host:5000``; its experiments then keep their
  artifacts where the server's ``--artifacts-destination`` says, not in a local ``mlruns/``).
* Runs are linked with ``parent_run_id`` explicitly: MLflow's active run is per thread, and a
  Prefect task may run in another thread or process than its flow.
* A training *session* is the data it trained on (campaign + revolutions-table hash): every DVC
  stage or flow run on the same data attaches its child runs to that session's parent run, and
  the champion of a force is chosen among that session's registered versions.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tirelake.config import project_root, quiet_telemetry, resolve

REGISTERED_MODEL = {"Fx": "tire-fx", "Fy": "tire-fy", "Fz": "tire-fz"}
CHAMPION = "champion"
TAG_SESSION = "tirelake.session"
TAG_ROLE = "tirelake.role"


def tracking_uri(configured: str | None = None, root: Path | None = None) -> str:
    """The MLflow store: the environment wins, then params.yaml, then ``<root>/mlflow.db``."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    value = configured or "mlflow.db"
    if "://" in value:
        return value
    return f"sqlite:///{resolve(value, root)}"


def is_tracking_server(uri: str) -> bool:
    """An MLflow tracking server (``http(s)://``): it stores the artifacts, not this machine."""
    return uri.startswith(("http://", "https://"))


def artifact_root(root: Path | None = None) -> Path:
    return (root or project_root()) / "mlruns"


def setup(configured_uri: str | None = None, root: Path | None = None) -> str:
    import mlflow

    quiet_telemetry()
    uri = tracking_uri(configured_uri, root)
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    return uri


def experiment_name(campaign: str) -> str:
    return f"tirelake/{campaign}"


# MLflow 3's UI opens an experiment of no stated kind on its GenAI overview ("send your first
# trace"); this kind opens it on its runs. The view 'nrms' is the UI's own 'share view' format.
EXPERIMENT_KIND_TAG, EXPERIMENT_KIND = "mlflow.experimentKind", "custom_model_development"
NRMS_VIEW = "nrms"
NRMS_VIEW_STATE = {
    "searchFilter": "",
    "orderByKey": "metrics.`test_nrms`",
    "orderByAsc": True,
    "startTime": "ALL",
    "lifecycleFilter": "Active",
    "modelVersionFilter": "All Runs",
    "datasetsFilter": [],
    "selectedColumns": [  # the metric columns show in name order: grouped, lodo, test
        "attributes.`Run Name`",
        "metrics.`grouped.nrms_mean`",
        "metrics.`lodo.nrms_mean`",
        "metrics.`test_nrms`",
        "params.`force`",
        "params.`method`",
    ],
}


def nrms_view_url(ui_url: str, experiment_id: str) -> str:
    """The experiment's runs in the 'nrms' view, in the UI's machine-learning workflow."""
    return (
        f"{ui_url.rstrip('/')}/#/experiments/{experiment_id}/runs"
        f"?viewStateShareKey={NRMS_VIEW}&workflowType=machine_learning"
    )


def ui_links(ui_url: str) -> list[str]:
    """One line per campaign's experiment in the store: where the UI shows its runs by NRMS."""
    from mlflow.tracking import MlflowClient

    setup()
    client = MlflowClient()
    found = client.search_experiments(filter_string="name LIKE 'tirelake/%'")
    return [
        f"{e.name}: {nrms_view_url(ui_url, e.experiment_id)}" for e in sorted(found, key=lambda e: e.name)
    ]


def describe_experiment(client: Any, experiment_id: str) -> None:
    """Give the experiment its kind and the 'nrms' view (a convenience: never fails a training)."""
    import json

    tags = {
        EXPERIMENT_KIND_TAG: EXPERIMENT_KIND,
        f"mlflow.sharedViewState.{NRMS_VIEW}": json.dumps(NRMS_VIEW_STATE),
    }
    try:
        have = client.get_experiment(experiment_id).tags
        for key, value in tags.items():
            if have.get(key) != value:
                client.set_experiment_tag(experiment_id, key, value)
    except Exception:  # an older server, a read-only store: the UI works without
        pass


def ensure_experiment(campaign: str, root: Path | None = None) -> str:
    """The campaign's experiment id, created (with artifacts under ``mlruns/``) if needed.

    Every training, by DVC, the CLI or the Prefect pipeline, gives it its kind and the 'nrms' view,
    so the UI opens on its runs sorted by NRMS whichever way it was trained.
    """
    from mlflow.tracking import MlflowClient

    client = MlflowClient()
    name = experiment_name(campaign)
    key = (str(client.tracking_uri), name)
    if key in _ENSURED:  # a stage trains several (force, method): describe the experiment once
        return _ENSURED[key]
    found = client.get_experiment_by_name(name)
    if found is not None:
        describe_experiment(client, found.experiment_id)
        _ENSURED[key] = found.experiment_id
        return found.experiment_id
    location = None
    if not is_tracking_server(client.tracking_uri):  # a server keeps artifacts where it is told to
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", campaign)
        folder = (artifact_root(root) / safe).resolve()
        folder.mkdir(parents=True, exist_ok=True)
        location = folder.as_uri()
    try:
        experiment_id = client.create_experiment(
            name, artifact_location=location, tags={"campaign": campaign}
        )
    except Exception:  # created concurrently by another process: take theirs
        found = client.get_experiment_by_name(name)
        if found is None:
            raise
        experiment_id = found.experiment_id
    describe_experiment(client, experiment_id)
    _ENSURED[key] = experiment_id
    return experiment_id


_ENSURED: dict[tuple[str, str], str] = {}  # (tracking URI, experiment name) -> id, this process


def git_commit(root: Path | None = None) -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=root or project_root(),
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def session_parent(experiment_id: str, session: str, tags: Mapping[str, str], run_name: str) -> str:
    """The parent run of a training session: found by its tag, or created (and closed) once."""
    from mlflow.entities import RunStatus
    from mlflow.tracking import MlflowClient

    client = MlflowClient()
    found = client.search_runs(
        [experiment_id],
        filter_string=f"tags.`{TAG_SESSION}` = '{session}' AND tags.`{TAG_ROLE}` = 'parent'",
        max_results=1,
        order_by=["attributes.start_time ASC"],
    )
    if found:
        return found[0].info.run_id
    run = client.create_run(
        experiment_id, run_name=run_name, tags={**tags, TAG_SESSION: session, TAG_ROLE: "parent"}
    )
    client.set_terminated(run.info.run_id, RunStatus.to_string(RunStatus.FINISHED))
    return run.info.run_id


def new_parent(experiment_id: str, session: str, tags: Mapping[str, str], run_name: str) -> str:
    """A parent run of its own (one per Prefect flow run), still tagged with the data's session."""
    from mlflow.tracking import MlflowClient

    run = MlflowClient().create_run(
        experiment_id, run_name=run_name, tags={**tags, TAG_SESSION: session, TAG_ROLE: "parent"}
    )
    return run.info.run_id


def finish(run_id: str, failed: bool = False) -> None:
    from mlflow.entities import RunStatus
    from mlflow.tracking import MlflowClient

    status = RunStatus.FAILED if failed else RunStatus.FINISHED
    MlflowClient().set_terminated(run_id, RunStatus.to_string(status))


def log_metric_history(run_id: str, histories: Mapping[str, Any]) -> None:
    """Per-epoch curves in a few ``log_batch`` calls (one call per point takes seconds on SQLite)."""
    import numpy as np
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    client = MlflowClient()
    now = int(time.time() * 1000)
    metrics: list[Metric] = []
    for name, values in histories.items():
        for step, value in enumerate(np.asarray(values, dtype=float).ravel()):
            if np.isfinite(value):
                metrics.append(Metric(f"history/{name}", float(value), now, step))
    for start in range(0, len(metrics), 1000):  # the REST API's batch limit
        client.log_batch(run_id, metrics=metrics[start : start + 1000])


def set_champion(force: str, session: str, protocol: str) -> tuple[str, str, float] | None:
    """Point ``tire-<force>@champion`` at the session's version with the best ``protocol`` NRMS.

    Versions that carry the registered role's NRMS (``registered.<protocol>_nrms``: the whole-range
    model, with its domain check and interval, pooled over the revolutions held out) are compared
    among themselves only. The same data trained by older code (a version registered before the
    two roles: the paper's model, no trust) is of the same session but not comparable, and must
    never win over a model that says how far to trust it. Only when no version has it is the
    ``<protocol>_nrms_mean`` tag used (a protocol only the paper's role runs, such as ``paper`` or
    ``kfold``, or a session registered before the two roles). Returns (version, method, nrms) or
    None when the session has no version of that model yet.
    """
    from mlflow.tracking import MlflowClient

    client = MlflowClient()
    name = REGISTERED_MODEL[force]
    versions = [
        v
        for v in client.search_model_versions(f"name = '{name}'")
        if (v.tags or {}).get(TAG_SESSION) == session
    ]
    registered = f"registered.{protocol}_nrms"
    key = registered if any(registered in (v.tags or {}) for v in versions) else f"{protocol}_nrms_mean"
    best: tuple[float, str, str] | None = None
    for version in versions:
        tags = version.tags or {}
        try:
            score = float(tags.get(key, "nan"))
        except ValueError:
            continue
        if math.isfinite(score) and (best is None or score < best[0]):
            best = (score, version.version, tags.get("method", "?"))
    if best is None:
        return None
    client.set_registered_model_alias(name, CHAMPION, best[1])
    client.set_registered_model_tag(name, "champion_protocol", protocol)
    return best[1], best[2], best[0]
