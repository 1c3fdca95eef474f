"""The report from training outputs: the table's shape, the champion, metrics for DVC, figures."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from tirelake.errors import BadInputError
from tirelake.report.table import champions, load_rows
from tirelake.steps.report import build_report


def _write_outputs(
    models: Path,
    force: str,
    method: str,
    nrms: dict[str, float],
    seconds: float,
    size: int,
    registered: dict | None = None,
    n_splits: int = 10,
) -> None:
    folder = models / f"{force}-{method}"
    folder.mkdir(parents=True)
    protocols = {
        p: {
            "nrms_mean": v,
            "nrms_min": v * 0.8,
            "nrms_max": v * 1.3,
            "note": "",
            "n_splits_requested": n_splits,
        }
        for p, v in nrms.items()
    }
    if force == "Fx":
        protocols["grouped"]["note"] = "only 4 runs for 10 folds: reduced to 4 folds (leave one run out)"
    metrics = {
        "force": force,
        "method": method,
        "campaign": "c1",
        "data_size": size,
        "protocols": protocols,
        "test_nrms": nrms["kfold"] * 1.1,
        "train_seconds": seconds,
        "test_rmse_n": 42.0,
    }
    if registered is not None:
        metrics["registered"] = registered
    (folder / "metrics.json").write_text(json.dumps(metrics))
    (folder / "folds.json").write_text(
        json.dumps({"kfold": list(np.linspace(nrms["kfold"] * 0.8, nrms["kfold"] * 1.3, n_splits))})
    )
    rng = np.random.default_rng(0)
    n = 40
    measured = rng.uniform(2000, 6000, n)
    frame = pl.DataFrame(
        {
            "campaign": ["c1"] * n,
            "day": [dt.date(2019, 6, 10)] * n,
            "run": [f"r{i % 4}" for i in range(n)],
            "revolution": list(range(n)),
            "maneuver": ["cornering" if force == "Fy" else "free_rolling"] * n,
            "speed_kph": [60.0] * n,
            "fold": [0] * n,
            "measured_n": measured,
            "estimated_n": measured + rng.normal(0, 30, n),
            "protocol": ["paper"] * n,
        }
    ).with_columns((pl.col("estimated_n") - pl.col("measured_n")).alias("residual_n"))
    frame.write_parquet(folder / "predictions.parquet")


@pytest.fixture
def models(tmp_path: Path) -> Path:
    root = tmp_path / "models"
    for force in ("Fx", "Fy", "Fz"):
        _write_outputs(root, force, "nn", {"kfold": 1.0, "grouped": 2.0, "lodo": 3.0}, 2.5, 100)
        _write_outputs(
            root, force, "rf", {"kfold": 0.9, "grouped": 2.5 if force != "Fy" else 1.5, "lodo": 2.0}, 0.5, 100
        )
    return root


def test_table_has_the_papers_shape_and_numbers(models: Path, tmp_path: Path) -> None:
    report = build_report(models, tmp_path / "reports")
    lines = report.markdown.splitlines()
    rows = [line for line in lines if line.startswith(("| Fx |", "| Fy |", "| Fz |"))]
    assert [r.split("|")[1].strip() for r in rows] == [
        "Fz",
        "Fz",
        "Fy",
        "Fy",
        "Fx",
        "Fx",
    ]  # the paper's order
    fz_nn = next(r for r in rows if r.startswith("| Fz | Neural network"))
    cells = [c.strip() for c in fz_nn.split("|")[1:-1]]
    assert cells[2] == "2.50 / 100"  # training time / data size
    assert cells[3] == "1.10"  # test NRMS
    assert cells[4] == "0.80 / 1.00 / 1.30"  # CV min / mean / max
    assert cells[5] == "2.00" and cells[6] == "3.00"  # grouped, LODO
    assert cells[8] == "1499.99 / 6833" and cells[9] == "0.81"  # the paper's own numbers
    assert "★" in fz_nn  # grouped 2.0 beats the forest's 2.5
    assert "★" in next(r for r in rows if r.startswith("| Fy | Random forest"))
    assert "without the mean and the root" in report.markdown
    assert "Fx, runs held out: only 4 runs" in report.markdown


def test_the_labels_say_how_many_folds_were_asked_for(tmp_path: Path) -> None:
    """train.n_splits is a parameter: a 3-fold run must not be labelled as the paper's 10 folds."""
    root = tmp_path / "models"
    for force in ("Fy", "Fz"):
        _write_outputs(root, force, "nn", {"kfold": 1.0, "grouped": 2.0, "lodo": 3.0}, 2.5, 100, n_splits=3)
    text = build_report(root, tmp_path / "reports").markdown
    assert "| 3-fold CV NRMS (%) min / mean / max |" in text and "3-fold CV: random folds" in text
    assert "grouped 3-fold" in text and "| 10-fold CV NRMS" not in text
    assert "Paper's 10-fold cross-validation of the NN" in text  # the paper's own stays its own


