"""What the sensor's self-calibration buys: the same models on corrected and on uncorrected windows.

The correction is linear (``m = M·true + b``, ``features.calibration``), and so are the low-pass
and the windows' interpolation: a corrected window turned back with its run's ``M`` and ``b`` is
the window the sensor's own axes give at the same revolution and the same angles. So one featurize
serves both sides, and the comparison isolates the correction (the same revolutions, the same
patch positions, the same folds), which a second featurize with ``self_calibrate: false`` would not.

Measured with the paper's random split and with the day held out, for the fast methods (the
physics baseline, the 10-5-1 network, the random forest, gradient boosting); the recurrent network
is left out for its cost (its day-held-out NRMS on corrected windows is in the main table).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from tirelake.errors import BadInputError
from tirelake.models.dataset import FORCES
from tirelake.models.fitting import FitPool, FitProgress
from tirelake.models.protocols import submit_protocols
from tirelake.models.registry import dataset_for, make_estimator

METHODS = ("physics", "nn", "rf", "gbm")
PROTOCOLS = ("paper", "lodo")
WINDOWS = ("ax_win", "ay_win", "az_win")


def uncorrected(revolutions: pl.DataFrame, calibration: pl.DataFrame) -> pl.DataFrame:
    """``revolutions`` with each corrected run's windows turned back into what its sensor read."""
    out = []
    by_run = {(r["day"], r["run"]): r for r in calibration.iter_rows(named=True)}
    for (day, run), rows in revolutions.group_by("day", "run", maintain_order=True):
        cal = by_run.get((day, run))
        if cal is None or not cal["corrected"]:
            out.append(rows)
            continue
        matrix = np.array(cal["matrix"], dtype=np.float64).reshape(3, 3)
        offset = np.array([cal["offset_x_g"], cal["offset_y_g"], cal["offset_z_g"]], dtype=np.float64)
        present = pl.col("ax_win").is_not_null()
        w = np.stack([rows[name].to_numpy().astype(np.float64) for name in WINDOWS])  # nulls: NaN rows
        raw = (np.einsum("ij,jnp->inp", matrix, w) + offset[:, None, None]).astype(np.float32)
        out.append(
            rows.with_columns(
                pl.when(present).then(pl.Series(name, raw[k], dtype=rows.schema[name])).alias(name)
                for k, name in enumerate(WINDOWS)
            )
        )
    return pl.concat(out)


def _submit(frame: pl.DataFrame, force: str, method: str, train: dict[str, Any], pool: FitPool):
    axes = (train.get("axes") or {}).get(force)
    dataset = dataset_for(frame, force, method, **({"axes": axes} if axes else {}))
    estimator = make_estimator(method, train.get(method) or {}, dataset=dataset)
    seed = int(train.get("random_state", 0))
    return submit_protocols(
        dataset, estimator, PROTOCOLS, {p: {"random_state": seed} for p in PROTOCOLS}, pool
    )


def _nrms(pending) -> dict[str, float]:
    return {
        "paper": float(pending["paper"].result().folds[0].test_nrms),
        "lodo": float(pending["lodo"].result().summary()["nrms_mean"]),
    }


