"""The calibration-effect step: the fast methods on corrected and on uncorrected windows.

What ``tirelake calibration-effect`` (and so the DVC stage ``calibration-effect``) calls. The
comparison itself is ``tirelake.report.calibration_effect`` (windows turned back with each run's
own correction, the same folds); this module reads the campaign's revolutions and
``sensor_calibration`` from the lake and the corrected side the train stages already measured.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from tirelake.config import resolve
from tirelake.features.params import window_points
from tirelake.lake.location import resolve_lake
from tirelake.models.fitting import FitProgress, default_workers


def default_target(params: dict[str, Any]) -> Path:
    """Where the comparison goes by default (the report reads it there)."""
    return resolve(Path(params["report"]["out"]) / "calibration_effect.json")


def measure_campaign(
    params: dict[str, Any],
    *,
    lake: str | None = None,
    campaign: str | None = None,
    models: Path | None = None,
    on_progress: Callable[[FitProgress], None] | None = None,
) -> dict[str, Any]:
    """The comparison document of one campaign of ``lake`` (default ``train.lake``), reusing the
    corrected numbers of ``models`` (default ``train.out``) where they are the same experiment."""
    from tirelake.features import installation
    from tirelake.lake.scan import scan_table
    from tirelake.report import calibration_effect
    from tirelake.steps.train import revolutions_for
    from tirelake.steps.train_params import TrainParams

    settings = TrainParams.from_params(params)
    train = settings.section  # the core's comparison reads the section as it is
    where = resolve_lake(lake or settings.lake)
    revolutions, name, data_hash = revolutions_for(where, campaign, window_points(params))
    installation.register()
    calibration = scan_table(where, installation.TABLE, campaign=name).collect()
    methods = [m for m in settings.methods if m in calibration_effect.METHODS]
    trained = resolve(models or settings.out)
    known = calibration_effect.trained_corrected(trained, revolutions, data_hash, train, methods)
    document = calibration_effect.measure(
        revolutions,
        calibration,
        train,
        methods=methods,
        workers=default_workers(settings.workers),
        on_progress=on_progress,
        corrected=known,
    )
    document["campaign"] = name
    return document


__all__ = ["default_target", "measure_campaign"]
