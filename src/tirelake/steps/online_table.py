"""A revolutions table made by the stream: to train (and score) models on windows filtered the online way.

The default online filter (bounded zero-phase) gives the batch pipeline's windows, so the batch
champions are the online champions. A stream filtered differently — ``filter="causal"``, which
saves the filter's look-ahead — sees other windows (the Butterworth's phase delay shifts and
skews the patch's edges), and a model must learn from those. This module replays the lake's runs
through the streaming estimator and returns a table in the ``revolutions`` schema's terms (keys,
maneuver, windows, labels from the lake's clock-aligned Flat-Trac forces, flags, ``usable``), which
``tirelake.steps.train.train_force_method(…, table=online_table(…))`` trains on like any other:

    from tirelake.steps.train import train_force_method
    from tirelake.steps.online_table import online_table

    table = online_table(lake, campaign, filter="causal")
    train_force_method(lake, "Fz", "nn", table=table)   # registered as tire-fz, like a batch model

(The registered version is then tagged with the table's hash; which champion serves which filter
is the caller's choice of ``--model-uri``.)
"""

from __future__ import annotations

import hashlib

import numpy as np
import polars as pl

from tirelake.features.inputs import RunForces
from tirelake.features.params import FeatureParams
from tirelake.online.config import FilterMode, StreamConfig
from tirelake.online.estimate import estimates_frame
from tirelake.online.estimator import StreamingEstimator
from tirelake.online.scoring import MEASURED_SUFFIX, add_labels


def stream_run_table(
    signals, forces: RunForces | None, config: StreamConfig, chunk_samples: int = 1000
) -> pl.DataFrame:
    """One run through the stream (no model): the estimates' frame with windows and labels."""
    est = StreamingEstimator(config)
    out = []
    n = signals.n_samples
    for a in range(0, n, chunk_samples):
        b = min(n, a + chunk_samples)
        out += est.feed(
            signals.ax[a:b], signals.ay[a:b], signals.az[a:b], signals.encoder[a:b], signals.index[a:b]
        )
    out += est.finish()
    frame = estimates_frame(out, windows=True)
    if forces is not None:
        frame = add_labels(frame, forces)
    return frame


def online_table(
    lake,
    campaign: str | None = None,
    *,
    filter: FilterMode = "causal",
    features: FeatureParams | None = None,
    chunk_samples: int = 1000,
) -> tuple[pl.DataFrame, str, str]:
    """Every committed run of a campaign streamed with ``filter``: (table, campaign, content hash).

    The table has the columns ``models.dataset.build_dataset`` reads (keys, ``maneuver``,
    ``usable``, ``ax_win``/``ay_win``/``az_win``, ``fx_n``/``fy_n``/``fz_n``); ``usable`` also
    requires a label, as in the batch table.
    """
    from tirelake.steps.featurize import lake_campaigns, load_run, plan_runs

    campaigns = lake_campaigns(lake)
    campaign = campaign or (campaigns[0] if len(campaigns) == 1 else None)
    if campaign is None:
        from tirelake.errors import BadInputError

        raise BadInputError(f"{lake}: the lake holds campaigns {', '.join(campaigns)}; choose one")
    frames = []
    for job in plan_runs(lake, campaign):
        signals, forces, info = load_run(lake, job)
        config = StreamConfig(
            signals.sample_rate_hz, signals.counts_per_rev, signals.range_g, info.unloaded_radius_m,
            liner_radius_m=signals.liner_radius_m, features=features or FeatureParams(), filter=filter,
        )  # fmt: skip
        frame = stream_run_table(signals, forces, config, chunk_samples)
        labels = ("fx_n", "fy_n", "fz_n")
        if forces is None:  # an unlabelled run: its revolutions are kept, without labels
            frame = frame.with_columns(
                pl.lit(None, pl.Float64).alias(f"{c}{MEASURED_SUFFIX}") for c in labels
            )
        frame = frame.with_columns(pl.col(f"{c}{MEASURED_SUFFIX}").alias(c) for c in labels)
        labelled = pl.all_horizontal(pl.col(c).is_not_null() for c in labels)
        frame = frame.with_columns(
            pl.lit(info.campaign).alias("campaign"),
            pl.lit(info.day).alias("day"),
            pl.lit(info.run).alias("run"),
            pl.lit(info.maneuver).alias("maneuver"),
            (pl.col("usable") & labelled).alias("usable"),
        )
        frames.append(frame)
    table = pl.concat(frames, how="vertical_relaxed") if frames else pl.DataFrame()
    digest = hashlib.sha256(filter.encode())
    if table.height:
        digest.update(np.ascontiguousarray(table.hash_rows(seed=0).to_numpy()).tobytes())
    return table, campaign, digest.hexdigest()[:16]


__all__ = ["online_table", "stream_run_table"]
