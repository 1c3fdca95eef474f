"""The simulator as a product: folder contents, determinism, presets, bad input, and the physics
as it shows in the files a rig would hand over (read back with the product's own readers)."""

from __future__ import annotations

import errno
import hashlib
import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from tirelake.errors import BadInputError
from tirelake.features.filters import zero_phase_lowpass
from tirelake.rig import simulator as sim
from tirelake.rig.campaign import read_campaign_yaml
from tirelake.rig.flattrac_io import read_flattrac_dat
from tirelake.rig.schedule import PRESETS, build_plan, build_program, revolution_rate_hz
from tirelake.rig.tdms_io import read_daq_tdms
from tirelake.rig.test_plan import read_test_plan

TWO_RUNS = ["d1_fr_v060_step", "d2_dr_v030_step"]


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_campaign_folder_holds_only_what_a_rig_hands_over(smoke_dir: Path, smoke_truth: Path) -> None:
    spec = read_campaign_yaml(smoke_dir / "campaign.yaml")
    plan = read_test_plan(smoke_dir / "test_plan.csv")
    expected = {"campaign.yaml", "test_plan.csv"} | {
        f"{row.day_folder}/{row.run_id}.{ext}" for row in plan.rows for ext in ("tdms", "dat")
    }
    assert set(_digest(smoke_dir)) == expected
    assert not any(p.suffix == ".parquet" for p in smoke_dir.rglob("*"))  # the truth lives elsewhere
    assert (smoke_truth / "revolutions.parquet").is_file() and (smoke_truth / "runs.parquet").is_file()
    assert len(plan.rows) == len(build_plan(PRESETS["smoke"]))
    assert {r.maneuver for r in plan.rows} == {"free_rolling", "cornering", "driving"}
    assert len({r.day for r in plan.rows}) == 3
    assert spec.raw["simulated"]["preset"] == "smoke"


def test_same_seed_same_bytes_whatever_the_workers(tmp_path: Path) -> None:
    a = sim.simulate("smoke", 11, tmp_path / "a", truth=tmp_path / "ta", runs=TWO_RUNS, workers=1)
    b = sim.simulate("smoke", 11, tmp_path / "b", truth=tmp_path / "tb", runs=TWO_RUNS, workers=2)
    c = sim.simulate("smoke", 12, tmp_path / "c", runs=TWO_RUNS, workers=1)
    assert _digest(a.campaign_dir) == _digest(b.campaign_dir)
    assert _digest(a.truth_dir) == _digest(b.truth_dir)
    differing = [
        k
        for k, v in _digest(c.campaign_dir).items()
        if k.endswith(".tdms") and _digest(a.campaign_dir)[k] != v
    ]
    assert len(differing) == 2


def test_a_selected_run_is_the_same_as_in_the_full_campaign(tmp_path: Path, smoke_dir: Path) -> None:
    sim.simulate("smoke", 7, tmp_path / "one", runs=["d2_dr_v030_step"])
    rel = "2019-06-11/d2_dr_v030_step.tdms"
    assert (tmp_path / "one" / rel).read_bytes() == (smoke_dir / rel).read_bytes()


def test_paper_preset_is_sized_like_the_paper() -> None:
    """Revolutions per maneuver from the programs (no simulation needed): near 6833 / 2713 / 352."""
    preset = PRESETS["paper"]
    revs = {"free_rolling": 0.0, "cornering": 0.0, "driving": 0.0}
    for row in build_plan(preset):
        program = build_program(row, preset, 0.302, preroll_s=1.5)
        duration = program.preroll_s + program.duration_s + program.postroll_s
        revs[row.maneuver] += duration * revolution_rate_hz(row.speed_kph, 0.302)
    assert sum(revs.values()) == pytest.approx(6833, rel=0.05)
    assert revs["cornering"] == pytest.approx(2713, rel=0.05)
    assert revs["driving"] == pytest.approx(352, rel=0.08)


def test_other_rig_rates_and_encoder_resolution(tmp_path: Path) -> None:
    campaign = sim.default_campaign(
        "smoke", daq_rate_hz=20000.0, flattrac_rate_hz=500.0, encoder_counts_per_rev=4096
    )
    sim.simulate("smoke", 3, tmp_path / "c", runs=["d1_fr_v030_step"], campaign=campaign)
    spec = read_campaign_yaml(tmp_path / "c" / "campaign.yaml")
    assert (spec.daq_rate_hz, spec.flattrac_rate_hz, spec.encoder_counts_per_rev) == (20000.0, 500.0, 4096)
    daq = read_daq_tdms(tmp_path / "c" / "2019-06-10" / "d1_fr_v030_step.tdms", expected_rate_hz=20000.0)
    ft = read_flattrac_dat(tmp_path / "c" / "2019-06-10" / "d1_fr_v030_step.dat", expected_rate_hz=500.0)
    assert ft.sample_rate_hz == pytest.approx(500.0)
    pulses = np.flatnonzero(daq.index)
    counts_per_rev = np.diff(daq.encoder[pulses].astype(np.int64))
    assert np.all(np.abs(counts_per_rev - 4096) <= 1)


