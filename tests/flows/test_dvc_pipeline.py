"""A real `dvc repro` of the smoke preset in a temporary git clone of this repository.

Then a parameter change must rerun exactly the stages that depend on it, and `dvc push` /
`dvc pull` into an empty cache must restore the outputs byte for byte.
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


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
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
    # what `make demo` runs: dvc repro through the demo's timer (benchmarks/bench_demo.py)
    _run([sys.executable, "-m", "benchmarks.bench_demo"], repo, env)
    return repo, env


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
    before = _digest(repo / "data")
    _run(["dvc", "push"], repo, env)
    shutil.rmtree(repo / ".dvc" / "cache")
    shutil.rmtree(repo / "data")
    _run(["dvc", "pull"], repo, env)
    assert _digest(repo / "data") == before
    assert "Data and pipelines are up to date" in _run(["dvc", "status"], repo, env)


def test_dvc_plots_render_without_internet(clone: tuple[Path, dict[str, str]]) -> None:
    repo, env = clone
    _run(["dvc", "plots", "show", "-o", str(repo / "plots-html")], repo, env)
    page = (repo / "plots-html" / "index.html").read_text()
    assert "cdn.jsdelivr" not in page and "https://" not in page.split("<body>")[1][:2000]
    assert "vega-embed" in page and "fy_measured_n" in page
