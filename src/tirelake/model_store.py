"""Online estimation's force models in MLflow's store: loading them, and logging their ONNX exports.

The shell's side of ``online``: the core takes loaded estimators (``online.models.force_model``
checks one and gives it its axes) and never knows where the store is or that it is MLflow's.
``tirelake estimate`` / ``estimate-forces`` and ``export-onnx`` come here for the models.

Why not in ``tracking``: every training stage runs ``tracking``, and DVC reruns a stage when any
module it imports changes (tests/flows/test_dvc_deps.py); importing ``online`` from there, even
lazily, would make the streaming estimator a dependency of every fit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from tirelake import tracking
from tirelake.errors import BadInputError
from tirelake.models.dataset import FORCES
from tirelake.models.registry import skops_io
from tirelake.online.models import DEFAULT_MODEL_URI, ForceModel, ForceModels, force_model, model_uri

if TYPE_CHECKING:
    from tirelake.online.export import ExportResult


def load_models(
    template: str = DEFAULT_MODEL_URI,
    forces: Sequence[str] = FORCES,
    overrides: Mapping[str, str] | None = None,
    n_points: int | None = None,
) -> ForceModels:
    """Load one model per force from MLflow (the store of ``tirelake.tracking``); ``n_points``: the
    values per window the models read (default: params.yaml's featurize window)."""
    if n_points is None:
        from tirelake.config import load_params
        from tirelake.features.params import window_points

        n_points = window_points(load_params())
    store = tracking.setup()
    uris = [(overrides or {}).get(f) or model_uri(template, f) for f in forces]
    local = Path(store.removeprefix("sqlite:///")) if store.startswith("sqlite:///") else None
    if local is not None and not local.exists() and all(u.startswith(("models:/", "runs:/")) for u in uris):
        # MLflow would create an empty store there (an mlflow.db in whatever folder this runs in)
        raise BadInputError(
            f"no MLflow store at {local}: train and register models first (`make demo` or "
            "`tirelake train`) in this project, or point MLFLOW_TRACKING_URI at the lab's store"
        )
    models = []
    for force in forces:
        if force not in FORCES:
            raise BadInputError(f"unknown force {force!r}: choose among {', '.join(FORCES)}")
        uri = (overrides or {}).get(force) or model_uri(template, force)
        models.append(_load_force_model(force, uri, n_points))
    return ForceModels(models, n_points)


def _load_force_model(force: str, uri: str, n_points: int) -> ForceModel:
    skops_io()  # before MLflow's skops flavour imports it, with torch
    import mlflow.sklearn
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    client = MlflowClient()
    run_id = version = name = None
    try:
        if uri.startswith("models:/"):
            name, version, run_id = _registered(client, uri)
        elif uri.startswith("runs:/"):
            run_id = uri.removeprefix("runs:/").split("/", 1)[0]
        estimator = mlflow.sklearn.load_model(uri)
        params = client.get_run(run_id).data.params if run_id else {}
    except MlflowException as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        hint = (
            "train and register one with `tirelake train`, or pick another with --model-uri"
            if "champion" in uri
            else "check the URI (models:/NAME@ALIAS, models:/NAME/VERSION, runs:/RUN_ID/model)"
        )
        raise BadInputError(f"no {force} model at {uri} ({message}); {hint}") from None
    except OSError as exc:
        raise BadInputError(f"{force} model {uri} cannot be read ({exc})") from None
    return force_model(force, estimator, params, n_points, uri, run_id, version, name)


def _registered(client, uri: str) -> tuple[str, str, str]:
    """(name, version, run id) of ``models:/NAME@ALIAS`` or ``models:/NAME/VERSION``."""
    body = uri.removeprefix("models:/")
    if "@" in body:
        name, alias = body.split("@", 1)
        mv = client.get_model_version_by_alias(name, alias)
    else:
        name, _, number = body.partition("/")
        mv = client.get_model_version(name, number)
    return name, str(mv.version), mv.run_id


def log_export(result: ExportResult, model: ForceModel) -> str | None:
    """Put an ONNX export in its model's MLflow run (``onnx/``) and tag its registered version.

    ``online.export.export_models(..., on_exported=log_export)`` calls it after each export.
    """
    if not result.exported or result.path is None or model.run_id is None:
        return None
    from mlflow.tracking import MlflowClient

    tracking.setup()
    client = MlflowClient()
    client.log_artifact(model.run_id, str(result.path), "onnx")
    client.log_artifact(model.run_id, str(result.path.with_suffix(".json")), "onnx")
    if model.name and model.version:
        client.set_model_version_tag(model.name, model.version, "onnx_artifact", "onnx/model.onnx")
        client.set_model_version_tag(
            model.name, model.version, "onnx_max_scaled_diff", f"{result.max_scaled_diff:.3g}"
        )
    result.logged_run_id = model.run_id
    return model.run_id


__all__ = ["load_models", "log_export"]
