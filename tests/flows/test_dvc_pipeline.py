"""A real `dvc repro` of the smoke preset in a temporary git clone of this repository.

Before it, the README's smoke deployment (`make serve`, then `prefect deployment run
'tire-force-pipeline/local' -p campaign=data/campaigns/smoke --watch`) runs in the same checkout,
and after it a flow run again: neither may change what DVC versions (`dvc status` clean, the
repro's lake holding its own campaign only). Then a parameter change must rerun exactly the stages
that depend on it, and `dvc push` / `dvc pull` into an empty cache must restore the outputs byte
for byte.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> str:
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, f"{' '.join(args)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout + proc.stderr


def _digest(folder: Path) -> dict[str, str]:
    """Content of the pipeline's outputs (the ingest's lock files are not data)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and ".locks" not in p.parts
    }


# what dvc.yaml's stages write: the campaign, its truth and the lake under data/, the models at the top
DVC_DATA = ("data/lake", "models", "data/campaigns/demo", "data/truth/demo")


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory, serving, deployment_runs) -> tuple[Path, dict[str, str]]:
    root = tmp_path_factory.mktemp("dvc")
    repo = root / "clone"
    subprocess.run(["git", "clone", "-q", str(REPO), str(repo)], check=True)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["simulate"]["preset"] = "smoke"
    params["train"]["methods"] = ["nn", "rf"]
    params["train"]["rf"] = {"n_estimators": 20}
    params["train"]["nn"] = {"max_epochs": 400}
    params["train"]["n_splits"] = 5  # every protocol, fewer folds: the test is of the pipeline
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "MLFLOW_TRACKING_URI": f"sqlite:///{repo / 'mlflow.db'}",
        "DVC_NO_ANALYTICS": "1",
        "GIT_AUTHOR_NAME": "test",
        "GIT_AUTHOR_EMAIL": "t@example.com",
        "GIT_COMMITTER_NAME": "test",
        "GIT_COMMITTER_EMAIL": "t@example.com",
    }
    env.pop("TIRELAKE_ROOT", None)
    (repo / "reports" / "bench" / "demo.json").unlink(missing_ok=True)  # the clone measures its own run
    tirelake = str(Path(sys.executable).with_name("tirelake"))
    smoke = "data/campaigns/smoke"
    with pytest.MonkeyPatch.context() as mp:
        for key in ("MLFLOW_TRACKING_URI", "TIRELAKE_ROOT"):
            mp.delenv(key, raising=False)  # the served project's own, as `make serve` sets them
        with serving(repo) as served:
            # the README's order with the smoke deployment first, before any `dvc repro`
            _run([tirelake, "simulate", "--preset", "smoke", "--out", smoke], repo, env)
            [(code, output)] = deployment_runs(served, [f"campaign={smoke}"])
            assert code == 0, output[-4000:]
            # what `make demo` runs: dvc repro through the demo's timer (benchmarks/bench_demo.py)
            _run([sys.executable, "-m", "benchmarks.bench_demo"], repo, env)
            after_repro = _run(["dvc", "status"], repo, env)
            # and a flow run after it: the ingest deployment, into the flows' lake
            [(code, output)] = deployment_runs(
                served, [f"campaign={smoke}"], deployment="ingest-campaign/local"
            )
            assert code == 0, output[-4000:]
    (root / "status-after-repro.txt").write_text(after_repro)  # for the test below
    (root / "status-after-flow.txt").write_text(_run(["dvc", "status"], repo, env))
    return repo, env


def test_the_smoke_deployment_leaves_the_pipeline_clean(clone: tuple[Path, dict[str, str]]) -> None:
    """The README's exploratory path writes the flows' own area (params.yaml ``flows``), never the
    lake and models DVC versions: `dvc status` is clean after the repro and after a later flow run,
    and each lake holds what it should."""
    from tirelake.config import load_params
    from tirelake.rig.campaign import read_campaign_yaml
    from tirelake.steps.featurize import lake_campaigns

    repo, _ = clone
    for when in ("after-repro", "after-flow"):
        status = (repo.parent / f"status-{when}.txt").read_text()
        assert "Data and pipelines are up to date" in status, f"{when}: {status}"
    area = load_params(repo)["flows"]
    smoke = read_campaign_yaml(repo / "data" / "campaigns" / "smoke" / "campaign.yaml").campaign_id
    demo = read_campaign_yaml(repo / "data" / "campaigns" / "demo" / "campaign.yaml").campaign_id
    assert lake_campaigns(repo / area["lake"]) == [smoke]
    assert lake_campaigns(repo / "data" / "lake") == [demo]
    assert (repo / area["models"] / smoke / "Fx-nn" / "metrics.json").is_file()
    assert (repo / area["reports"] / smoke / "nrms_table.md").is_file()
    assert sorted(p.name for p in (repo / "models").iterdir()) == sorted(
        f"{f}-{m}" for f in ("Fx", "Fy", "Fz") for m in ("nn", "rf")
    )


