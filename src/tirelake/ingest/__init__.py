"""The ingest: a campaign folder (docs/raw-campaign-format.md) becomes validated, clock-aligned
partitions of the lake (``tirelake.lake``).

The logic of one run (validate, align the clocks, convert, write) lives here; the step around it
(a session holding the campaign's lock, runs on every core) is ``tirelake.steps.ingest``.
"""

from tirelake.ingest.params import IngestParams, QualityParams, SyncParams, WheelSpeedParams
from tirelake.ingest.run import RunOutcome

__all__ = [
    "IngestParams",
    "QualityParams",
    "RunOutcome",
    "SyncParams",
    "WheelSpeedParams",
]
