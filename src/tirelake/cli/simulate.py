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

        from tirelake.features.campaign_figures import plot_campaign
        from tirelake.rig.schedule import PRESETS, build_plan
        from tirelake.rig.simulator import SimulatorConfig, default_campaign, simulate
        from tirelake.rig.variants import apply_variants, variant

        config = _apply_settings(SimulatorConfig(), settings or [])
        if list_params:
            typer.echo(_list_params(config))
            return
        params = load_params()["simulate"]
        preset = preset or params["preset"]
        seed = params["seed"] if seed is None else seed
        out_dir = resolve(out or params["out"])
        truth_dir = (
            resolve(truth) if truth is not None else (resolve(params["truth"]) if out is None else None)
        )
        if preset not in PRESETS:
            raise BadInputError(f"unknown preset '{preset}'; choose one of {', '.join(PRESETS)}")
        overrides: dict[str, Any] = {}
        if daq_rate is not None:
            overrides["daq_rate_hz"] = daq_rate
        if flattrac_rate is not None:
            overrides["flattrac_rate_hz"] = flattrac_rate
        if encoder_cpr is not None:
            overrides["encoder_counts_per_rev"] = encoder_cpr
        for key, value in overrides.items():
            if value <= 0:
                raise BadInputError(f"--{key.replace('_', '-')} must be positive (got {value})")
        for name in variants or ():
            variant(name)  # an unknown name is refused before anything is simulated
        campaign = default_campaign(preset, **overrides)
        n_runs = len(build_plan(apply_variants(variants or (), config, PRESETS[preset])[1]))
        console = Console(stderr=True)
        with Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        ) as bar:
            task = bar.add_task(f"simulating {preset}", total=len(runs) if runs else n_runs)
            result = simulate(
                preset=preset,
                seed=seed,
                out=out_dir,
                truth=truth_dir,
                force=force,
                config=config,
                campaign=campaign,
                days=days or None,
                runs=runs or None,
                workers=workers,
                progress=lambda _run: bar.advance(task),
                variants=tuple(variants or ()),
                reglue=tuple(reglue or ()),
            )
        typer.echo(
            f"simulated {len(result.plan)} runs of campaign {result.campaign.campaign_id} "
            f"({result.n_daq_samples:,} DAQ samples per channel, {result.n_revolutions:,} revolutions) "
            f"in {result.seconds:.1f} s -> {out_dir}"
            + (f"; ground truth -> {truth_dir}" if truth_dir else "")
        )
        if figures is not None:
            written = plot_campaign(out_dir, resolve(figures), truth_dir=truth_dir)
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
