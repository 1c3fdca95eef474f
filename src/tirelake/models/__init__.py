"""Force estimators behind one fit/predict interface, min-max scaling, evaluation protocols, NRMS.

A pure core: no MLflow, Prefect or paths in here. The shell (flows/train.py) reads the
revolutions table, then for each (force, method)::

    ds = dataset_for(table, "Fz", "rf")                   # X, y, runs, days, keys
    est = make_estimator("rf", params["train"]["rf"], dataset=ds)
    results = evaluate(ds, est)                          # paper, kfold, grouped, lodo
    results["paper"].model, results["paper"].metrics(), results["grouped"].predictions(ds)

See docs/models.md for the estimators, their defaults and the measured numbers.
"""

from tirelake.models.base import ForceEstimator
from tirelake.models.dataset import (
    FORCES,
    LABEL_COLUMNS,
    PAPER_AXES,
    PAPER_HISTORY,
    PAPER_MANEUVERS,
    ForceDataset,
    build_dataset,
)
from tirelake.models.metrics import nrms, rmse
from tirelake.models.protocols import (
    PROTOCOL_NAMES,
    PROTOCOLS,
    FoldResult,
    ProtocolResult,
    evaluate,
    grouped_kfold,
    kfold,
    leave_one_day_out,
    paper_split,
)
from tirelake.models.registry import METHODS, SKOPS_TRUSTED_TYPES, dataset_for, make_estimator, skops_io
from tirelake.models.scaling import MinMaxScaling

__all__ = [
    "FORCES",
    "LABEL_COLUMNS",
    "METHODS",
    "PAPER_AXES",
    "PAPER_HISTORY",
    "PAPER_MANEUVERS",
    "PROTOCOLS",
    "PROTOCOL_NAMES",
    "SKOPS_TRUSTED_TYPES",
    "FoldResult",
    "ForceDataset",
    "ForceEstimator",
    "MinMaxScaling",
    "ProtocolResult",
    "build_dataset",
    "dataset_for",
    "evaluate",
    "grouped_kfold",
    "kfold",
    "leave_one_day_out",
    "make_estimator",
    "nrms",
    "paper_split",
    "rmse",
    "skops_io",
]
