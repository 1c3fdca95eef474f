"""Non-finite values are faults, blank lines nothing, every error names its line (issue 20, items 3–4).

The probe that found them: 10 ``inf`` FZ rows stored as inf with no flag (featurize then unlabelled
21 of the run's 24 revolutions), ``inf`` in the sync channel stored with quality 0, campaign.yaml
accepting ``.inf`` for a rate and for ``range_g``, and three trailing blank lines in a .dat file
quarantining a valid run as "line 3: has empty fields".
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tirelake_tests_campaign_fixtures as cf  # loaded by this folder's conftest.py
import yaml

from tirelake.errors import BadInputError, RawFormatError
from tirelake.lake import store
from tirelake.lake.scan import scan_table
from tirelake.lake.schemas import Q_NAN
from tirelake.rig.flattrac_io import read_flattrac_dat
from tirelake.steps.ingest import ingest_campaign

RUN, DAY = "FR-060-01", cf.DAY1


def _keys() -> dict[str, object]:
    import datetime as dt

    return {"campaign": "fixture-campaign", "day": dt.date.fromisoformat(DAY), "run": RUN}


def _runs_row(lake: Path) -> dict:
    return store.read_part(lake, "runs", _keys()).to_pylist()[0]


def test_inf_in_the_daq_channels_is_null_and_flagged_like_nan(tiny, lake):
    def infinite(rec):
        rec.ax[1000:1004] = np.inf
        rec.az[2000] = -np.inf
        rec.sync[5] = np.inf

    cf.rewrite_tdms(tiny / DAY / f"{RUN}.tdms", infinite)
    by_run = {o.run: o for o in ingest_campaign(tiny, lake).outcomes}
    assert by_run[RUN].status == "ingested" and "nan_samples" in by_run[RUN].flags
    signals = scan_table(lake, "signals", runs=RUN).collect()
    assert signals["ax_g"].null_count() == 4 and signals["az_g"].null_count() == 1
    assert signals["sync_v"].null_count() == 1
    for column in ("ax_g", "az_g", "sync_v"):
        assert not signals[column].is_infinite().any(), column  # never stored as a value
    assert (signals["quality"] & Q_NAN > 0).sum() == 6
    assert _runs_row(lake)["nan_samples"] == 6


def test_inf_in_the_flattrac_forces_is_null_and_flagged(tiny, lake):
    def infinite(rec):
        rec.channels["FZ"][10:20] = np.inf

    cf.rewrite_dat(tiny / DAY / f"{RUN}.dat", infinite)
    by_run = {o.run: o for o in ingest_campaign(tiny, lake).outcomes}
    assert by_run[RUN].status == "ingested" and "forces_nan" in by_run[RUN].flags
    forces = scan_table(lake, "forces", runs=RUN).collect()
    assert forces["fz_n"].null_count() == 10 and not forces["fz_n"].is_infinite().any()
    assert _runs_row(lake)["forces_nan_samples"] == 10


NOT_A_RATE = [
    ("flattrac.sample_rate_hz", ".inf"),
    ("sensor.range_g", ".inf"),  # silently disabled the saturation check
    ("daq.sample_rate_hz", ".nan"),
    ("sensor.range_g", "-50"),
]


@pytest.mark.parametrize(("key", "value"), NOT_A_RATE)
def test_campaign_yaml_refuses_a_non_finite_or_non_positive_rate_or_range(tiny, lake, key, value):
    path = tiny / "campaign.yaml"
    doc = yaml.safe_load(path.read_text())
    section, name = key.split(".")
    doc[section][name] = yaml.safe_load(value)
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(BadInputError, match=rf"{key}.*positive, finite number"):
        ingest_campaign(tiny, lake)
    assert not lake.exists() or not any(lake.rglob("*.parquet"))


def _dat_lines(tiny: Path) -> tuple[Path, list[str]]:
    path = tiny / DAY / f"{RUN}.dat"
    return path, path.read_text().splitlines()


def test_blank_lines_trailing_or_inside_are_skipped(tiny, tmp_path):
    path, lines = _dat_lines(tiny)
    clean = read_flattrac_dat(path)
    for name, text in {
        "trailing": "\n".join(lines) + "\n\n\n\n",
        "inside": "\n".join([*lines[:400], "", "   ", *lines[400:]]) + "\n",
        "crlf": "\r\n".join([*lines[:10], "", *lines[10:]]) + "\r\n",
    }.items():
        damaged = tmp_path / f"{name}.dat"
        damaged.write_bytes(text.encode())
        read = read_flattrac_dat(damaged)
        assert read.n_samples == clean.n_samples, name
        for channel, values in clean.channels.items():
            assert np.array_equal(read[channel], values), (name, channel)


def test_errors_name_the_line_in_the_file_past_blank_lines(tiny, tmp_path):
    _, lines = _dat_lines(tiny)
    body = [*lines[:400], "", "", *lines[400:]]  # file lines 401 and 402 are blank
    bad = list(body)
    fields = bad[449].split("\t")
    bad[449] = "\t".join(["x1", *fields[1:]])  # file line 450
    damaged = tmp_path / "bad.dat"
    damaged.write_text("\n".join(bad) + "\n")
    with pytest.raises(RawFormatError, match="line 450"):
        read_flattrac_dat(damaged)
    repeated = list(body)
    repeated[499] = repeated[498]  # file line 500 repeats 499: ET does not increase there
    damaged.write_text("\n".join(repeated) + "\n")
    with pytest.raises(RawFormatError, match=r"line 500: ET does not increase"):
        read_flattrac_dat(damaged)
    tabs = list(body)
    tabs[299] = "\t" * (len(fields) - 1)  # file line 300: a row of empty fields is not blank
    damaged.write_text("\n".join(tabs) + "\n")
    with pytest.raises(RawFormatError, match="line 300"):
        read_flattrac_dat(damaged)
