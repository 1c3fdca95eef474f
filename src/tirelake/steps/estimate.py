"""The estimate step: online estimation of one raw run, files in, estimates out.

``estimate_run`` is what the CLI (``tirelake estimate``) and the Prefect flow ``estimate-forces``
(``tirelake.flows.estimate``) both call. It
reads a run the way the lab hands it over (docs/raw-campaign-format.md): the ``.tdms``, and
optionally its Flat-Trac ``.dat``; rates, counts per revolution, sensor range and radius come
from the ``campaign.yaml`` found beside or above the file (or explicit options), the method's
knobs from params.yaml's ``featurize`` section, the models from the MLflow registry
(``models:/tire-fx@champion`` …). The recording is fed to ``online.StreamingEstimator`` in DAQ-sized
chunks — the same code that would run on the stream — and the estimates are written to Parquet
or CSV, each force with its 90 % interval and domain check (``online.trust``). With the ``.dat``:
its clock is aligned to the DAQ's with the ingest's own fit (``ingest.clock.fit_clocks``, the same
wheel-speed check, the same sign conversion), every revolution gets its measured forces, and NRMS,
the intervals' coverage and mean width, the out-of-domain share and a measured-vs-estimated figure
(the interval as a band, out-of-domain revolutions marked) are written.

Bad input (a missing file, no campaign.yaml and no options, no registered champion, a .dat whose
clocks cannot be aligned, an output suffix other than .parquet/.csv) is a ``BadInputError`` raised
before anything is written, one sentence that says what to do.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError
from tirelake.features.calibration import SensorCalibration
from tirelake.features.extract import FeatureError, calibrate_run
from tirelake.features.inputs import FORCE_CHANNELS, RunForces, RunSignals
from tirelake.features.params import FeatureParams
from tirelake.model_store import load_models
from tirelake.models.dataset import FORCES
from tirelake.online.config import StreamConfig
from tirelake.online.estimate import OUT_OF_DOMAIN_COLUMNS, RevolutionEstimate, estimates_frame
from tirelake.online.estimator import StreamingEstimator, StreamStats
from tirelake.online.models import DEFAULT_MODEL_URI, ForceModels
from tirelake.online.scoring import add_labels, measured_vs_estimated, score
from tirelake.rig.campaign import CampaignSpec, read_campaign_yaml

OUT_SUFFIXES = (".parquet", ".csv")
DEFAULT_CHUNK = 1000  # samples per chunk: 0.1 s of a 10 kHz DAQ, a typical NI read


@dataclass
class EstimateResult:
    """What one estimate run wrote and measured."""

    run: str
    campaign: str | None
    out: Path
    frame: pl.DataFrame
    stats: StreamStats
    models: list[dict[str, Any]]
    scores: dict[str, dict[str, float]] | None = None
    plot: Path | None = None
    scores_path: Path | None = None
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def revolutions(self) -> int:
        return self.frame.height

    @property
    def usable(self) -> int:
        return int(self.frame["usable"].sum()) if self.frame.height else 0

    @property
    def out_of_domain(self) -> dict[str, int]:
        """Usable revolutions whose windows some force's model never saw the like of, per force and any."""
        usable = self.frame.filter(pl.col("usable"))
        counts = {force: int(usable[column].sum()) for force, column in OUT_OF_DOMAIN_COLUMNS.items()}
        return counts | {"any": int(usable["out_of_domain"].sum())}

    def summary(self) -> dict[str, Any]:
        return {
            "run": self.run,
            "campaign": self.campaign,
            "out": str(self.out),
            "revolutions": self.revolutions,
            "usable": self.usable,
            "flagged": self.revolutions - self.usable,
            "out_of_domain": self.out_of_domain,
            "models": self.models,
            "nrms": self.scores,
            "plot": str(self.plot) if self.plot else None,
            "seconds": self.seconds,
            "samples": self.stats.samples,
            "notes": self.notes + self.stats.notes,
            "nrms_definition": (
                "sqrt(mean((F - F_hat)^2)) / max|F| x 100 % (the paper's eq. 2 lacks the mean and root)"
            ),
            "trust_definition": (
                "coverage: share of usable revolutions whose measured force lies in the model's 90 % "
                "conformal interval [lo, hi]; width_mean_n: mean hi - lo; out_of_domain(_share): usable "
                "revolutions whose domain score exceeds the model's threshold (still estimated)"
            ),
        }


def find_campaign_yaml(tdms: Path, levels: int = 3) -> Path | None:
    """``campaign.yaml`` beside the run or in one of the ``levels`` folders above it."""
    folder = tdms.resolve().parent
    for candidate in (folder, *list(folder.parents)[:levels]):
        path = candidate / "campaign.yaml"
        if path.is_file():
            return path
    return None


