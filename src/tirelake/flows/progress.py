"""A flow run's progress artifact, or the span of a caller's that one stage advances.

A stage flow run alone creates its own progress artifact; run as a subflow of the pipeline, it
advances its span of the pipeline's (``progress_id``, ``progress_span``), so the pipeline's run
page shows one bar that moves stage by stage and run by run.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from uuid import UUID


@dataclass(frozen=True)
class Progress:
    """A span (in percent) of a progress artifact; ``at(fraction)`` moves it. No artifact: no-op."""

    artifact_id: str | None
    start: float = 0.0
    end: float = 100.0

    @classmethod
    def of(cls, artifact_id: str | None, span: tuple[float, float], description: str) -> Progress:
        """The caller's artifact over ``span``, or a new artifact of this flow run (0–100 %)."""
        if artifact_id:
            return cls(artifact_id, *span)
        from prefect.artifacts import create_progress_artifact

        created = None
        with contextlib.suppress(Exception):  # progress is for people: never fail a run on it
            created = create_progress_artifact(progress=0.0, description=description)
        return cls(str(created) if created else None)

    def at(self, fraction: float) -> None:
        if not self.artifact_id:
            return
        from prefect.artifacts import update_progress_artifact

        share = min(max(float(fraction), 0.0), 1.0)
        with contextlib.suppress(Exception):  # progress is for people: never fail a run on it
            update_progress_artifact(
                artifact_id=UUID(self.artifact_id), progress=self.start + (self.end - self.start) * share
            )


__all__ = ["Progress"]
