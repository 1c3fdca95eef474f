"""The flow ``tire-force-pipeline``: its parameters checked before any work, and the ``report`` flow.

The pipeline's end-to-end runs are in test_dask.py (the default runner against a Dask cluster) and
test_serve.py (served, through ``prefect deployment run --watch``, where the wrong parameters
below are also seen to fail the flow run with their message).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tirelake.config import DEFAULTS
from tirelake.errors import BadInputError
from tirelake.flows.pipeline import check_inputs, parse_task_runner


def test_a_missing_campaign_folder_is_named(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match=r"the campaign folder .*nope does not exist"):
        check_inputs(str(tmp_path / "nope"), params=DEFAULTS)
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(BadInputError, match=r"is a file, not a campaign folder"):
        check_inputs(str(tmp_path / "file.txt"), params=DEFAULTS)
    with pytest.raises(BadInputError, match=r"has no campaign.yaml"):
        check_inputs(str(tmp_path), params=DEFAULTS)


def test_unknown_forces_methods_and_runners_are_named(smoke_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match=r"unknown method 'svm': choose from nn, rf, rnn, gbm, physics"):
        check_inputs(str(smoke_dir), methods=["nn", "svm"], params=DEFAULTS)
    with pytest.raises(BadInputError, match=r"unknown methods 'svm', 'knn'"):
        check_inputs(str(smoke_dir), methods="svm,knn", params=DEFAULTS)
    with pytest.raises(BadInputError, match=r"unknown force 'Mz': choose from Fx, Fy, Fz"):
        check_inputs(str(smoke_dir), forces=["Mz"], params=DEFAULTS)
    with pytest.raises(BadInputError, match=r"task_runner 'ray' is neither 'dask'"):
        check_inputs(str(smoke_dir), task_runner="ray", params=DEFAULTS)
    with pytest.raises(BadInputError, match=r"the lake 'gs://bucket/lake' is a URL"):
        check_inputs(str(smoke_dir), lake="gs://bucket/lake", params=DEFAULTS)
    (tmp_path / "lakefile").write_text("x")
    with pytest.raises(BadInputError, match=r"is a file, not a folder"):
        check_inputs(str(smoke_dir), lake=str(tmp_path / "lakefile"), params=DEFAULTS)


def test_parameters_resolve_to_paths_names_and_a_runner(smoke_dir: Path, tmp_path: Path) -> None:
    inputs = check_inputs(
        str(smoke_dir), str(tmp_path / "lake"), "Fz, Fx", ["physics", "nn", "physics"], None, params=DEFAULTS
    )
    assert inputs.campaign_dir == smoke_dir.resolve()
    assert inputs.campaign_id.endswith("smoke")
    assert inputs.lake == (tmp_path / "lake").resolve()
    assert inputs.forces == ["Fz", "Fx"] and inputs.methods == ["physics", "nn"]
    assert inputs.runner.kind == "default"
    assert inputs.report_out.parts[-2:] == ("pipeline", inputs.campaign_id)
    defaults = check_inputs(str(smoke_dir), params=DEFAULTS)
    assert defaults.forces == DEFAULTS["train"]["forces"] and defaults.methods == DEFAULTS["train"]["methods"]

    assert parse_task_runner("dask").kind == "local"
    assert parse_task_runner("DEFAULT").kind == "default"
    assert parse_task_runner("10.0.0.5:8786").address == "tcp://10.0.0.5:8786"
    assert parse_task_runner("tcp://sched.lab:8786").address == "tcp://sched.lab:8786"


def test_the_report_covers_the_chosen_pairs_only(tmp_path: Path) -> None:
    """What report_task hands build_report when a run trained only some (force, method) pairs: links to
    those pairs' outputs (the report's own run is in the served pipeline test, test_serve.py)."""
    from tirelake.steps.report import select_models, wanted_pairs

    models = tmp_path / "models"
    for force, method in [("Fx", "physics"), ("Fz", "physics"), ("Fz", "nn")]:
        (models / f"{force}-{method}").mkdir(parents=True)
        (models / f"{force}-{method}" / "metrics.json").write_text(
            json.dumps({"force": force, "method": method})
        )
    assert wanted_pairs(models, ["Fz"], ["physics", "nn"]) == [("Fz", "physics"), ("Fz", "nn")]
    assert sorted(wanted_pairs(models, None, ["physics"])) == [("Fx", "physics"), ("Fz", "physics")]
    assert sorted(wanted_pairs(models, ["Fz"], None)) == [("Fz", "nn"), ("Fz", "physics")]
    chosen = select_models(models, [("Fz", "physics")], tmp_path / "chosen")
    assert [p.name for p in chosen.iterdir()] == ["Fz-physics"]
    assert (chosen / "Fz-physics").resolve() == (models / "Fz-physics").resolve()
    with pytest.raises(BadInputError, match=r"no training output for Fy-physics"):
        select_models(models, [("Fy", "physics")], tmp_path / "other")
    with pytest.raises(BadInputError, match=r"no training output for forces \['Fy'\]"):
        wanted_pairs(models, ["Fy"], None)
