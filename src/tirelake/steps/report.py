"""The report step: read the training outputs (and the lake for conditions), write ``reports/``.

What ``tirelake report`` (and so the DVC stage ``report``) and the Prefect flow ``report`` call:
``ReportParams.from_params`` resolves the defaults once (the CLI's from ``train.out`` /
``report.out``, the flows' from their own area ``flows``), ``build_report`` writes.

Outputs (what the DVC stage ``report`` declares):

* ``nrms_table.md`` — the paper's Table 2 shape with our protocols and the paper's numbers;
* ``metrics.json`` — nested NRMS per (force, method) and protocol, for ``dvc metrics show/diff``;
* ``figures/*.png`` — Figs. 15, 17, 8-14/16 and 18-20;
* ``plots/*.csv`` — the same data for ``dvc plots show`` (declared in dvc.yaml).
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import polars as pl

from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError
from tirelake.features.params import window_points
from tirelake.lake.location import Lake, S3Lake, resolve_lake
from tirelake.report import calibration_effect, figures, installations
from tirelake.report.table import Row, champions, load_rows, markdown, metrics_document


@dataclass
class Report:
    markdown: str
    table_path: Path
    metrics_path: Path
    figures: list[Path]
    plots: list[Path]


@dataclass(frozen=True)
class ReportParams:
    """Everything a report reads, resolved once from params.yaml (paths absolute)."""

    models: Path  # the training outputs: <models>/<force>-<method>/
    out: Path  # the report's folder (the flows: the folder of the campaigns' reports)
    lake: Lake  # for the test conditions in the figures and the sensor's installations
    champion_protocol: str
    n_points: int  # values per window and axis (featurize's window / step + 1)
    figure_method: str
    calibration_effect_json: Path | None

    @classmethod
    def from_params(cls, params: dict[str, Any] | None = None, *, flows: bool = False) -> ReportParams:
        """The DVC stage's and the CLI's defaults (``train.out``, ``report.out``, ``train.lake``),
        or with ``flows`` the Prefect flows' own area (``flows``: never what DVC versions; each
        campaign's report goes to ``<flows.reports>/<campaign id>/``)."""
        params = params if params is not None else load_params()
        train, report = params["train"], params["report"]
        area = (
            params["flows"]
            if flows
            else {"models": train["out"], "reports": report["out"], "lake": train["lake"]}
        )
        return cls(
            models=resolve(area["models"]),
            out=resolve(area["reports"]),
            lake=resolve_lake(area["lake"]),
            champion_protocol=train["champion_protocol"],
            n_points=window_points(params),
            figure_method=report["figure_method"],
            calibration_effect_json=None
            if flows
            else resolve(Path(report["out"]) / "calibration_effect.json"),
        )

    def choose(
        self, *, models: Path | None = None, out: Path | None = None, lake: str | None = None
    ) -> ReportParams:
        """The same with a caller's folders where given (made absolute against the project)."""
        return replace(
            self,
            models=resolve(models) if models else self.models,
            out=resolve(out) if out else self.out,
            lake=resolve_lake(lake) if lake else self.lake,
        )


def _revolutions(lake: Lake | None, campaign: str, n_points: int) -> pl.DataFrame | None:
    if lake is None:
        return None
    if isinstance(lake, S3Lake):
        if not lake.list_folders("revolutions"):
            return None
    elif not (lake / "revolutions").is_dir():
        return None
    from tirelake.features.table import register_revolutions
    from tirelake.lake.scan import scan_table

    register_revolutions(n_points)
    cols = [
        "campaign", "day", "run", "revolution", "slip_angle_deg", "profile", "t_center_s", "torque_nm",
        "load_setpoint_n",  # Fig. 15: one branch per cornering load
    ]  # fmt: skip
    return scan_table(lake, "revolutions", campaign=campaign, columns=cols).collect()


def campaign_rows(models_dir: Path, campaign: str | None = None) -> tuple[list[Row], str]:
    """The training outputs in ``models_dir`` of ``campaign``, or of the one campaign they are of,
    and its id: a report is of one campaign (a mix would put two tires in one table)."""
    rows = load_rows(models_dir)
    campaigns = sorted({str(r.metrics["campaign"]) for r in rows})
    if campaign is not None:
        if campaign not in campaigns:
            raise BadInputError(
                f"{models_dir}: no training output of campaign {campaign!r} "
                f"(there are: {', '.join(campaigns) or 'none'}); train it first"
            )
        return [r for r in rows if str(r.metrics["campaign"]) == campaign], campaign
    if len(campaigns) != 1:
        raise BadInputError(
            f"{models_dir}: training outputs of several campaigns ({', '.join(campaigns)}); "
            "report one campaign at a time"
        )
    return rows, campaigns[0]