def test_metrics_json_is_nested_for_dvc(models: Path, tmp_path: Path) -> None:
    report = build_report(models, tmp_path / "reports")
    doc = json.loads(report.metrics_path.read_text())
    assert doc["nrms"]["Fy/rf"]["grouped_mean"] == 1.5
    assert doc["champion"] == {"Fx": "nn", "Fy": "rf", "Fz": "nn"}
    assert champions(load_rows(models)) == doc["champion"]


def test_figures_and_plot_data_are_written(models: Path, tmp_path: Path) -> None:
    report = build_report(models, tmp_path / "reports")
    names = {p.name for p in report.figures}
    assert {"fig17_cv_boxplot.png", "estimates_Fz_nn.png", "methods_Fy.png"} <= names
    assert all(p.stat().st_size > 5000 for p in report.figures)
    folds = pl.read_csv(tmp_path / "reports" / "plots" / "cv_folds.csv")
    assert folds.height == 60 and set(folds["label"]) == {
        f"{f}/{m}" for f in ("Fx", "Fy", "Fz") for m in ("nn", "rf")
    }
    estimates = pl.read_csv(tmp_path / "reports" / "plots" / "estimates_Fz.csv")
    assert estimates.columns == ["test_revolution", "measured_n", "nn", "rf"]


def _registered(pooled: float, coverage: float, width: float, ood: float) -> dict:
    by_maneuver = {"cornering": coverage - 0.1, "free_rolling": coverage + 0.05}
    interval = {"coverage": coverage, "width_mean_n": width, "n": 500, "by_maneuver": by_maneuver}
    return {
        "data_size": 500,
        "maneuvers": "all",
        "by_maneuver": {"cornering": 200, "free_rolling": 300},
        "interval": {"half_width_n": width / 2, "confidence": 0.9},
        "protocols": {
            "grouped": {"nrms_pooled": pooled, "interval": interval, "out_of_domain_share": ood},
            "lodo": {"nrms_pooled": 2 * pooled, "interval": {**interval, "coverage": 0.7},
                     "out_of_domain_share": 0.25},
        },
    }  # fmt: skip


def test_the_registered_models_table_and_their_champion(tmp_path: Path) -> None:
    root = tmp_path / "models"
    # the paper's role prefers the forest on runs held out (2.0 < 2.5) ...
    _write_outputs(root, "Fy", "rf", {"kfold": 1.0, "grouped": 2.0, "lodo": 3.0}, 1.0, 100,
                   _registered(4.0, 0.905, 812.0, 0.011))  # fmt: skip
    # ... the whole-range models prefer the network: the champion is the registered role's
    _write_outputs(root, "Fy", "nn", {"kfold": 1.0, "grouped": 2.5, "lodo": 3.0}, 1.0, 100,
                   _registered(3.0, 0.881, 640.0, 0.02))  # fmt: skip
    report = build_report(root, tmp_path / "reports")
    assert champions(load_rows(root)) == {"Fy": "nn"}
    assert "## The registered models" in report.markdown
    nn_row = next(
        line for line in report.markdown.splitlines()
        if line.startswith("| Fy | Neural network") and "| 500 |" in line
    )  # fmt: skip
    cells = [c.strip() for c in nn_row.split("|")[1:-1]]
    assert "★" in cells[1]
    assert cells[2:] == [
        "500",
        "3.00",
        "6.00",
        "320",
        "88.1",
        "78.1 (cornering)",
        "640",
        "70.0",
        "2.0 / 25.0",
    ]
    assert "cornering 200, free_rolling 300" in report.markdown
    doc = json.loads(report.metrics_path.read_text())
    assert doc["champion"] == {"Fy": "nn"}
    assert doc["registered"]["Fy/rf"]["coverage_runs_held_out"] == 0.905
    assert doc["registered"]["Fy/nn"]["out_of_domain_day_held_out"] == 0.25


