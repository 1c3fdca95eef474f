"""The Prefect flow ``estimate-forces`` (a real test server), and the online training table."""

from __future__ import annotations

import polars as pl
import pytest


@pytest.mark.slow
def test_the_flow_estimates_like_the_cli_and_publishes_the_nrms(champions, raw_runs, tmp_path):
    from prefect.artifacts import Artifact
    from prefect.testing.utilities import prefect_test_harness

    from tirelake.flows.estimate import estimate_forces
    from tirelake.steps.estimate import estimate_run

    run = raw_runs("d2_co_v060_fz4160_step")
    direct = estimate_run(run.tdms, dat=run.dat, out=tmp_path / "cli.parquet", plot=False)
    with prefect_test_harness(server_startup_timeout=60):
        state = estimate_forces(
            str(run.tdms), dat=str(run.dat), out=str(tmp_path / "flow.parquet"), return_state=True
        )
        assert state.is_completed(), state
        summary = state.result()
        artifact = Artifact.get("estimate-forces-nrms")
    assert artifact is not None and "Fz" in str(artifact.data) and "coverage" in str(artifact.data)
    assert "out_of_domain_share" in str(artifact.data) and summary["out_of_domain"]["any"] >= 0
    assert summary["revolutions"] == direct.revolutions and summary["nrms"]["Fz"] == pytest.approx(
        direct.scores["Fz"], rel=1e-12
    )
    flow_frame, cli_frame = (
        pl.read_parquet(tmp_path / "flow.parquet"),
        pl.read_parquet(tmp_path / "cli.parquet"),
    )
    assert flow_frame.equals(cli_frame)


@pytest.mark.slow
def test_the_online_table_trains_like_the_batch_table(smoke_lake, lake_revolutions):
    """Windows filtered the online way train through the same dataset code (the causal mode's champion)."""
    from tirelake.models import dataset_for
    from tirelake.steps.online_table import online_table

    zero_phase, campaign, digest = online_table(smoke_lake, filter="zero-phase")
    causal, _, other = online_table(smoke_lake, filter="causal")
    assert campaign == lake_revolutions["campaign"][0] and digest != other
    keys = ["run", "revolution"]
    both = (
        lake_revolutions.filter(pl.col("usable"))
        .select(*keys, "fz_n")
        .join(zero_phase.filter(pl.col("usable")).select(*keys, pl.col("fz_n").alias("online")), on=keys)
    )
    assert both.height >= 0.97 * lake_revolutions["usable"].sum()
    assert (both["fz_n"] - both["online"]).abs().median() < 1.0  # the same labels, mostly the same spans
    for table in (zero_phase, causal):
        dataset = dataset_for(table, "Fz", "nn")
        assert dataset.X.shape[1] == 142 and len(dataset) >= 0.97 * lake_revolutions["usable"].sum()