def stream_config(
    tdms: Path,
    campaign_yaml: Path | None = None,
    *,
    sample_rate_hz: float | None = None,
    counts_per_rev: int | None = None,
    range_g: float | None = None,
    unloaded_radius_m: float | None = None,
    features: FeatureParams | None = None,
) -> tuple[StreamConfig, CampaignSpec | None]:
    """The rig's numbers for a run: explicit options over its campaign.yaml (found if not given)."""
    yaml_path = campaign_yaml or find_campaign_yaml(tdms)
    if campaign_yaml is not None and not campaign_yaml.is_file():
        raise BadInputError(f"{campaign_yaml}: does not exist (give the campaign's campaign.yaml)")
    spec = read_campaign_yaml(yaml_path) if yaml_path is not None else None
    rate = sample_rate_hz or (spec.daq_rate_hz if spec else None)
    cpr = counts_per_rev or (spec.encoder_counts_per_rev if spec else None)
    rng = range_g or (spec.sensor_range_g if spec else None)
    radius = unloaded_radius_m or (spec.tire.unloaded_radius_m if spec else float("nan"))
    missing = [name for name, value in (("--counts-per-rev", cpr), ("--range-g", rng)) if value is None]
    if missing:
        raise BadInputError(
            f"{tdms}: no campaign.yaml beside or above it, so give {' and '.join(missing)} "
            "(or --campaign-yaml FILE)"
        )
    if rate is None:  # the TDMS carries its own rate (wf_increment): read it there
        from tirelake.rig.tdms_io import read_daq_tdms

        rate = read_daq_tdms(tdms).sample_rate_hz
    return (
        StreamConfig(
            sample_rate_hz=float(rate),
            counts_per_rev=int(cpr),  # type: ignore[arg-type]
            range_g=float(rng),  # type: ignore[arg-type]
            unloaded_radius_m=float(radius),
            liner_radius_m=float(spec.tire.liner_radius_m) if spec else float("nan"),
            features=features or FeatureParams(),
        ),
        spec,
    )


def feature_params(params: dict[str, Any] | None = None) -> FeatureParams:
    """The featurize knobs of params.yaml (the method must be the one the models were trained on)."""
    section = dict((params if params is not None else load_params()).get("featurize", {}) or {})
    return FeatureParams.from_mapping(section)


def default_out(run: str) -> Path:
    """``<report.out>/estimates/<run>.parquet``: beside the pipeline's other reports."""
    return resolve(load_params()["report"]["out"]) / "estimates" / f"{run}.parquet"


def _check_out(out: Path) -> None:
    if out.suffix.lower() not in OUT_SUFFIXES:
        raise BadInputError(f"{out}: the output must end in .parquet or .csv")
    if out.exists() and out.is_dir():
        raise BadInputError(f"{out}: is a folder; give a .parquet or .csv file")


def aligned_forces(
    dat: Path, daq, tdms: Path, spec: CampaignSpec | None, sign_convention: str | None, params: dict
) -> RunForces:
    """The Flat-Trac's channels on the DAQ clock, with the ingest's clock fit and sign conversion."""
    from tirelake.ingest.clock import ClockAlignmentError, fit_clocks
    from tirelake.ingest.convert import forces_table
    from tirelake.ingest.params import IngestParams
    from tirelake.ingest.wheel_speed import check_wheel_speed
    from tirelake.rig.flattrac_io import read_flattrac_dat

    ingest = IngestParams.from_mapping(params.get("ingest"))
    ft = read_flattrac_dat(dat, expected_rate_hz=spec.flattrac_rate_hz if spec else None)
    try:
        fit = fit_clocks(
            daq.sync, daq.sample_rate_hz, ft["SYNC"], ft["ET"], ingest.sync, names=(tdms.name, dat.name)
        )
    except ClockAlignmentError as exc:
        raise BadInputError(f"{dat}: the clocks cannot be aligned ({exc}); no NRMS without it") from None
    if spec is not None:
        wheel = check_wheel_speed(
            daq.encoder, daq.sample_rate_hz, spec.encoder_counts_per_rev, ft["N"], ft["ET"], fit,
            ingest.wheel_speed,
        )  # fmt: skip
        if wheel.problem:
            raise BadInputError(f"{dat}: the clocks cannot be aligned ({wheel.problem}); no NRMS without it")
    convention = sign_convention or (spec.force_sign_convention if spec else "SAE")
    table = forces_table(ft, fit, convention)
    t_s = table["t_s"].to_numpy()
    channels = {c: table[c].to_numpy(zero_copy_only=False).astype(np.float64) for c in FORCE_CHANNELS}
    return RunForces(t_s, channels)


def installation_of(daq, config: StreamConfig) -> SensorCalibration | None:
    """The recording's sensor calibration over all of it (None where it fails or is switched off)."""
    if not config.features.self_calibrate:
        return None
    signals = RunSignals(
        ax=daq.ax, ay=daq.ay, az=daq.az, encoder=daq.encoder, index=daq.index,
        sample_rate_hz=config.sample_rate_hz, counts_per_rev=config.counts_per_rev,
        range_g=config.range_g, liner_radius_m=config.liner_radius_m,
    )  # fmt: skip
    try:
        calibration = calibrate_run(signals, config.features)
    except FeatureError:
        return None
    return calibration if calibration is not None and calibration.trusted else None


