"""Fixtures of the online tests: raw smoke runs as arrays, quick force models, a registry with champions.

Everything comes from the session's smoke campaign (``smoke_dir``) and its lake (``smoke_lake``):
the streaming estimator reads the rig's files exactly as ``tirelake estimate`` does, and the
batch pipeline (``featurize_run`` / the lake's revolutions) is the reference it is compared with.
The models are small NNs fitted in seconds; the accuracy under test is the *stream's against the
batch's*, not the models'.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from tirelake.features.inputs import RunInfo, RunSignals
from tirelake.models.dataset import FORCES

QUICK_NN = {"max_epochs": 800, "patience": 150}
RUN_30 = "d1_fr_v030_step"
RUN_90 = "d1_fr_v090_step"
RUN_CORNERING = "d2_co_v060_fz4160_step"
RUN_DRIVING = "d2_dr_v030_step"


@dataclass(frozen=True)
class RawRun:
    """One run of the smoke campaign as the rig wrote it, plus what the batch pipeline needs."""

    run: str
    tdms: Path
    dat: Path
    signals: RunSignals
    info: RunInfo

    @property
    def n(self) -> int:
        return self.signals.n_samples

    def channels(self, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, ...]:
        s = self.signals
        sl = slice(start, stop)
        return s.ax[sl], s.ay[sl], s.az[sl], s.encoder[sl], s.index[sl]


class RawRuns:
    """Loads (and caches) raw runs of a campaign folder by run id."""

    def __init__(self, campaign_dir: Path):
        from tirelake.rig.campaign import read_campaign_yaml
        from tirelake.rig.test_plan import read_test_plan

        self.campaign_dir = campaign_dir
        self.spec = read_campaign_yaml(campaign_dir / "campaign.yaml")
        self.plan = read_test_plan(campaign_dir / "test_plan.csv").by_run()
        self._cache: dict[str, RawRun] = {}

    def __call__(self, run: str) -> RawRun:
        if run not in self._cache:
            from tirelake.rig.tdms_io import read_daq_tdms

            row = self.plan[run]
            folder = self.campaign_dir / row.day_folder
            rec = read_daq_tdms(folder / f"{run}.tdms", self.spec.daq_rate_hz)
            signals = RunSignals(
                rec.ax, rec.ay, rec.az, rec.encoder, rec.index, self.spec.daq_rate_hz,
                self.spec.encoder_counts_per_rev, self.spec.sensor_range_g,
                liner_radius_m=self.spec.tire.liner_radius_m,
            )  # fmt: skip
            info = RunInfo(
                self.spec.campaign_id, row.day, run, row.maneuver, row.profile, row.load_n,
                self.spec.tire.unloaded_radius_m,
            )  # fmt: skip
            self._cache[run] = RawRun(run, folder / f"{run}.tdms", folder / f"{run}.dat", signals, info)
        return self._cache[run]


@pytest.fixture(scope="session")
def raw_runs(smoke_dir: Path) -> RawRuns:
    return RawRuns(smoke_dir)


@pytest.fixture(scope="session")
def stream_config(raw_runs: RawRuns):
    from tirelake.online.config import StreamConfig

    return StreamConfig.from_campaign(raw_runs.spec)


@pytest.fixture(scope="session")
def lake_revolutions(smoke_lake: Path) -> pl.DataFrame:
    from tirelake.features.table import register_revolutions
    from tirelake.lake.scan import scan_table

    register_revolutions(71)
    return scan_table(smoke_lake, "revolutions").collect()


@pytest.fixture(scope="session")
def quick_models(lake_revolutions: pl.DataFrame):
    """One small NN per force fitted on the smoke lake (no MLflow): the paper's inputs per force."""
    from tirelake.models import dataset_for, make_estimator
    from tirelake.online.models import ForceModel, ForceModels

    models = []
    for force in FORCES:
        dataset = dataset_for(lake_revolutions, force, "nn")
        estimator = make_estimator("nn", QUICK_NN, dataset=dataset).fit(dataset.X, dataset.y)
        models.append(ForceModel(force, estimator, dataset.axes, uri=f"test:{force}"))
    return ForceModels(models, 71)