def build_report(
    models_dir: Path,
    out_dir: Path,
    lake: Lake | None = None,
    *,
    champion_protocol: str | None = None,
    n_points: int | None = None,
    figure_method: str | None = None,
    calibration_effect_json: Path | None = None,
    campaign: str | None = None,
) -> Report:
    """The report of ``models_dir``'s training outputs (of ``campaign`` only, when given); with the
    lake, the conditions and the sensor's installations; with ``calibration_effect_json``
    (``tirelake calibration-effect``), the corrected-vs-uncorrected table. The knobs not given are
    params.yaml's (``ReportParams``)."""
    if champion_protocol is None or n_points is None or figure_method is None:
        defaults = ReportParams.from_params()
        champion_protocol = champion_protocol or defaults.champion_protocol
        n_points = n_points or defaults.n_points
        figure_method = figure_method or defaults.figure_method
    rows, chosen = campaign_rows(models_dir, campaign)
    out_dir.mkdir(parents=True, exist_ok=True)
    fig_dir, plot_dir = out_dir / "figures", out_dir / "plots"
    text = markdown(rows, champion_protocol)
    document = metrics_document(rows, champion_protocol)
    written: list[Path] = []
    plots: list[Path] = []
    if calibration_effect_json is not None and calibration_effect_json.is_file():
        effect = json.loads(calibration_effect_json.read_text(encoding="utf-8"))
        text += "\n" + calibration_effect.markdown(effect)
        document["calibration_effect"] = {
            f"{r['force']}/{r['method']}": {"corrected": r["corrected"], "uncorrected": r["uncorrected"]}
            for r in effect["rows"]
        }
    mounts = installations.read(lake, chosen)
    if mounts is not None:
        text += "\n" + installations.markdown(mounts)
        written.append(installations.figure(mounts, fig_dir / "installation.png"))
        plots.append(installations.write_csv(mounts, plot_dir / "installation.csv"))
    table_path = out_dir / "nrms_table.md"
    table_path.write_text(text, encoding="utf-8")
    metrics_path = out_dir / "metrics.json"
    metrics_path.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")

    revolutions = _revolutions(lake, chosen, n_points)
    best = champions(rows, champion_protocol)
    folds: dict[tuple[str, str], dict[str, list[float]]] = {}
    paper_preds: dict[str, dict[str, pl.DataFrame]] = {}
    for row in rows:
        folder = models_dir / f"{row.force}-{row.method}"
        folds[(row.force, row.method)] = json.loads((folder / "folds.json").read_text())
        preds = pl.read_parquet(folder / "predictions.parquet")
        paper_preds.setdefault(row.force, {})[row.method] = preds.filter(pl.col("protocol") == "paper")

    written.append(figures.cv_boxplot(folds, fig_dir / "fig17_cv_boxplot.png"))
    for force, by_method in paper_preds.items():
        method = figure_method if figure_method in by_method else best.get(force, next(iter(by_method)))
        preds = figures.with_conditions(by_method[method], revolutions)
        written.append(
            figures.estimates_by_condition(force, method, preds, fig_dir / f"estimates_{force}_{method}.png")
        )
        if len(by_method) > 1:
            written.append(figures.method_comparison(force, by_method, fig_dir / f"methods_{force}.png"))
        if force == "Fy":
            written.append(figures.fy_vs_slip(preds, fig_dir / "fig15_fy_vs_slip.png"))
            if "slip_angle_deg" in preds.columns:
                path = plot_dir / "fy_vs_slip.csv"
                path.parent.mkdir(parents=True, exist_ok=True)
                preds.select(
                    "slip_angle_deg",
                    pl.col("measured_n").alias("fy_measured_n"),
                    pl.col("estimated_n").alias("fy_estimated_n"),
                ).sort("slip_angle_deg").write_csv(path)
                plots.append(path)
        comparison = None
        for m, frame in by_method.items():
            part = frame.sort(["day", "run", "revolution"]).select(
                "day", "run", "revolution", "measured_n", pl.col("estimated_n").alias(m)
            )
            comparison = (
                part
                if comparison is None
                else comparison.join(part.drop("measured_n"), on=["day", "run", "revolution"], how="inner")
            )
        if comparison is not None:
            path = plot_dir / f"estimates_{force}.csv"
            path.parent.mkdir(parents=True, exist_ok=True)
            comparison.with_row_index("test_revolution").drop("day", "run", "revolution").write_csv(path)
            plots.append(path)
    rows_cv = [
        {"label": f"{force}/{method}", "force": force, "method": method, "fold": k, "nrms": v}
        for (force, method), by_protocol in folds.items()
        for k, v in enumerate(by_protocol.get("kfold", []))
    ]
    path = plot_dir / "cv_folds.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    pl.DataFrame(rows_cv).write_csv(path)
    plots.append(path)
    by_method_rows = [
        {"label": f"{r.force}/{r.method}", "protocol": p, "nrms": r.protocol(p)}
        for r in rows
        for p in ("kfold", "grouped", "lodo")
    ] + [
        {
            "label": f"{r.force}/{r.method}",
            "protocol": "paper split",
            "nrms": float(r.metrics.get("test_nrms")),
        }
        for r in rows
    ]
    path = plot_dir / "nrms_by_method.csv"
    pl.DataFrame(by_method_rows).write_csv(path)
    plots.append(path)
    return Report(text, table_path, metrics_path, written, plots)


