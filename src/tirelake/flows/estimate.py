"""The Prefect flow ``estimate-forces``: the estimate step (``tirelake.steps.estimate``) as a task.

The flow adds the run's NRMS against the Flat-Trac and its summary as artifacts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from prefect import flow, task
from prefect.cache_policies import NO_CACHE

from tirelake.models.dataset import FORCES
from tirelake.online.models import DEFAULT_MODEL_URI
from tirelake.steps.estimate import DEFAULT_CHUNK, estimate_run


def _cell(value: Any) -> Any:
    """A table artifact's cell: floats to 3 decimals, NaN (a model without intervals) as empty."""
    if not isinstance(value, float):
        return value
    return round(value, 3) if np.isfinite(value) else None


@task(name="estimate-run", cache_policy=NO_CACHE, task_run_name="estimate-{tdms}")
def estimate_task(tdms: str, options: dict[str, Any]) -> dict[str, Any]:
    result = estimate_run(Path(tdms), **options)
    return result.summary()


@flow(name="estimate-forces", log_prints=True)
def estimate_forces(
    tdms: str,
    dat: str | None = None,
    out: str | None = None,
    model_uri: str = DEFAULT_MODEL_URI,
    forces: list[str] | None = None,
    campaign_yaml: str | None = None,
    chunk_samples: int = DEFAULT_CHUNK,
) -> dict[str, Any]:
    """Online Fx, Fy, Fz per revolution of one raw run with the registered champions (see estimate_run)."""
    from prefect.artifacts import create_markdown_artifact, create_table_artifact

    options: dict[str, Any] = {
        "dat": Path(dat) if dat else None,
        "out": Path(out) if out else None,
        "model_uri": model_uri,
        "forces": tuple(forces or FORCES),
        "campaign_yaml": Path(campaign_yaml) if campaign_yaml else None,
        "chunk_samples": chunk_samples,
    }
    summary = estimate_task(tdms, options)
    if summary.get("nrms"):
        rows = [
            {"force": force, **{k: _cell(v) for k, v in s.items()}} for force, s in summary["nrms"].items()
        ]
        create_table_artifact(
            key="estimate-forces-nrms",
            table=rows,
            description="NRMS, 90 % interval coverage and width, out-of-domain share vs the Flat-Trac",
        )
    outside = summary["out_of_domain"]["any"]
    create_markdown_artifact(
        key="estimate-forces-summary",
        markdown=(
            f"**{summary['run']}**: {summary['revolutions']} revolutions, {summary['usable']} usable, "
            f"{summary['flagged']} flagged, {outside} of the usable out of domain → `{summary['out']}`"
        ),
    )
    print(
        f"{summary['run']}: {summary['revolutions']} revolutions ({summary['usable']} usable, "
        f"{outside} out of domain) → {summary['out']}"
    )
    return summary


__all__ = ["estimate_forces", "estimate_task"]
