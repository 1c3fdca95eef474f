"""The estimators by name, and the factory that builds one from a params dict (params.yaml).

Also ``skops_io()``: the skops module that saves and loads them, imported without torch.

The tracking shell and the CLI only ever say ``make_estimator("rf", params["train"]["rf"])``:
the method names are the ones of the DVC matrix and the MLflow runs. Parameter lists from YAML
become tuples; unknown parameters are refused by name (a typo in params.yaml must not silently
train the default). ``{"preset": "paper"}`` selects the RNN's paper configuration.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from types import ModuleType
from typing import Any

import polars as pl

from tirelake.errors import BadInputError
from tirelake.models.base import ForceEstimator
from tirelake.models.dataset import PAPER_HISTORY, ForceDataset, build_dataset
from tirelake.models.nn import RpropNetRegressor
from tirelake.models.physics import PhysicsBaseline
from tirelake.models.rnn import PRESETS as RNN_PRESETS
from tirelake.models.rnn import RecurrentRegressor
from tirelake.models.trees import GradientBoostingForce, RandomForestForce

METHODS: dict[str, type[ForceEstimator]] = {
    "nn": RpropNetRegressor,
    "rf": RandomForestForce,
    "rnn": RecurrentRegressor,
    "gbm": GradientBoostingForce,
    "physics": PhysicsBaseline,
}

# Types a skops file of a fitted estimator contains beyond skops' defaults: pass them as
# ``skops_trusted_types`` to mlflow.sklearn.log_model / skops.io.load (tests check the list).
SKOPS_TRUSTED_TYPES: list[str] = [
    "tirelake.models.nn.RpropNetRegressor",
    "tirelake.models.trees.RandomForestForce",
    "tirelake.models.trees.GradientBoostingForce",
    "tirelake.models.rnn.RecurrentRegressor",
    "tirelake.models.physics.PhysicsBaseline",
    "tirelake.models.scaling.MinMaxScaling",
    "tirelake.models.domain.InputDomain",
    "tirelake.models.conformal.ConformalInterval",
    "sklearn.tree._tree.Tree",
    "sklearn.ensemble._hist_gradient_boosting.predictor.TreePredictor",
]


def skops_io() -> ModuleType:
    """``skops.io``, imported without importing torch.

    Why: importing skops.io lists every estimator scikit-learn has (``all_estimators``, for its
    trusted types), and the package walk behind it imports each package it passes, among them
    scikit-learn's array-API shim for torch, which imports torch: 1.6 s of one core in every
    training stage and every process that loads a registered model, none of which needs torch
    (the RNN's fitted weights are numpy arrays). For the import, the shim is a placeholder
    module without a ``__path__`` (the walk does not enter it; the estimator list skips
    ``externals`` anyway: the same 208 trusted types); after it, the placeholder is gone and the
    shim imports as usual. MLflow's skops flavour imports skops.io itself: call this first.
    """
    if "skops.io" in sys.modules:
        return sys.modules["skops.io"]
    shim = "sklearn.externals.array_api_compat.torch"
    placeholder = None
    if shim not in sys.modules and "torch" not in sys.modules:
        placeholder = sys.modules[shim] = ModuleType(shim)
    try:
        import skops.io
    finally:
        if placeholder is not None and sys.modules.get(shim) is placeholder:
            del sys.modules[shim]
    return skops.io


def _plain(value: Any) -> Any:
    return tuple(_plain(v) for v in value) if isinstance(value, list) else value


def make_estimator(
    method: str, params: Mapping[str, Any] | None = None, *, dataset: ForceDataset | None = None
) -> ForceEstimator:
    """A fresh, unfitted estimator of ``method`` with ``params`` over its defaults.

    With ``dataset``, layout parameters are taken from it (the physics baseline's ``axes``) and a
    mismatch between the method and the dataset's shape (sequences or not) is refused early.
    """
    if method not in METHODS:
        raise BadInputError(f"unknown method {method!r}: choose one of {', '.join(METHODS)}")
    cls = METHODS[method]
    params = {k: _plain(v) for k, v in dict(params or {}).items()}
    preset = params.pop("preset", None)
    if preset is not None:
        if cls is not RecurrentRegressor or preset not in RNN_PRESETS:
            raise BadInputError(f"unknown preset {preset!r} for method {method!r}")
        params = {**RNN_PRESETS[preset], **params}
    allowed = set(cls().get_params())
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise BadInputError(
            f"unknown parameter(s) {', '.join(unknown)} for method {method!r}; "
            f"it takes {', '.join(sorted(allowed))}"
        )
    if dataset is not None:
        if "axes" in allowed and "axes" not in params:
            params["axes"] = tuple(dataset.axes)
        if cls.needs_sequences != (dataset.history is not None):
            need = f"sequences (history={PAPER_HISTORY})" if cls.needs_sequences else "one window per sample"
            raise BadInputError(f"method {method!r} needs a dataset of {need}; build it with dataset_for()")
    return cls(**params)


def dataset_for(table: pl.DataFrame, force: str, method: str, **options: Any) -> ForceDataset:
    """``build_dataset`` with the sample shape ``method`` needs (RNN: 10-revolution sequences)."""
    if method not in METHODS:
        raise BadInputError(f"unknown method {method!r}: choose one of {', '.join(METHODS)}")
    if METHODS[method].needs_sequences:
        options.setdefault("history", PAPER_HISTORY)
    return build_dataset(table, force, **options)
