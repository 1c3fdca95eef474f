"""Online estimation: the raw stream of one tire in, Fx, Fy, Fz for every revolution out (docs/online.md).

A pure core like ``features`` and ``models`` (no Prefect, no MLflow: the shell's
``model_store`` loads the models from MLflow's store and logs their exports)::

    from tirelake.online import StreamConfig, StreamingEstimator
    from tirelake.model_store import load_models

    config = StreamConfig.from_campaign(spec)                 # rates, counts, range: the campaign's
    models = load_models("models:/tire-{force}@champion")     # the registered champions
    stream = StreamingEstimator(config, models.predictor())
    for chunk in daq:                                         # any chunk size, one sample to a run
        for estimate in stream.feed(chunk.ax, chunk.ay, chunk.az, chunk.encoder, chunk.index):
            use(estimate.revolution, estimate.forces, estimate.usable, estimate.reason)
            trust(estimate.trust["Fz"].lo_n, estimate.trust["Fz"].hi_n, estimate.out_of_domain)
    stream.finish()

``export_models`` writes the models to ONNX with their scaling in the graph (``on_exported=
model_store.log_export`` logs each to its MLflow run);
``tirelake.steps.estimate`` is the shell (files in and out), ``tirelake.flows.estimate`` its flow
``estimate-forces``.
"""

from tirelake.online.config import FILTER_MODES, StreamConfig
from tirelake.online.estimate import ESTIMATE_FLAGS, RevolutionEstimate, estimates_frame
from tirelake.online.estimator import Calibration, StreamingEstimator, StreamStats
from tirelake.online.export import ExportResult, export_model, export_models
from tirelake.online.models import DEFAULT_MODEL_URI, ForceModel, ForceModels, force_model
from tirelake.online.trust import ForceTrust, Prediction

__all__ = [
    "DEFAULT_MODEL_URI",
    "ESTIMATE_FLAGS",
    "FILTER_MODES",
    "Calibration",
    "ExportResult",
    "ForceModel",
    "ForceModels",
    "ForceTrust",
    "Prediction",
    "RevolutionEstimate",
    "StreamConfig",
    "StreamStats",
    "StreamingEstimator",
    "estimates_frame",
    "export_model",
    "export_models",
    "force_model",
]