def report(
    settings: ReportParams,
    campaign: str | None = None,
    *,
    models: Path | None = None,
    out: Path | None = None,
) -> Report:
    """``build_report`` with the settings' knobs: of ``models`` (default the settings') into ``out``
    (default the settings'; the DVC stage's report)."""
    return build_report(
        models or settings.models,
        out or settings.out,
        settings.lake,
        champion_protocol=settings.champion_protocol,
        n_points=settings.n_points,
        figure_method=settings.figure_method,
        calibration_effect_json=settings.calibration_effect_json,
        campaign=campaign,
    )


def report_pairs(
    settings: ReportParams,
    forces: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    out: Path | None = None,
) -> Report:
    """The report of the (force, method) pairs a run trained (all of ``settings.models`` when
    neither is given) into ``out`` (default ``<settings.out>/<campaign id>``).

    The models folder may also hold (force, method) outputs of an earlier, wider training, which a
    report of this run must not mix in: the selection is a temporary folder of links to the chosen
    ``<force>-<method>/`` folders, so ``build_report`` reads exactly those.
    """
    with tempfile.TemporaryDirectory(prefix="tirelake-report-") as scratch:
        source = settings.models
        if forces or methods:
            source = select_models(source, wanted_pairs(source, forces, methods), Path(scratch) / "m")
        return report(settings, models=source, out=out or settings.out / campaign_rows(source)[1])


def select_models(models: Path, pairs: Sequence[tuple[str, str]], into: Path) -> Path:
    """A folder of links to the ``<force>-<method>/`` outputs of ``pairs`` (each must exist)."""
    into.mkdir(parents=True, exist_ok=True)
    missing = [f"{f}-{m}" for f, m in pairs if not (models / f"{f}-{m}" / "metrics.json").is_file()]
    if missing:
        raise BadInputError(
            f"{models}: no training output for {', '.join(missing)}; train it first "
            "(`tirelake train` or the train-models flow)"
        )
    for force, method in pairs:
        (into / f"{force}-{method}").symlink_to((models / f"{force}-{method}").resolve())
    return into


def wanted_pairs(
    models: Path, forces: Sequence[str] | None, methods: Sequence[str] | None
) -> list[tuple[str, str]]:
    """The (force, method) pairs a restricted report covers.

    Both given: every combination (each must have been trained). One given: the trained pairs
    of those forces (or methods).
    """
    if forces and methods:
        return [(f, m) for f in forces for m in methods]
    pairs = [
        (r.force, r.method)
        for r in load_rows(models)
        if (not forces or r.force in forces) and (not methods or r.method in methods)
    ]
    if not pairs:
        raise BadInputError(
            f"{models}: no training output for forces {list(forces or [])} / methods {list(methods or [])}"
        )
    return pairs


def campaign_models(campaign: str | None, params: dict[str, Any] | None = None) -> Path:
    """The flows' training outputs of ``campaign`` (an id or a campaign folder), or of the only
    campaign they hold: ``<flows.models>/<campaign id>/``."""
    from tirelake.rig.campaign import named_campaign

    params = params if params is not None else load_params()
    root = resolve(params["flows"]["models"])
    if campaign:
        return root / named_campaign(campaign)
    found = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
    if len(found) != 1:
        raise BadInputError(
            f"{root}: the flows' training outputs hold {', '.join(found) or 'no campaign yet'}; "
            "name one with -p campaign=… (or -p models=…)"
        )
    return root / found[0]


__all__ = [
    "Report",
    "ReportParams",
    "build_report",
    "campaign_models",
    "campaign_rows",
    "report",
    "report_pairs",
    "select_models",
    "wanted_pairs",
]
