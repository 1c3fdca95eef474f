"""The one place that owns paths and parameters.

Every step reads its defaults from ``params.yaml`` at the project root (the same file DVC tracks),
so a Prefect flow, a DVC stage and a CLI call with no options all do the same thing. Paths in the
file are relative to the project root, which is found by walking up from the working directory to
the first folder holding ``params.yaml`` (or taken from ``TIRELAKE_ROOT``).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import yaml

PARAMS_FILE = "params.yaml"

# Switches that stop every tool of the stack from phoning home (see docs/stack-notes in the design).
TELEMETRY_OFF = {
    "DO_NOT_TRACK": "true",  # Prefect client and MLflow; MLflow only accepts the string "true"
    "MLFLOW_DISABLE_TELEMETRY": "true",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DVC_NO_ANALYTICS": "1",
}

# Embedded defaults: what runs with no params.yaml at all. params.yaml overrides them key by key.
DEFAULTS: dict[str, Any] = {
    "simulate": {
        "preset": "paper",
        "seed": 20201013,
        "out": "data/campaigns/demo",
        "truth": "data/truth/demo",
    },
    "ingest": {
        "campaign": "data/campaigns/demo",
        "lake": "data/lake",
    },
    "featurize": {
        "lake": "data/lake",
    },
    "train": {
        "lake": "data/lake",
        "out": "models",
        "mlflow_uri": "mlflow.db",
        "forces": ["Fx", "Fy", "Fz"],
        "methods": ["nn", "rf", "rnn", "gbm", "physics"],
        "protocols": ["paper", "kfold", "grouped", "lodo"],
        "champion_protocol": "grouped",
        "n_splits": 10,
        "random_state": 0,
        "axes": {"Fx": ["ax", "az"], "Fy": ["ax", "ay", "az"], "Fz": ["ax", "az"]},
        "nn": {},
        "rf": {"n_estimators": 120},
        "rnn": {},
        "gbm": {},
        "physics": {},
    },
    "report": {"out": "reports", "figure_method": "nn"},
    # The Prefect flows' own working area (`make serve`'s deployments): dvc.yaml's pipeline owns
    # data/lake, models/ and reports/, so a flow run that names no lake must not write there
    # (`dvc status` would list every stage changed, and the next `dvc repro` would remove it).
    "flows": {
        "lake": "data/lab/lake",
        "models": "data/lab/models",
        "reports": "reports/pipeline",
    },
}


def quiet_telemetry() -> None:
    """Set the telemetry switches unless the user set them otherwise; keep Prefect's home in the project.

    Prefect writes its home (``~/.prefect``: profiles, an ephemeral server's database) on first
    use. On a machine that has none yet, a ``tirelake`` command would create it outside the
    project and the folders it was given; there it goes to ``<project>/.prefect/local`` instead.
    A ``~/.prefect`` that exists is the user's own Prefect set-up (a profile naming the lab's
    server): it is used as before.
    """
    for key, value in TELEMETRY_OFF.items():
        os.environ.setdefault(key, value)
    if "PREFECT_HOME" not in os.environ and not (Path.home() / ".prefect").exists():
        os.environ["PREFECT_HOME"] = str(project_root() / ".prefect" / "local")


def project_root(start: Path | None = None) -> Path:
    env = os.environ.get("TIRELAKE_ROOT")
    if env:
        return Path(env).resolve()
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / PARAMS_FILE).is_file():
            return folder
    return here


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_params(root: Path | None = None) -> dict[str, Any]:
    """The embedded defaults overridden by the project's ``params.yaml``, if there is one."""
    root = root or project_root()
    path = root / PARAMS_FILE
    if not path.is_file():
        return copy.deepcopy(DEFAULTS)
    loaded = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    if not isinstance(loaded, dict):
        from tirelake.errors import BadInputError

        raise BadInputError(f"{path}: is not a YAML mapping of stage sections")
    return _merge(DEFAULTS, loaded)


def resolve(path: str | Path, root: Path | None = None) -> Path:
    """A path from params.yaml or the command line, made absolute against the project root."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else (root or project_root()) / p
