"""The NRMS table: the paper's Table 2 shape, our protocols beside it, the registered models, metrics for DVC.

Input: the training step's ``<models>/<force>-<method>/metrics.json`` files. Two tables, one per
role (``tirelake.models.registered``): the paper's (its maneuver filters and protocols, Table 2)
and the registered models' (every labelled revolution; what ``estimate-forces`` uses), with their
90 % intervals' coverage and width and their out-of-domain share on runs and the day held out.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tirelake.errors import BadInputError
from tirelake.report.paper import CV, FORCE_ORDER, METHOD_NAMES, METHOD_ORDER, TABLE2

NRMS_NOTE = (
    "NRMS = sqrt(mean((F − F̂)²)) / max|F| × 100 %, over the test revolutions. The paper prints "
    "Σ(F − F̂)² / max|F|, without the mean and the root; that cannot be what its numbers are "
    "(a sum of squared newtons over a force is not a percentage), so we use the normalised RMS."
)
PROTOCOL_NOTE = (
    "Test NRMS: the paper's protocol, a random 70/15/15 split of revolutions (neighbouring, nearly "
    "identical revolutions fall in both train and test). {cv}-fold CV: random folds of revolutions. "
    "Runs held out: grouped {grouped}-fold, whole runs held out. Day held out: leave-one-day-out (the "
    "sensor is re-glued between days). The champion of each force (★) is the best registered model "
    "(second table) on runs held out, the protocol that says how an estimator does on a run it has "
    "never seen."
)
REGISTERED_NOTE = (
    "Registered models: trained on every labelled revolution of the campaign (free rolling's Fy ≈ 0 "
    "and Fx ≈ 0 are labels too), so they cover the tire's whole operating range; this is what "
    "`tirelake estimate`, `export-onnx` and `models:/tire-f?@champion` use. NRMS pooled over all "
    "held-out revolutions (per-fold NRMS would divide a free-rolling fold's error by its tiny max|F|). "
    "90 % interval: conformal (MAPIE), calibrated on out-of-fold residuals of runs held out; its "
    "coverage is measured on folds of runs never used to calibrate it, and on each day with the "
    "leave-one-day-out model and an interval calibrated on the other days; the least covered "
    "maneuver shows where one width per force misses (a force near zero on most revolutions, Fx "
    "outside the driving runs, gets a width that covers those and not the few that carry it). Out "
    "of domain: share of "
    "held-out revolutions above the domain threshold of a check fitted without them (≈ 1 % expected "
    "on runs like the training runs)."
)


@dataclass(frozen=True)
class Row:
    force: str
    method: str
    metrics: dict[str, Any]

    def protocol(self, name: str, stat: str = "nrms_mean") -> float:
        return float(self.metrics.get("protocols", {}).get(name, {}).get(stat, math.nan))

    def registered(self, name: str, *path: str) -> float:
        """A number of the registered role's ``name`` protocol, by its path (``"interval", "coverage"``)."""
        value: Any = self.metrics.get("registered", {}).get("protocols", {}).get(name, {})
        for key in path:
            value = value.get(key, {}) if isinstance(value, dict) else {}
        return float(value) if isinstance(value, (int, float)) else math.nan

    @property
    def half_width_n(self) -> float:
        return float(self.metrics.get("registered", {}).get("interval", {}).get("half_width_n", math.nan))


def load_rows(models_dir: Path) -> list[Row]:
    """Every trained (force, method), in the paper's order (Fz, Fy, Fx; NN, RF, RNN, then ours)."""
    files = sorted(models_dir.glob("*-*/metrics.json")) if models_dir.is_dir() else []
    if not files:
        raise BadInputError(f"{models_dir}: no <force>-<method>/metrics.json; run `tirelake train` first")
    rows = []
    for path in files:
        metrics = json.loads(path.read_text())
        rows.append(Row(metrics["force"], metrics["method"], metrics))

    def order(row: Row) -> tuple[int, int, str]:
        f = FORCE_ORDER.index(row.force) if row.force in FORCE_ORDER else 9
        m = METHOD_ORDER.index(row.method) if row.method in METHOD_ORDER else 9
        return f, m, row.method

    return sorted(rows, key=order)