def with_trust(models, lake_revolutions: pl.DataFrame):
    """Copies of ``models`` given a domain check and a 90 % interval, cheaply (in-sample residuals).

    The online tests check the plumbing (the stream gives what ``predict_with_trust`` gives), not
    the calibration: the registered models' are calibrated on runs held out (``models.registered``).
    """
    import copy

    from tirelake.models import dataset_for
    from tirelake.models.conformal import ConformalInterval
    from tirelake.models.domain import InputDomain
    from tirelake.online.models import ForceModel, ForceModels

    out = []
    for model in models.models:
        estimator = copy.deepcopy(model.estimator)
        dataset = dataset_for(lake_revolutions, model.force, estimator.method)
        estimator.domain_ = InputDomain().fit(dataset.X, dataset.groups)
        estimator.interval_ = ConformalInterval(0.9).fit(dataset.y, estimator.predict(dataset.X))
        out.append(ForceModel(model.force, estimator, model.axes, uri=model.uri))
    return ForceModels(out, models.n_points)


@pytest.fixture(scope="session")
def trusted_models(quick_models, lake_revolutions: pl.DataFrame):
    """``quick_models`` with ``domain_`` and ``interval_``, as the registered models carry them."""
    return with_trust(quick_models, lake_revolutions)


@pytest.fixture(scope="session")
def trusting():
    """``with_trust(models, lake_revolutions)`` as a fixture (conftest helpers are not importable)."""
    return with_trust


@dataclass(frozen=True)
class ChampionStore:
    uri: str
    root: Path


@pytest.fixture(scope="session")
def champion_store(smoke_lake: Path, tmp_path_factory: pytest.TempPathFactory) -> ChampionStore:
    """A temporary MLflow store where a quick NN of each force is registered as ``tire-*@champion``."""
    from tirelake.config import load_params
    from tirelake.steps.train import train_force_method

    root = tmp_path_factory.mktemp("online-mlflow")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    params = load_params(Path(__file__).resolve().parents[2])
    train = {**params["train"], "protocols": ["paper"], "nn": QUICK_NN}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        mp.setenv("TIRELAKE_ROOT", str(root))
        for force in FORCES:
            result = train_force_method(
                smoke_lake, force, "nn", params={**params, "train": train}, out_root=root / "models"
            )
            assert result.champion is not None
    return ChampionStore(uri, root)


@pytest.fixture
def champions(champion_store: ChampionStore, monkeypatch: pytest.MonkeyPatch) -> ChampionStore:
    """Point MLflow (and the project root) at the session's registry for one test."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", champion_store.uri)
    monkeypatch.setenv("TIRELAKE_ROOT", str(champion_store.root))
    return champion_store


def stream(
    config, run: RawRun, chunks, predict=None, calibration=None, start: int = 0, stop: int | None = None
):
    """Feed ``run[start:stop]`` in chunks of the given sizes (cycled), then finish; return the estimates."""
    from tirelake.online.estimator import StreamingEstimator

    est = StreamingEstimator(config, predict, calibration)
    channels = run.channels(start, stop)
    n = channels[0].shape[0]
    sizes = list(chunks) if not isinstance(chunks, int) else [chunks]
    out, a, k = [], 0, 0
    while a < n:
        b = min(n, a + max(1, int(sizes[k % len(sizes)])))
        out += est.feed(*(c[a:b] for c in channels))
        a, k = b, k + 1
    out += est.finish()
    return out, est


@pytest.fixture(scope="session")
def streamer():
    """``stream(config, run, chunks, …)`` as a fixture (conftest helpers are not importable)."""
    return stream
