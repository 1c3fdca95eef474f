"""``tirelake simulate`` and ``tirelake plot``: write a simulated campaign, look at a campaign."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any

import typer
import yaml

from tirelake.config import load_params, resolve
from tirelake.errors import BadInputError


def _apply_settings(config: Any, settings: list[str]) -> Any:
    """``section.field=value`` overrides of the simulator's parameters (values parsed as YAML)."""
    for setting in settings:
        key, sep, text = setting.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot:
            raise BadInputError(
                f"--set '{setting}': write it as section.field=value, e.g. liner.gravity=false"
            )
        if section == "tire":
            config = dataclasses.replace(
                config, tire_overrides={**config.tire_overrides, name: yaml.safe_load(text)}
            )
            continue
        if not hasattr(config, section) or not dataclasses.is_dataclass(getattr(config, section)):
            sections = [f.name for f in dataclasses.fields(config) if f.name != "tire_overrides"] + ["tire"]
            raise BadInputError(
                f"--set '{setting}': no parameter section '{section}' (sections: {', '.join(sections)})"
            )
        params = getattr(config, section)
        names = {f.name for f in dataclasses.fields(params)}
        if name not in names:
            raise BadInputError(
                f"--set '{setting}': section '{section}' has no parameter '{name}' "
                f"(see `tirelake simulate --list-params`)"
            )
        value = yaml.safe_load(text)
        current = getattr(params, name)
        if isinstance(current, tuple) and isinstance(value, list):
            value = tuple(value)
        config = dataclasses.replace(config, **{section: dataclasses.replace(params, **{name: value})})
    return config


def _list_params(config: Any) -> str:
    lines = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            for p in dataclasses.fields(value):
                lines.append(f"{f.name}.{p.name} = {getattr(value, p.name)!r}")
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    @app.command("simulate")
    def simulate_command(
        preset: Annotated[
            str | None, typer.Option(help="paper (the paper's Table 1 over three days) or smoke")
        ] = None,
        seed: Annotated[
            int | None, typer.Option(help="Random seed: the same seed writes the same bytes")
        ] = None,
        out: Annotated[Path | None, typer.Option(help="Campaign folder to write (must be empty)")] = None,
        truth: Annotated[
            Path | None, typer.Option(help="Folder for the ground truth (outside the campaign)")
        ] = None,
        force: Annotated[bool, typer.Option("--force", help="Replace a non-empty --out / --truth")] = False,
        days: Annotated[
            list[int] | None, typer.Option("--day", help="Only this test day (1, 2, 3); repeatable")
        ] = None,
        runs: Annotated[list[str] | None, typer.Option("--run", help="Only this run id; repeatable")] = None,
        settings: Annotated[
            list[str] | None,
            typer.Option("--set", help="Override a model parameter: section.field=value (see --list-params)"),
        ] = None,
        daq_rate: Annotated[
            float | None, typer.Option(help="DAQ sample rate [Hz] of the simulated rig")
        ] = None,
        flattrac_rate: Annotated[float | None, typer.Option(help="Flat-Trac sample rate [Hz]")] = None,
        encoder_cpr: Annotated[int | None, typer.Option(help="Encoder counts per revolution")] = None,
        variants: Annotated[
            list[str] | None,
            typer.Option(
                "--variant",
                help="A liner or mount variant (repeatable, they compose): standard, excess-curvature, "
                "asymmetric, short-patch, reversed, near-index; see docs/simulator.md",
            ),
        ] = None,
        reglue: Annotated[
            list[str] | None,
            typer.Option(
                "--reglue",
                help="A run before which the sensor is glued anew, for the rest of its day "
                "(repeatable): an installation change featurize must find",
            ),
        ] = None,
        figures: Annotated[
            Path | None, typer.Option(help="Draw the overview figures into this folder")
        ] = None,
        workers: Annotated[int | None, typer.Option(help="Processes (default: one per core)")] = None,
        list_params: Annotated[
            bool, typer.Option("--list-params", help="Print every model parameter and exit")
        ] = False,
    ) -> None:
        """Write a simulated campaign folder in the rig's export format (campaign.yaml, test_plan.csv,
        one folder per day with <run>.tdms and <run>.dat), and optionally its ground truth.

        Reads defaults from params.yaml's `simulate` section. Writes --out (and --truth) only
        once everything is simulated: an interrupted run leaves nothing behind.
        """
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        from tirelake.rig.simulator import SimulatorConfig
        from tirelake.steps.simulate import SimulateRequest, n_runs, simulate_campaign

        config = _apply_settings(SimulatorConfig(), settings or [])
        if list_params:
            typer.echo(_list_params(config))
            return
        request = SimulateRequest.from_params(
            load_params(),
            preset=preset,
            seed=seed,
            out=out,
            truth=truth,
            force=force,
            config=config,
            days=days,
            runs=runs,
            workers=workers,
            daq_rate_hz=daq_rate,
            flattrac_rate_hz=flattrac_rate,
            encoder_counts_per_rev=encoder_cpr,
            variants=variants,
            reglue=reglue,
            figures=figures,
        )
        console = Console(stderr=True)
        with Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        ) as bar:
            task = bar.add_task(f"simulating {request.preset}", total=n_runs(request))
            result, written = simulate_campaign(request, progress=lambda _run: bar.advance(task))
        typer.echo(
            f"simulated {len(result.plan)} runs of campaign {result.campaign.campaign_id} "
            f"({result.n_daq_samples:,} DAQ samples per channel, {result.n_revolutions:,} revolutions) "
            f"in {result.seconds:.1f} s -> {request.out}"
            + (f"; ground truth -> {request.truth}" if request.truth else "")
        )
        if written:
            typer.echo(f"figures: {', '.join(str(p) for p in written)}")

    @app.command("plot")
    def plot_command(
        campaign: Annotated[
            Path, typer.Argument(help="A campaign folder (campaign.yaml, test_plan.csv, days)")
        ],
        runs: Annotated[
            list[str] | None, typer.Option("--run", help="Run id (repeatable; default: one per maneuver)")
        ] = None,
        revolution: Annotated[
            int | None, typer.Option(help="Whole revolution to draw (default: the middle one)")
        ] = None,
        truth: Annotated[
            Path | None, typer.Option(help="Simulator ground truth, to mark the true patch")
        ] = None,
        out: Annotated[Path, typer.Option(help="Folder for the PNG files")] = Path(
            "reports/figures/campaign"
        ),
    ) -> None:
        """Draw one revolution of the three axes with the contact patch marked, and the Flat-Trac
        forces over the run (the paper's Figures 5 and 6), for a campaign folder straight from the rig."""
        from tirelake.features.campaign_figures import plot_campaign

        campaign_dir = resolve(campaign)
        if not (campaign_dir / "campaign.yaml").is_file():
            raise BadInputError(f"{campaign_dir}: is not a campaign folder (no campaign.yaml)")
        written = plot_campaign(
            campaign_dir,
            resolve(out),
            runs=runs or None,
            truth_dir=resolve(truth) if truth else None,
            revolution=revolution,
        )
        for path in written:
            typer.echo(str(path))