# ----------------------------------------------------------------------------- bad input


def test_bad_inputs_write_nothing(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="unknown preset 'huge'"):
        sim.simulate("huge", 1, tmp_path / "x")
    with pytest.raises(BadInputError, match="bad seed"):
        sim.simulate("smoke", -3, tmp_path / "x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    with pytest.raises(BadInputError, match=r"not empty.*--force"):
        sim.simulate("smoke", 1, tmp_path / "full", runs=TWO_RUNS)
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["keep.txt"]
    assert not (tmp_path / "x").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full"]


def test_force_replaces_only_once_the_new_campaign_is_whole(tmp_path: Path) -> None:
    out = tmp_path / "c"
    out.mkdir()
    (out / "old.txt").write_text("old")
    sim.simulate("smoke", 1, out, runs=TWO_RUNS[:1], force=True)
    assert not (out / "old.txt").exists() and (out / "campaign.yaml").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]  # no staging or trash left


def test_no_space_left_is_a_clear_error_and_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = {"n": 0}
    real = sim.write_flattrac_dat

    def full_disk(*args, **kwargs):  # the disk fills up while the second run is written
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*args, **kwargs)

    monkeypatch.setattr(sim, "write_flattrac_dat", full_disk)
    with pytest.raises(BadInputError, match="no space left"):
        sim.simulate("smoke", 1, tmp_path / "c", truth=tmp_path / "t", runs=TWO_RUNS, workers=1)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--preset", "huge"], "unknown preset"),
        (["--seed", "-1"], "bad seed"),
        (["--seed", "abc"], "seed"),
        (["--set", "liner.nonsense=1"], "no parameter 'nonsense'"),
        (["--variant", "bumpy"], "unknown liner variant 'bumpy'"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    out = tmp_path / "c"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tirelake.cli.__main__",
            "simulate",
            "--out",
            str(out),
            "--run",
            "d1_fr_v030_step",
            *args,
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_cli_refuses_a_non_empty_folder(tmp_path: Path) -> None:
    out = tmp_path / "c"
    out.mkdir()
    (out / "x").write_text("x")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tirelake.cli.__main__",
            "simulate",
            "--out",
            str(out),
            "--run",
            "d1_fr_v030_step",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2 and "not empty" in proc.stderr
    assert [p.name for p in out.iterdir()] == ["x"]


# ----------------------------------------------------------------------------- physics in the files


def _run(smoke_dir: Path, run_id: str):
    spec = read_campaign_yaml(smoke_dir / "campaign.yaml")
    row = read_test_plan(smoke_dir / "test_plan.csv").by_run()[run_id]
    folder = smoke_dir / row.day_folder
    daq = read_daq_tdms(folder / f"{run_id}.tdms", spec.daq_rate_hz)
    ft = read_flattrac_dat(folder / f"{run_id}.dat", spec.flattrac_rate_hz)
    return spec, row, daq, ft


def _revolutions(daq, cutoff: float = 400.0):
    """Whole revolutions between index pulses, each as (angle_deg, filtered ax, ay, az)."""
    pulses = np.flatnonzero(daq.index)
    filtered = {k: zero_phase_lowpass(daq.channel(k), daq.sample_rate_hz, cutoff) for k in ("ax", "ay", "az")}
    for lo, hi in itertools.pairwise(pulses[1:-1]):
        angle = (daq.encoder[lo:hi] - daq.encoder[lo]) * 360.0 / 2048
        yield (
            angle,
            filtered["ax"][lo:hi],
            filtered["ay"][lo:hi],
            filtered["az"][lo:hi],
            (hi - lo) / daq.sample_rate_hz,
        )


def test_radial_signal_in_the_tdms_matches_the_rotation(smoke_dir: Path) -> None:
    spec, _, daq, _ = _run(smoke_dir, "d1_fr_v060_step")
    ratios, floors, peaks = [], [], []
    for angle, _ax, _ay, az, period in _revolutions(daq):
        omega = 2 * math.pi / period
        centripetal = omega**2 * spec.tire.liner_radius_m / 9.80665
        away = (angle < 90) | (angle > 270)
        ratios.append(np.median(az[away]) / centripetal)
        floors.append(np.min(az))
        peaks.append(np.max(az) / centripetal)
    assert np.median(ratios) == pytest.approx(1.0, abs=0.03)  # outside the patch: ω²r (gain error ≤ 3 %)
    assert np.all(np.array(peaks) > 1.3) and np.all(np.array(peaks) < 2.5)
    assert np.median(floors) < 0.15 * np.median(peaks)  # the flat patch drops the reading to near 0


def test_circumferential_peaks_have_opposite_signs(smoke_dir: Path) -> None:
    _, _, daq, _ = _run(smoke_dir, "d1_fr_v030_step")
    for angle, ax, _ay, _az, _ in _revolutions(daq):
        i_max, i_min = int(np.argmax(ax)), int(np.argmin(ax))
        assert ax[i_max] > 5 and ax[i_min] < -5
        assert 5 < angle[i_min] - angle[i_max] < 40  # B (max) comes before D (min), a patch apart


def test_lateral_force_and_signal_follow_the_slip_angle(smoke_dir: Path) -> None:
    _, _, _, ft = _run(smoke_dir, "d2_co_v060_fz2080_step")
    fz, fy, sa = -ft["FZ"], ft["FY"], ft["SA"]
    at_6 = np.abs(np.abs(sa) - 6.0) < 0.05
    ratio = np.abs(fy[at_6]) / fz[at_6]
    assert np.median(ratio) == pytest.approx(1.1, abs=0.12)  # saturating near μ Fz, μ = 1.1
    assert np.all(np.sign(fy[np.abs(sa) > 2]) == -np.sign(sa[np.abs(sa) > 2]))  # SAE: Fy opposes SA


def test_drive_torque_650_is_close_to_saturation(smoke_dir: Path) -> None:
    _, _, _, ft = _run(smoke_dir, "d2_dr_v030_step")
    tq, fx, fz = ft["TQ"], ft["FX"], -ft["FZ"]
    top = np.abs(tq - 650) < 5
    low = np.abs(tq - 207) < 5
    assert np.median(fx[top] / fz[top]) == pytest.approx(1.03, abs=0.08)
    assert np.median(fx[low]) == pytest.approx(665, rel=0.08)


def test_truth_clocks_explain_the_sync_edges(smoke_dir: Path, smoke_truth: Path) -> None:
    truth = (
        pl.read_parquet(smoke_truth / "runs.parquet")
        .filter(pl.col("run") == "d1_fr_v090_tri")
        .row(0, named=True)
    )
    _, _, daq, ft = _run(smoke_dir, "d1_fr_v090_tri")
    daq_edges = np.flatnonzero(np.diff((daq.sync > 2.5).astype(np.int8)) == 1) / daq.sample_rate_hz
    ft_high = ft["SYNC"] > 2.5
    ft_edges = ft["ET"][1:][np.diff(ft_high.astype(np.int8)) == 1]
    mapped = truth["ft_to_daq_offset_s"] + truth["ft_to_daq_scale"] * ft_edges
    mapped = mapped[(mapped > 0) & (mapped < daq.duration_s - 0.02)]  # the pulses both recorded
    assert mapped.size >= 3
    nearest = np.min(np.abs(mapped[:, None] - daq_edges[None, :]), axis=1)
    assert np.all(nearest < 1.0 / ft.sample_rate_hz + 1e-4)
    assert abs(truth["ft_to_daq_scale"] - 1) > 1e-7  # the clocks do drift apart


def test_lateral_signal_has_the_slip_angle_sign_and_size(smoke_dir: Path, smoke_truth: Path) -> None:
    """The belt's lateral deflection shows in ay: ±6° differ by a few g to ~15 g at 60 km/h (§2.4)."""
    run = "d2_co_v060_fz4160_step"
    _, _, daq, ft = _run(smoke_dir, run)
    clock = pl.read_parquet(smoke_truth / "runs.parquet").filter(pl.col("run") == run).row(0, named=True)
    t_ft = (np.arange(daq.n_samples) / daq.sample_rate_hz - clock["ft_to_daq_offset_s"]) / clock[
        "ft_to_daq_scale"
    ]
    daq_slip = np.interp(t_ft, ft["ET"], ft["SA"])
    windows = {+1: [], -1: []}
    pulses = np.flatnonzero(daq.index)
    ay = zero_phase_lowpass(daq.ay, daq.sample_rate_hz)
    ax = zero_phase_lowpass(daq.ax, daq.sample_rate_hz)
    for lo, hi in itertools.pairwise(pulses[1:-1]):
        sa = float(np.median(daq_slip[lo:hi]))
        if abs(abs(sa) - 6.0) > 0.1:
            continue
        centre = lo + (int(np.argmax(ax[lo:hi])) + int(np.argmin(ax[lo:hi]))) // 2
        half = (hi - lo) * 25 // 360
        windows[int(np.sign(sa))].append(ay[centre - half : centre + half])
    assert windows[+1] and windows[-1]
    n = min(len(w) for w in (*windows[+1], *windows[-1]))
    plus = np.mean([w[:n] for w in windows[+1]], axis=0)
    minus = np.mean([w[:n] for w in windows[-1]], axis=0)
    signature = 0.5 * (plus - minus)
    extreme = signature[np.argmax(np.abs(signature))]
    assert extreme > 0  # of the sign of the slip angle
    assert 3.0 < abs(extreme) < 16.0
