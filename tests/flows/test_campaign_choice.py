"""A lake holding two campaigns is normal: each step named a campaign (by id or by its folder, as
dvc.yaml names params.yaml ``ingest.campaign``) works on that one and leaves the other alone; a
step left to guess says which campaigns there are.

Also the note `tirelake ingest` gives when a campaign other than the pipeline's goes into the lake
dvc.yaml versions (the next `dvc repro` of ingest would remove it).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import typer
import yaml
from typer.testing import CliRunner

RUNS = ["d1_fr_v060_step", "d2_fr_v060_step", "d3_fr_v060_step"]  # free rolling on three days: Fz
OTHER_ID = "other-lab-campaign"


@pytest.fixture(scope="module")
def two(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two small campaigns (three runs of the smoke matrix each, the second under another id) in
    one lake, ingested."""
    from dataclasses import replace

    from tirelake.rig.simulator import default_campaign, simulate
    from tirelake.steps.ingest import ingest_campaign

    root = tmp_path_factory.mktemp("two-campaigns")
    first = simulate("smoke", seed=7, out=root / "campaigns" / "first", runs=RUNS).campaign_dir
    spec = replace(default_campaign("smoke"), campaign_id=OTHER_ID)
    other = simulate("smoke", seed=8, out=root / "campaigns" / "other", runs=RUNS, campaign=spec).campaign_dir
    lake = root / "lake"
    for folder in (first, other):
        ingest_campaign(folder, lake)
    return {"root": root, "first": first, "other": other, "lake": lake}


def _app(*modules: str) -> typer.Typer:
    import importlib

    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    for name in modules:
        importlib.import_module(f"tirelake.cli.{name}").register(app)
    return app


def _invoke(app: typer.Typer, args: list[str]) -> tuple[int, str]:
    """Exit status and text, as `tirelake` gives them (cli.main turns a TirelakeError into exit 2)."""
    from tirelake.errors import TirelakeError

    result = CliRunner().invoke(app, args)
    if isinstance(result.exception, TirelakeError):
        return result.exception.exit_code, str(result.exception)
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result.exit_code, " ".join(result.output.split())


def test_a_campaign_is_named_by_its_id_or_its_folder(two: dict[str, Path], tmp_path: Path) -> None:
    from tirelake.errors import RawFormatError
    from tirelake.rig.campaign import named_campaign

    assert named_campaign(str(two["other"])) == OTHER_ID  # the folder's own campaign.yaml says
    assert named_campaign("other", root=two["other"].parent) == OTHER_ID  # relative to the root
    assert named_campaign(OTHER_ID) == OTHER_ID
    empty = tmp_path / "not-a-campaign"
    empty.mkdir()
    with pytest.raises(RawFormatError, match=r"not-a-campaign/campaign\.yaml.*does not exist"):
        named_campaign(str(empty))


def test_featurize_and_train_the_named_campaign_of_a_lake_holding_two(
    two: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tirelake.lake.scan import scan_table
    from tirelake.steps.featurize import lake_campaigns

    monkeypatch.setenv("TIRELAKE_ROOT", str(two["root"]))  # no params.yaml there: the defaults
    lake = two["lake"]
    assert len(lake_campaigns(lake)) == 2
    app = _app("featurize", "train", "report")
    code, said = _invoke(app, ["featurize", "--lake", str(lake), "--campaign", str(two["other"])])
    assert code == 0, said
    featurized = sorted(p.name for p in (lake / "revolutions").glob("campaign=*"))
    assert featurized == [f"campaign={OTHER_ID}"]  # the first campaign was not featurized
    assert scan_table(lake, "revolutions", campaign=OTHER_ID).collect().height > 100
    code, said = _invoke(app, ["featurize", "--lake", str(lake), "--campaign", str(two["first"])])
    assert code == 0, said

    # left to guess among two, training says which campaigns there are
    args = ["train", "--lake", str(lake), "--target", "Fz", "--method", "physics", "--no-track"]
    code, said = _invoke(app, args)
    assert code == 2 and "choose one with --campaign" in said and OTHER_ID in said, said

    out = tmp_path / "models"
    code, said = _invoke(app, [*args, "--campaign", str(two["other"]), "--out", str(out)])
    assert code == 0, said
    metrics = json.loads((out / "Fz-physics" / "metrics.json").read_text())
    assert metrics["campaign"] == OTHER_ID and metrics["data_size"] > 100

    # the report of the models' one campaign, and a clear refusal for a campaign never trained
    first_id = yaml.safe_load((two["first"] / "campaign.yaml").read_text())["campaign_id"]
    report = ["report", "--models", str(out), "--lake", str(lake), "--out", str(tmp_path / "r"), "--no-print"]
    code, said = _invoke(app, [*report, "--campaign", first_id])
    assert code == 2 and f"no training output of campaign '{first_id}'" in said and OTHER_ID in said, said
    code, said = _invoke(app, [*report, "--campaign", str(two["other"])])
    assert code == 0, said
    assert OTHER_ID in (tmp_path / "r" / "nrms_table.md").read_text()


def test_ingesting_another_campaign_into_the_pipelines_lake_says_what_dvc_will_do(
    two: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "project"
    root.mkdir()
    (root / "dvc.yaml").write_text("stages: {}\n")
    params = {"ingest": {"campaign": str(two["first"]), "lake": "data/lake"}}
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    monkeypatch.setenv("TIRELAKE_ROOT", str(root))
    monkeypatch.delenv("DVC_STAGE", raising=False)
    app = _app("ingest")  # one command: typer makes it the app itself
    code, said = _invoke(app, [str(two["other"]), "--quiet"])
    assert code == 0, said
    assert "is the lake dvc.yaml's pipeline versions" in said, said
    assert "the next `dvc repro` of ingest removes this campaign" in said, said
    for args in (
        [str(two["first"])],  # the pipeline's own campaign
        [str(two["other"]), "--lake", str(tmp_path / "mine")],  # a lake of one's own
    ):
        code, said = _invoke(app, [*args, "--quiet"])
        assert code == 0 and "dvc repro" not in said, said
    monkeypatch.setenv("DVC_STAGE", "ingest")  # inside the stage itself: nothing to say
    code, said = _invoke(app, [str(two["other"]), "--quiet"])
    assert code == 0 and "dvc repro" not in said, said


def test_the_report_flow_finds_the_flows_training_outputs_of_a_campaign(
    two: dict[str, Path], tmp_path: Path
) -> None:
    """`report/local` without -p models: the flows' outputs of the campaign named (an id or its
    folder), or of the only one they hold; several and none named is a sentence, not a guess."""
    from tirelake.config import DEFAULTS
    from tirelake.errors import BadInputError
    from tirelake.steps.report import campaign_models

    params = {**DEFAULTS, "flows": {**DEFAULTS["flows"], "models": str(tmp_path / "models")}}
    with pytest.raises(BadInputError, match="no campaign yet"):
        campaign_models(None, params)
    (tmp_path / "models" / OTHER_ID / "Fz-physics").mkdir(parents=True)
    assert campaign_models(None, params) == tmp_path / "models" / OTHER_ID
    assert campaign_models(str(two["other"]), params) == tmp_path / "models" / OTHER_ID
    (tmp_path / "models" / "second").mkdir()
    with pytest.raises(BadInputError, match=f"hold {OTHER_ID}, second; name one with -p campaign="):
        campaign_models(None, params)
