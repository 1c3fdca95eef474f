"""The simulate step: a simulated campaign folder in the rig's export format, its truth and figures.

What ``tirelake simulate`` (and so the DVC stage ``simulate``) runs. The simulator itself is
``tirelake.rig`` (pure: a configuration in, files out); this module resolves the request once
from params.yaml's ``simulate`` section and the caller's choices, checks it before anything is
simulated, and draws the overview figures.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tirelake.config import resolve
from tirelake.errors import BadInputError


@dataclass(frozen=True)
class SimulateRequest:
    """One simulation, every default resolved: what ``simulate_campaign`` writes where."""

    preset: str
    seed: int
    out: Path
    truth: Path | None
    config: Any  # rig.simulator.SimulatorConfig, with the caller's --set overrides
    force: bool = False
    days: tuple[int, ...] = ()
    runs: tuple[str, ...] = ()
    workers: int | None = None
    rig: dict[str, float] = field(
        default_factory=dict
    )  # daq_rate_hz, flattrac_rate_hz, encoder_counts_per_rev
    variants: tuple[str, ...] = ()
    reglue: tuple[str, ...] = ()
    figures: Path | None = None

    @classmethod
    def from_params(
        cls,
        params: dict[str, Any],
        *,
        config: Any,
        preset: str | None = None,
        seed: int | None = None,
        out: Path | None = None,
        truth: Path | None = None,
        figures: Path | None = None,
        days: Sequence[int] | None = None,
        runs: Sequence[str] | None = None,
        variants: Sequence[str] | None = None,
        reglue: Sequence[str] | None = None,
        force: bool = False,
        workers: int | None = None,
        **rig: float | None,
    ) -> SimulateRequest:
        """params.yaml ``simulate`` where the caller gave nothing. The truth goes to
        ``simulate.truth`` only for the default campaign folder: a campaign written elsewhere
        gets a truth folder only when asked for one."""
        from tirelake.rig.schedule import PRESETS
        from tirelake.rig.variants import variant

        section = params["simulate"]
        preset = preset or section["preset"]
        if preset not in PRESETS:
            raise BadInputError(f"unknown preset '{preset}'; choose one of {', '.join(PRESETS)}")
        chosen = {key: value for key, value in rig.items() if value is not None}
        for key, value in chosen.items():
            if value <= 0:
                raise BadInputError(f"--{key.replace('_', '-')} must be positive (got {value})")
        for name in variants or ():
            variant(name)  # an unknown name is refused before anything is simulated
        return cls(
            preset=preset,
            seed=int(section["seed"] if seed is None else seed),
            out=resolve(out or section["out"]),
            truth=resolve(truth)
            if truth is not None
            else (resolve(section["truth"]) if out is None else None),
            config=config,
            force=force,
            days=tuple(days or ()),
            runs=tuple(runs or ()),
            workers=workers,
            rig=chosen,
            variants=tuple(variants or ()),
            reglue=tuple(reglue or ()),
            figures=resolve(figures) if figures is not None else None,
        )


def n_runs(request: SimulateRequest) -> int:
    """How many runs the request simulates (for a progress bar)."""
    from tirelake.rig.schedule import PRESETS, build_plan
    from tirelake.rig.variants import apply_variants

    if request.runs:
        return len(request.runs)
    return len(build_plan(apply_variants(request.variants, request.config, PRESETS[request.preset])[1]))


def simulate_campaign(
    request: SimulateRequest, progress: Callable[[Any], None] | None = None
) -> tuple[Any, list[Path]]:
    """Write the campaign (and its truth) only once everything is simulated; then its figures.

    Returns the simulator's result and the figure files written (none without ``figures``).
    """
    from tirelake.features.campaign_figures import plot_campaign
    from tirelake.rig.simulator import default_campaign, simulate

    result = simulate(
        preset=request.preset,
        seed=request.seed,
        out=request.out,
        truth=request.truth,
        force=request.force,
        config=request.config,
        campaign=default_campaign(request.preset, **request.rig),
        days=list(request.days) or None,
        runs=list(request.runs) or None,
        workers=request.workers,
        progress=progress,
        variants=request.variants,
        reglue=request.reglue,
    )
    written: list[Path] = []
    if request.figures is not None:
        written = plot_campaign(request.out, request.figures, truth_dir=request.truth)
    return result, written


__all__ = ["SimulateRequest", "n_runs", "simulate_campaign"]