def measure(
    revolutions: pl.DataFrame,
    calibration: pl.DataFrame,
    train: dict[str, Any],
    methods: Sequence[str] = METHODS,
    forces: Sequence[str] = FORCES,
    workers: int = 1,
    on_progress: Callable[[FitProgress], None] | None = None,
    corrected: dict[tuple[str, str], dict[str, float]] | None = None,
) -> dict[str, Any]:
    """NRMS (%) per force, method, protocol, on corrected and on uncorrected windows.

    Every fit is queued at once in one ``FitPool`` of ``workers`` threads (same numbers for any).
    ``corrected``: the corrected side already measured, per (force, method) — the training
    stage's paper split and day held out on the same revolutions with the same seeds and
    parameters (``trained_corrected``): not fitted twice.
    """
    if calibration.height == 0 or not calibration["corrected"].any():
        raise BadInputError("no run of the campaign was self-calibrated: nothing to compare")
    if not methods:
        raise BadInputError(f"no method to compare: train.methods holds none of {', '.join(METHODS)}")
    raw = uncorrected(revolutions, calibration)
    rows = []
    with FitPool(workers, on_progress) as pool:
        pairs = [(force, method) for force in forces for method in methods]
        known = corrected or {}
        pending = [
            (
                None if (f, m) in known else _submit(revolutions, f, m, train, pool),
                _submit(raw, f, m, train, pool),
            )
            for f, m in pairs
        ]
        for (force, method), (fitted, as_read) in zip(pairs, pending, strict=True):
            rows.append(
                {
                    "force": force,
                    "method": method,
                    "corrected": known[(force, method)] if fitted is None else _nrms(fitted),
                    "uncorrected": _nrms(as_read),
                }
            )
    return {
        "runs": calibration.height,
        "runs_corrected": int(calibration["corrected"].sum()),
        "installations": int(calibration["installation"].max() or 0),
        "protocols": list(PROTOCOLS),
        "rows": rows,
    }


def trained_corrected(
    models: Path,
    revolutions: pl.DataFrame,
    data_hash: str,
    train: dict[str, Any],
    methods: Sequence[str] = METHODS,
    forces: Sequence[str] = FORCES,
) -> dict[tuple[str, str], dict[str, float]]:
    """The corrected side as the training stage measured it, where it is the same experiment.

    Taken from ``<models>/<force>-<method>/metrics.json`` only when that training saw the same
    revolutions (``data_hash``), the same seed and the same estimator parameters; anything else
    (no file, another campaign, a stale model) is fitted again by ``measure``.
    """
    out: dict[tuple[str, str], dict[str, float]] = {}
    seed = int(train.get("random_state", 0))
    for force in forces:
        for method in methods:
            path = models / f"{force}-{method}" / "metrics.json"
            try:
                metrics = json.loads(path.read_text())
                lodo = float(metrics["protocols"]["lodo"]["nrms_mean"])
                paper = float(metrics["test_nrms"])
            except (OSError, ValueError, KeyError, TypeError):
                continue
            if metrics.get("data_hash") != data_hash or metrics.get("random_state") != seed:
                continue
            axes = (train.get("axes") or {}).get(force)
            dataset = dataset_for(revolutions, force, method, **({"axes": axes} if axes else {}))
            estimator = make_estimator(method, train.get(method) or {}, dataset=dataset)
            if json.loads(json.dumps(estimator.get_params(), default=str)) != metrics.get("params"):
                continue
            out[(force, method)] = {"paper": paper, "lodo": lodo}
    return out


def write(document: dict[str, Any], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return path


def markdown(document: dict[str, Any]) -> str:
    """The comparison as a Markdown table (the report appends it to the NRMS table)."""
    lines = [
        "## The sensor's self-calibration: corrected vs uncorrected windows",
        "",
        f"{document['runs_corrected']} of {document['runs']} runs corrected; "
        f"{document['installations']} installations found (sensor_calibration in the lake; "
        "figures/installation.png). The same revolutions, folds and models; the uncorrected windows "
        "are the corrected ones turned back with each run's own matrix and offsets.",
        "",
        "| Force | Method | Test NRMS (%) uncorrected → corrected "
        "| Day held out NRMS (%) uncorrected → corrected | Day held out / test, corrected |",
        "|---|---|---|---|---|",
    ]
    for row in document["rows"]:
        u, c = row["uncorrected"], row["corrected"]
        ratio = c["lodo"] / c["paper"] if c["paper"] > 0 else float("nan")
        lines.append(
            f"| {row['force']} | {row['method']} | {_num(u['paper'])} → {_num(c['paper'])} "
            f"| {_num(u['lodo'])} → {_num(c['lodo'])} | {_num(ratio, 1)} × |"
        )
    return "\n".join(lines) + "\n"


def _num(value: float, digits: int = 2) -> str:
    """A number of the table; "n/a" for a protocol the campaign cannot run (one day: no day held out)."""
    return f"{value:.{digits}f}" if math.isfinite(value) else "n/a"


__all__ = ["METHODS", "markdown", "measure", "uncorrected", "write"]