def stream_recording(
    daq,
    config: StreamConfig,
    models: ForceModels | None,
    chunk_samples: int = DEFAULT_CHUNK,
    on_progress: Callable[[int, int], None] | None = None,
) -> tuple[list[RevolutionEstimate], StreamStats]:
    """Feed a whole recording through the streaming estimator, ``chunk_samples`` at a time.

    The sensor's installation is calibrated first over the whole recording, as featurize does for
    the runs the models learnt from (``features.calibration``): a vehicle carries its installation's
    calibration from a calibration run, and a warm-up's few turns at one slip angle or torque give
    a biased one (the lateral far field is not zero in cornering).
    """
    if chunk_samples < 1:
        raise BadInputError(f"--chunk must be at least 1 sample (found {chunk_samples})")
    estimator = StreamingEstimator(
        config, models.predictor() if models is not None else None, sensor=installation_of(daq, config)
    )
    out: list[RevolutionEstimate] = []
    n = daq.n_samples
    for start in range(0, n, chunk_samples):
        stop = min(n, start + chunk_samples)
        out += estimator.feed(
            daq.ax[start:stop],
            daq.ay[start:stop],
            daq.az[start:stop],
            daq.encoder[start:stop],
            daq.index[start:stop],
        )
        if on_progress is not None:
            on_progress(stop, n)
    out += estimator.finish()
    return out, estimator.stats


def estimate_run(
    tdms: Path,
    *,
    dat: Path | None = None,
    out: Path | None = None,
    campaign_yaml: Path | None = None,
    model_uri: str = DEFAULT_MODEL_URI,
    model_uris: dict[str, str] | None = None,
    forces: Sequence[str] = FORCES,
    chunk_samples: int = DEFAULT_CHUNK,
    sample_rate_hz: float | None = None,
    counts_per_rev: int | None = None,
    range_g: float | None = None,
    unloaded_radius_m: float | None = None,
    sign_convention: str | None = None,
    plot: bool = True,
    params: dict[str, Any] | None = None,
    models: ForceModels | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> EstimateResult:
    """Estimate Fx, Fy, Fz per revolution of one raw run; score it against its .dat if given."""
    from tirelake.rig.tdms_io import read_daq_tdms

    started = time.perf_counter()
    tdms = Path(tdms)
    if not tdms.is_file():
        raise BadInputError(f"{tdms}: the run's .tdms file does not exist")
    if dat is not None and not Path(dat).is_file():
        raise BadInputError(f"{dat}: the Flat-Trac .dat file does not exist")
    all_params = params if params is not None else load_params()
    config, spec = stream_config(
        tdms, campaign_yaml, sample_rate_hz=sample_rate_hz, counts_per_rev=counts_per_rev,
        range_g=range_g, unloaded_radius_m=unloaded_radius_m, features=feature_params(all_params),
    )  # fmt: skip
    unknown = [f for f in forces if f not in FORCES]
    if unknown or not forces:
        raise BadInputError(f"unknown force(s) {unknown or '(none)'}: choose among {', '.join(FORCES)}")
    # the inputs first: a damaged file is named before any model store is asked
    daq = read_daq_tdms(tdms, expected_rate_hz=config.sample_rate_hz)
    target = Path(out) if out is not None else default_out(daq.run_id)
    _check_out(target)
    forces_on_daq = aligned_forces(Path(dat), daq, tdms, spec, sign_convention, all_params) if dat else None
    if models is None:
        models = load_models(model_uri, tuple(forces), model_uris, config.features.n_points)

    estimates, stats = stream_recording(daq, config, models, chunk_samples, on_progress)
    frame = estimates_frame(estimates)
    frame = frame.select(pl.lit(daq.run_id).alias("run"), pl.all())
    result = EstimateResult(
        run=daq.run_id,
        campaign=daq.campaign_id or (spec.campaign_id if spec else None),
        out=target,
        frame=frame,
        stats=stats,
        models=[
            {"force": m.force, "method": m.method, "uri": m.uri, "version": m.version, "run_id": m.run_id,
             "axes": list(m.axes)}
            for m in models.models
        ],
    )  # fmt: skip
    if forces_on_daq is not None:
        frame = add_labels(frame, forces_on_daq)
        result.frame = frame
        result.scores = score(frame, models.forces)
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.suffix.lower() == ".csv":
        frame.write_csv(target)
    else:
        frame.write_parquet(target)
    if result.scores is not None:
        result.scores_path = target.with_suffix(".nrms.json")
        if plot:
            import matplotlib.pyplot as plt

            figure = measured_vs_estimated(
                frame, result.scores, f"{result.campaign or ''} {daq.run_id}: online estimates vs Flat-Trac"
            )
            result.plot = target.with_suffix(".png")
            figure.savefig(result.plot, dpi=110)
            plt.close(figure)
    result.seconds = time.perf_counter() - started
    if result.scores_path is not None:
        result.scores_path.write_text(json.dumps(result.summary(), indent=2, default=float) + "\n")
    return result


__all__ = [
    "DEFAULT_CHUNK",
    "EstimateResult",
    "aligned_forces",
    "estimate_run",
    "feature_params",
    "find_campaign_yaml",
    "stream_config",
    "stream_recording",
]