def test_no_training_outputs_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="run `tirelake train` first"):
        build_report(tmp_path / "nothing", tmp_path / "reports")


def test_the_methods_figure_says_which_revolutions_it_draws_and_the_tables_nrms() -> None:
    """Issue 21: methods_Fy.png printed NRMS of a 63-revolution subset as if they were the table's."""
    from tirelake.models.metrics import nrms
    from tirelake.report.figures import KEYS, comparison_labels

    rng = np.random.default_rng(1)
    full = pl.DataFrame({
        "campaign": ["c"] * 50, "day": [dt.date(2019, 6, 10)] * 50, "run": ["r"] * 50,
        "revolution": list(range(50)), "measured_n": rng.uniform(-3000, 3000, 50),
    })  # fmt: skip
    nn = full.with_columns((pl.col("measured_n") + rng.normal(0, 80, 50)).alias("estimated_n"))
    rnn = full.with_columns((pl.col("measured_n") + rng.normal(0, 40, 50)).alias("estimated_n")).tail(20)
    merged = full.join(nn.select([*KEYS, pl.col("estimated_n").alias("nn")]), on=KEYS).join(
        rnn.select([*KEYS, pl.col("estimated_n").alias("rnn")]), on=KEYS
    )
    labels = comparison_labels({"nn": nn, "rnn": rnn}, merged)
    table_nn = nrms(nn["measured_n"], nn["estimated_n"])
    here_nn = nrms(merged["measured_n"], merged["nn"])
    assert here_nn != pytest.approx(table_nn, abs=0.005)  # the subset differs: both must be shown
    assert labels["nn"] == f"nn: {here_nn:.2f} % on these, {table_nn:.2f} % on its 50 (table)"
    assert labels["rnn"].endswith("on its 20 (table)")


def test_fig15_has_one_branch_per_cornering_load() -> None:
    from tirelake.report.figures import _fy_branches

    frame = pl.DataFrame({
        "slip_angle_deg": [-2.0, 0.0, 2.0, -2.0, 2.0, 0.0, 0.0],
        "load_setpoint_n": [2080.0, 2080.0, 2080.0, 6240.0, 6240.0, 3100.0, 5200.0],
        "maneuver": ["cornering"] * 5 + ["free_rolling"] * 2,
        "speed_kph": [60.0] * 7,
    })  # fmt: skip
    branches = _fy_branches(frame)
    assert [label for label, _ in branches] == ["Fz ≈ 2080 N", "Fz ≈ 6240 N", "α = 0 runs"]
    assert [part.height for _, part in branches] == [3, 2, 2]


def test_the_calibration_effect_table_says_na_for_a_protocol_the_campaign_cannot_run() -> None:
    from tirelake.report import calibration_effect

    nan = float("nan")
    document = {
        "runs": 3,
        "runs_corrected": 3,
        "installations": 1,
        "rows": [
            {
                "force": "Fz",
                "method": "nn",
                "uncorrected": {"paper": 0.61, "lodo": nan},
                "corrected": {"paper": 0.57, "lodo": nan},
            },
            {
                "force": "Fy",
                "method": "rf",
                "uncorrected": {"paper": 3.0, "lodo": 9.0},
                "corrected": {"paper": 2.0, "lodo": 3.0},
            },
        ],
    }
    text = calibration_effect.markdown(document)
    assert "| Fz | nn | 0.61 → 0.57 | n/a → n/a | n/a × |" in text
    assert "| Fy | rf | 3.00 → 2.00 | 9.00 → 3.00 | 1.5 × |" in text
