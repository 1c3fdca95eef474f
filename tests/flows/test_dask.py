"""The fan-out path: ``tire-force-pipeline`` on a ``distributed.LocalCluster`` of two worker processes.

It must give the very lake and the very metrics of the default runner, with the per-run ingest and
featurize tasks and the (force, method) fits executed in the worker processes, not in the test's.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]
FORCES = ["Fz"]
METHODS = ["nn", "physics"]
# A part of the smoke campaign, as the simulator writes it (the same bytes as in the full campaign):
# the 30 km/h step runs of the three days, free rolling, cornering at three loads, driving.
RUNS = [
    f"d{day}_{kind}_v030{suffix}_step"
    for day in (1, 2, 3)
    for kind, suffix in [("fr", ""), ("co", "_fz2080"), ("co", "_fz4160"), ("co", "_fz6240"), ("dr", "")]
    if day > 1 or kind == "fr"
]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def small_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tirelake.rig.simulator import simulate

    out = tmp_path_factory.mktemp("small") / "campaign"
    return simulate("smoke", seed=7, out=out, runs=RUNS).campaign_dir


def lake_files(lake: Path) -> dict[str, str]:
    return {
        p.relative_to(lake).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(lake.rglob("*"))
        if p.is_file() and ".locks" not in p.relative_to(lake).parts
    }


def child_metrics(tracking_uri: str, parent_run_id: str) -> dict[str, dict[str, float]]:
    """The metrics of a parent's child runs by run name, without the timings."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri, registry_uri=tracking_uri)
    parent = client.get_run(parent_run_id)
    children = client.search_runs(
        [parent.info.experiment_id], filter_string=f"tags.mlflow.parentRunId = '{parent_run_id}'"
    )
    return {
        run.info.run_name: {k: v for k, v in run.data.metrics.items() if "seconds" not in k}
        for run in children
    }


def model_metrics(models: Path) -> dict[str, dict]:
    """The training outputs' metrics.json files, without the timings."""

    def untimed(doc):
        if isinstance(doc, dict):
            return {k: untimed(v) for k, v in doc.items() if "seconds" not in k}
        return doc

    return {
        p.parent.name: untimed(json.loads(p.read_text())) for p in sorted(models.glob("*-*/metrics.json"))
    }


def test_fan_out_on_two_worker_processes_gives_the_same_lake_and_metrics(
    small_campaign: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cheap_project
) -> None:
    from distributed import Client, LocalCluster, get_task_stream
    from prefect.testing.utilities import prefect_test_harness
    from threadpoolctl import threadpool_limits

    from tirelake.flows.pipeline import tire_force_pipeline

    root = cheap_project(tmp_path / "project", FORCES, METHODS)
    uri = f"sqlite:///{root / 'mlflow.db'}"
    monkeypatch.setenv("TIRELAKE_ROOT", str(root))  # before the cluster starts: its workers inherit it
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    common = {"campaign": str(small_campaign), "forces": FORCES, "methods": METHODS}
    with prefect_test_harness(server_startup_timeout=60):
        # Dask's nanny starts workers with OMP/MKL/OPENBLAS_NUM_THREADS=1, and the estimators'
        # predictions use numpy's BLAS with whatever thread count the process has: the float32
        # sums come out in another order with two threads. The same BLAS thread count here makes
        # "the same metrics" exact.
        with threadpool_limits(limits=1, user_api="blas"):
            default = tire_force_pipeline(lake=str(root / "lake-default"), **common, return_state=True)
        assert default.is_completed(), default.message
        by_default = default.result()
        default_models = model_metrics(Path(by_default["models"]))  # the flows' own, not DVC's
        with (
            LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
            ) as cluster,
            Client(cluster, set_as_default=False) as client,
        ):
            worker_pids = set(client.run(os.getpid).values())
            with get_task_stream(client) as stream:
                fanned = tire_force_pipeline(
                    lake=str(root / "lake-dask"),
                    task_runner=cluster.scheduler_address,
                    **common,
                    return_state=True,
                )
            assert fanned.is_completed(), fanned.message
            by_dask = fanned.result()
            tasks = list(stream.data)
            workers = set(cluster.scheduler_info["workers"])
        dask_models = model_metrics(Path(by_dask["models"]))

    # The same lake, byte for byte.
    default_lake, dask_lake = lake_files(root / "lake-default"), lake_files(root / "lake-dask")
    assert default_lake and default_lake == dask_lake
    assert {"runs", "signals", "forces", "campaigns", "revolutions"} <= {k.split("/")[0] for k in dask_lake}

    # The same metrics, in MLflow and in the training outputs.
    assert by_default["task_runner"] == "default" and by_dask["task_runner"] == cluster.scheduler_address
    a = child_metrics(uri, by_default["training"]["parent_run_id"])
    b = child_metrics(uri, by_dask["training"]["parent_run_id"])
    assert set(a) == {f"{f}-{m}" for f in FORCES for m in METHODS} == set(b)
    for name in a:
        assert a[name].keys() == b[name].keys() and "test_nrms" in a[name]
        for key, value in a[name].items():
            assert b[name][key] == pytest.approx(value, rel=1e-9, abs=1e-12), (name, key)
    assert default_models == dask_models and len(dask_models) == len(FORCES) * len(METHODS)

    # The work ran in the two worker processes: per-run ingest and featurize tasks and every fit.
    assert worker_pids and os.getpid() not in worker_pids and len(worker_pids) == 2
    runs = by_default["ingest"]["counts"]
    n_runs = sum(runs.values())
    names = [t["key"] for t in tasks]
    assert len(tasks) >= 2 * n_runs + len(FORCES) * len(METHODS), names[:5]
    assert {t["worker"] for t in tasks} == workers  # both workers took work


def test_task_runner_dask_starts_a_local_cluster_of_single_threaded_worker_processes() -> None:
    """``-p task_runner=dask``: a LocalCluster on 127.0.0.1 for the length of the run, one worker process
    per core with one thread each, gone afterwards."""
    from distributed import Client

    from tirelake.flows.pipeline import check_scheduler, dask_scheduler, parse_task_runner

    choice = parse_task_runner("dask")
    assert choice.kind == "local" and choice.workers == (os.cpu_count() or 1)
    with dask_scheduler(type(choice)("local", workers=2)) as address:
        assert address.startswith("tcp://127.0.0.1:")
        assert sorted(check_scheduler(address).values()) == [1, 1]
        with Client(address, set_as_default=False) as client:
            pids = set(client.run(os.getpid).values())
    assert len(pids) == 2 and os.getpid() not in pids
    _, alive = psutil.wait_procs([p for p in map(_process, pids) if p is not None], timeout=10)
    assert not alive


def _process(pid: int) -> psutil.Process | None:
    try:
        return psutil.Process(pid)
    except psutil.NoSuchProcess:
        return None