def test_the_demo_says_what_it_will_do_and_times_every_stage(clone: tuple[Path, dict[str, str]]) -> None:
    repo, env = clone
    bench = json.loads((repo / "reports" / "bench" / "demo.json").read_text())
    stages = _run(["dvc", "stage", "list", "--name-only"], repo, env).split()
    ran = list(bench["stages"])  # every stage ran, timed in the order it ran
    assert sorted(ran) == sorted(stages) and ran[:3] == ["simulate", "ingest", "featurize"]
    assert ran[-1] == "report"
    assert all(seconds > 0 for seconds in bench["stages"].values())
    assert sum(bench["stages"].values()) <= bench["total_seconds"] + 1
    assert bench["dvc_exit_status"] == 0 and len(bench["load_average_before"]) == 3
    plan = _run([sys.executable, "-m", "benchmarks.bench_demo", "--dry-run"], repo, env)
    assert "every stage is up to date" in plan


def test_repro_writes_the_table_figures_and_metrics(clone: tuple[Path, dict[str, str]]) -> None:
    repo, env = clone
    table = (repo / "reports" / "nrms_table.md").read_text()
    for force in ("Fz", "Fy", "Fx"):
        assert re.search(rf"\| {force} \| Neural network .*\| \d+\.\d+ / \d+ \| \d+\.\d+ \|", table), force
        assert re.search(rf"\| {force} \| Random forest", table), force
    assert "sqrt(mean((F − F̂)²))" in table
    assert (repo / "reports" / "metrics.json").is_file()
    figures = {p.name for p in (repo / "reports" / "figures").iterdir()}
    assert {
        "fig17_cv_boxplot.png",
        "fig15_fy_vs_slip.png",
        "estimates_Fz_nn.png",
        "methods_Fx.png",
        "installation.png",
    } <= figures
    assert "corrected vs uncorrected windows" in table and "## Sensor installations" in table
    shown = _run(["dvc", "metrics", "show", "--json"], repo, env)
    assert "Fz/nn" in shown and "grouped_mean" in shown
    assert "Data and pipelines are up to date" in _run(["dvc", "status"], repo, env)


def test_byte_code_and_compiled_kernels_do_not_change_a_stage(clone: tuple[Path, dict[str, str]]) -> None:
    """Python's byte code and numba's kernel cache land in ``__pycache__`` beside the sources DVC
    hashes as stage dependencies; ``.dvcignore`` must keep them out, or every run dirties them."""
    repo, env = clone
    written = []
    for package in ("features", "models"):
        cache = repo / "src" / "tirelake" / package / "__pycache__"
        cache.mkdir(exist_ok=True)
        for name in ("kernels.line_fits-21.py311.nbi", "kernels.cpython-311.pyc"):
            (cache / name).write_bytes(os.urandom(64))
            written.append(cache / name)
    try:
        assert "Data and pipelines are up to date" in _run(["dvc", "status"], repo, env)
    finally:
        for path in written:
            path.unlink()


def test_a_change_to_the_tdms_reader_changes_the_ingest(clone: tuple[Path, dict[str, str]]) -> None:
    """The ingest reads every file through rig/tdms_io.py: a change there (a comment suffices) is a
    changed dependency of ``ingest``, and so of everything after it; `dvc repro` would redo it."""
    repo, env = clone
    reader = repo / "src" / "tirelake" / "rig" / "tdms_io.py"
    original = reader.read_bytes()
    reader.write_bytes(original + b"# a comment\n")
    try:
        status = json.loads(_run(["dvc", "status", "--json"], repo, env))
    finally:
        reader.write_bytes(original)
    assert "ingest" in status and any(
        "src/tirelake/rig/tdms_io.py" in str(change) for change in status["ingest"]
    ), status
    assert "simulate" in status  # the simulator writes with the same module
    assert "Data and pipelines are up to date" in _run(["dvc", "status"], repo, env)


def test_a_forest_parameter_reruns_only_the_forest_and_the_report(clone: tuple[Path, dict[str, str]]) -> None:
    repo, env = clone
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["train"]["rf"]["n_estimators"] = 25
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = _run(["dvc", "status"], repo, env)
    changed = set(re.findall(r"^(\S+):\s*$", status, flags=re.M))
    # calibration-effect trains the forest too, on corrected and uncorrected windows
    assert changed == {"train@rf", "calibration-effect"}
    out = _run(["dvc", "repro"], repo, env)
    ran = set(re.findall(r"Running stage '([^']+)'", out))
    assert ran == {"train@rf", "calibration-effect", "report"}
    assert "Data and pipelines are up to date" in _run(["dvc", "status"], repo, env)


def test_push_then_pull_into_an_empty_cache_restores_the_outputs(clone: tuple[Path, dict[str, str]]) -> None:
    repo, env = clone
    tracked = [repo / part for part in DVC_DATA]
    before = [_digest(folder) for folder in tracked]
    _run(["dvc", "push"], repo, env)
    shutil.rmtree(repo / ".dvc" / "cache")
    for folder in tracked:
        shutil.rmtree(folder)
    _run(["dvc", "pull"], repo, env)
    assert [_digest(folder) for folder in tracked] == before and all(before)
    assert "Data and pipelines are up to date" in _run(["dvc", "status"], repo, env)


def test_dvc_plots_render_without_internet(clone: tuple[Path, dict[str, str]]) -> None:
    repo, env = clone
    _run(["dvc", "plots", "show", "-o", str(repo / "plots-html")], repo, env)
    page = (repo / "plots-html" / "index.html").read_text()
    assert "cdn.jsdelivr" not in page and "https://" not in page.split("<body>")[1][:2000]
    assert "vega-embed" in page and "fy_measured_n" in page