def champions(rows: list[Row], protocol: str = "grouped") -> dict[str, str]:
    """Per force, the method with the lowest NRMS under ``protocol``: the registered role's pooled NRMS
    where it ran that protocol (as ``tracking.set_champion`` chooses), else the paper role's mean."""
    best: dict[str, tuple[float, str]] = {}
    for row in rows:
        value = row.registered(protocol, "nrms_pooled")
        if not math.isfinite(value):
            value = row.protocol(protocol)
        if math.isfinite(value) and (row.force not in best or value < best[row.force][0]):
            best[row.force] = (value, row.method)
    return {force: method for force, (_, method) in best.items()}


def _num(value: float, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "—"


def folds_requested(rows: list[Row], protocol: str) -> str:
    """The folds ``protocol`` was asked for (train.n_splits: "10"), as the table's labels say it;
    "k" when the rows disagree or do not say."""
    asked = {r.metrics.get("protocols", {}).get(protocol, {}).get("n_splits_requested") for r in rows}
    return str(asked.pop()) if len(asked) == 1 and None not in asked else "k"


def markdown(rows: list[Row], champion_protocol: str = "grouped") -> str:
    campaigns = sorted({str(r.metrics.get("campaign")) for r in rows})
    best = champions(rows, champion_protocol)
    k_cv, k_grouped = folds_requested(rows, "kfold"), folds_requested(rows, "grouped")
    lines = [
        f"# Tire-force estimators: NRMS (the paper's Table 2) — campaign {', '.join(campaigns)}",
        "",
        "| Force | Method | Training time (s) / data size | Test NRMS (%) "
        f"| {k_cv}-fold CV NRMS (%) min / mean / max | Runs held out NRMS (%) | Day held out NRMS (%) "
        "| Test RMSE (N) | Paper: time (s) / size | Paper: NRMS (%) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        m = row.metrics
        paper = TABLE2.get((row.force, row.method))
        star = " ★" if best.get(row.force) == row.method else ""
        cv = " / ".join(_num(row.protocol("kfold", s)) for s in ("nrms_min", "nrms_mean", "nrms_max"))
        lines.append(
            f"| {row.force} | {METHOD_NAMES.get(row.method, row.method)}{star} "
            f"| {_num(float(m.get('train_seconds', math.nan)))} / {m.get('data_size', '—')} "
            f"| {_num(float(m.get('test_nrms', math.nan)))} | {cv} "
            f"| {_num(row.protocol('grouped'))} | {_num(row.protocol('lodo'))} "
            f"| {_num(float(m.get('test_rmse_n', math.nan)), 0)} "
            f"| {f'{paper[0]:.2f} / {paper[1]}' if paper else '—'} | {f'{paper[2]:.2f}' if paper else '—'} |"
        )
    lines += [
        "",
        "Paper's 10-fold cross-validation of the NN (Fig. 17), NRMS min / mean / max (%): "
        + "; ".join(f"{f} {lo:.2f} / {mean:.2f} / {hi:.2f}" for f, (lo, mean, hi) in CV.items())
        + ".",
    ]
    notes: dict[tuple[str, str], set[str]] = {}
    for r in rows:
        for protocol, summary in r.metrics.get("protocols", {}).items():
            if summary.get("note"):
                notes.setdefault((protocol, str(summary["note"])), set()).add(r.force)
    lines += [
        "",
        f"* {NRMS_NOTE}",
        f"* {PROTOCOL_NOTE.format(cv=k_cv, grouped=k_grouped)}",
        "* Training time: the paper split's fit on this machine (2 cores); the paper's on an Intel i5-8250U "
        "laptop. Data size: revolutions used for that force (RNN: sequences of 10 revolutions).",
    ]
    names = {
        "paper": "test split",
        "kfold": f"{k_cv}-fold CV",
        "grouped": "runs held out",
        "lodo": "day held out",
    }
    lines += [
        f"* {', '.join(sorted(forces))}, {names.get(protocol, protocol)}: {note}."
        for (protocol, note), forces in sorted(notes.items())
    ]
    lines += registered_markdown(rows, best)
    return "\n".join(lines) + "\n"


def _pct(value: float) -> str:
    return _num(100 * value, 1)


def _least_covered(registered: dict[str, Any]) -> str:
    """The maneuver whose held-out revolutions the interval covers least: "26.5 (driving)".

    Why in the table: one width per force is calibrated on all revolutions, and a force that is
    near zero on most of them (Fx outside the driving runs) gets a width that covers those and
    misses the few that carry the force; the overall coverage does not show it.
    """
    interval = registered.get("protocols", {}).get("grouped", {}).get("interval") or {}
    by_maneuver = interval.get("by_maneuver") or {}
    if not by_maneuver:
        return "—"
    maneuver = min(by_maneuver, key=by_maneuver.get)
    return f"{_pct(float(by_maneuver[maneuver]))} ({maneuver})"


def registered_markdown(rows: list[Row], best: dict[str, str]) -> list[str]:
    """The second table: the registered (whole-range) models, their intervals and domain checks."""
    rows = [r for r in rows if r.metrics.get("registered")]
    if not rows:
        return []
    lines = [
        "",
        "## The registered models (whole operating range) and how far to trust them",
        "",
        "| Force | Method | Data size | Runs held out NRMS (%) | Day held out NRMS (%) "
        "| 90 % interval ± (N) | Coverage, runs held out (%) | Least covered maneuver, runs held out (%) "
        "| Mean width, runs held out (N) | Coverage, day held out (%) "
        "| Out of domain, runs / day held out (%) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        reg = row.metrics["registered"]
        star = " ★" if best.get(row.force) == row.method else ""
        lines.append(
            f"| {row.force} | {METHOD_NAMES.get(row.method, row.method)}{star} | {reg.get('data_size', '—')} "
            f"| {_num(row.registered('grouped', 'nrms_pooled'))} "
            f"| {_num(row.registered('lodo', 'nrms_pooled'))} "
            f"| {_num(row.half_width_n, 0)} | {_pct(row.registered('grouped', 'interval', 'coverage'))} "
            f"| {_least_covered(reg)} "
            f"| {_num(row.registered('grouped', 'interval', 'width_mean_n'), 0)} "
            f"| {_pct(row.registered('lodo', 'interval', 'coverage'))} "
            f"| {_pct(row.registered('grouped', 'out_of_domain_share'))} / "
            f"{_pct(row.registered('lodo', 'out_of_domain_share'))} |"
        )
    sizes = rows[0].metrics["registered"].get("by_maneuver") or {}
    if sizes:
        lines += ["", "Revolutions by maneuver: " + ", ".join(f"{m} {n}" for m, n in sizes.items()) + "."]
    lines += ["", f"* {REGISTERED_NOTE}"]
    return lines


def metrics_document(rows: list[Row], champion_protocol: str = "grouped") -> dict[str, Any]:
    """Small, nested, diffable: ``dvc metrics show`` / ``dvc metrics diff`` read this."""
    out: dict[str, Any] = {"nrms": {}, "train_seconds": {}, "champion": champions(rows, champion_protocol)}
    for row in rows:
        key = f"{row.force}/{row.method}"
        out["nrms"][key] = {
            "paper_split": round(float(row.metrics.get("test_nrms", math.nan)), 4),
            **{f"{p}_mean": round(row.protocol(p), 4) for p in ("kfold", "grouped", "lodo")},
        }
        out["train_seconds"][key] = round(float(row.metrics.get("train_seconds", math.nan)), 3)
        if row.metrics.get("registered"):
            out.setdefault("registered", {})[key] = {
                "grouped_nrms": round(row.registered("grouped", "nrms_pooled"), 4),
                "lodo_nrms": round(row.registered("lodo", "nrms_pooled"), 4),
                "interval_half_width_n": round(row.half_width_n, 2),
                "coverage_runs_held_out": round(row.registered("grouped", "interval", "coverage"), 4),
                "width_mean_runs_held_out_n": round(row.registered("grouped", "interval", "width_mean_n"), 2),
                "coverage_day_held_out": round(row.registered("lodo", "interval", "coverage"), 4),
                "out_of_domain_runs_held_out": round(row.registered("grouped", "out_of_domain_share"), 4),
                "out_of_domain_day_held_out": round(row.registered("lodo", "out_of_domain_share"), 4),
            }
    return out
