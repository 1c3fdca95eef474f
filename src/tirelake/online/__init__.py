"""Online estimation: the raw stream of one tire in, Fx, Fy, Fz for every revolution out (docs/online.md).

A pure core like ``features`` and ``models`` (no Prefect; MLflow only where models are loaded or
exports logged)::

    from tirelake.online import StreamConfig, StreamingEstimator, load_models

    config = StreamConfig.from_campaign(spec)                 # rates, counts, range: the campaign's
    models = load_models("models:/tire-{force}@champion")     # the registered champions
    stream = StreamingEstimator(config, models.predictor())
    for chunk in daq:                                         # any chunk size, one sample to a run
        for estimate in stream.feed(chunk.ax, chunk.ay, chunk.az, chunk.encoder, chunk.index):
            use(estimate.revolution, estimate.forces, estimate.usable, estimate.reason)
            trust(estimate.trust["Fz"].lo_n, estimate.trust["Fz"].hi_n, estimate.out_of_domain)
    stream.finish()

``export_models`` writes the models to ONNX with their scaling in the graph;
``tirelake.steps.estimate`` is the shell (files in and out), ``tirelake.flows.estimate`` its flow
``estimate-forces``.
"""

from tirelake.online.config import FILTER_MODES, StreamConfig
from tirelake.online.estimate import ESTIMATE_FLAGS, RevolutionEstimate, estimates_frame
from tirelake.online.estimator import Calibration, StreamingEstimator, StreamStats
from tirelake.online.export import ExportResult, export_model, export_models
from tirelake.online.models import DEFAULT_MODEL_URI, ForceModel, ForceModels, load_models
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
    "load_models",
]
