"""The rig simulator: a campaign folder in the rig's real export format, and its ground truth.

It composes the pure models run by run (docs/dev/simulator-interfaces.md):

    plan row ─► commanded program ─► rig control lags ─► true forces (Magic Formula, relaxation)
            ─► wheel rotation, wind-up, sensor angle from the patch centre ─► liner specific force
            ─► structural vibration, tread pitch ─► sensor chain (mount, gain, noise, slip ring,
               clipping, quantisation) ─► TDMS;  true forces ─► load cells ─► Flat-Trac .dat
    controller clock ─► DAQ and Flat-Trac clocks ─► sync line in both files

Everything is vectorised over a run's samples; runs are independent and simulated in parallel
processes, each from its own random stream (``[seed, stream, index]``), so the bytes written
depend only on the seed, never on the number of workers. The folder is written to a temporary
sibling and renamed into place at the end: an interrupted or failed simulation leaves nothing.
"""

from __future__ import annotations

import datetime as dt
import errno
import math
import os
import shutil
import time
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from scipy.signal import lfilter, lfilter_zi

from tirelake.errors import BadInputError
from tirelake.rig import acquisition, liner, tire_model, vibration
from tirelake.rig.campaign import FORMAT_ID, CampaignSpec, TireSpec, write_campaign_yaml
from tirelake.rig.clocks import ClockParams, RunClocks, draw_run_clocks, sync_line
from tirelake.rig.flattrac_io import FlatTracRecording, write_flattrac_dat
from tirelake.rig.schedule import PRESETS, Preset, Program, build_plan, build_program
from tirelake.rig.tdms_io import DaqRecording, write_daq_tdms
from tirelake.rig.test_plan import PlanRow, write_test_plan
from tirelake.rig.variants import apply_variants

SIMULATOR_VERSION = "1"
G = 9.80665
# Random streams: one namespace per kind of draw, so adding a draw of one kind never shifts another.
_STREAM_RUN, _STREAM_DAY, _STREAM_CHIP, _STREAM_TIRE, _STREAM_REGLUE = 1, 2, 3, 4, 5


@dataclass(frozen=True)
class RigControlParams:
    """How the Flat-Trac follows its commands [E]: first-order lags on top of the slew-limited program."""

    load_lag_s: float = 0.08
    slip_lag_s: float = 0.04
    torque_lag_s: float = 0.05
    ft_stop_after_daq_s: tuple[float, float] = (0.1, 0.6)  # the F&M system stops recording a little later


@dataclass(frozen=True)
class SimulatorConfig:
    """Every effect's parameters; each model's dataclass has an ``enabled`` switch per effect."""

    tire_overrides: dict[str, float] = field(default_factory=dict)
    liner: liner.LinerParams = field(default_factory=liner.LinerParams)
    variability: tire_model.VariabilityParams = field(default_factory=tire_model.VariabilityParams)
    vibration: vibration.VibrationParams = field(default_factory=vibration.VibrationParams)
    sensor: acquisition.SensorChainParams = field(default_factory=acquisition.SensorChainParams)
    encoder: acquisition.EncoderParams = field(default_factory=acquisition.EncoderParams)
    load_cell: acquisition.LoadCellParams = field(default_factory=acquisition.LoadCellParams)
    clocks: ClockParams = field(default_factory=ClockParams)
    rig: RigControlParams = field(default_factory=RigControlParams)


def default_campaign(preset: str, **daq: Any) -> CampaignSpec:
    """The demo campaign's metadata: the paper's tire on an MTS Flat-Trac (docs/physics.md §1)."""
    spec = CampaignSpec(
        campaign_id=f"sim-pirelli-205-40r18-{preset}",
        tire=TireSpec(
            size="205/40R18", unloaded_radius_m=0.3106, liner_radius_m=0.298, nominal_pressure_kpa=220.0
        ),
        friction_coefficient=1.1,
        force_sign_convention="SAE",
        sensor_range_g=500.0,
        sensor_axes={"x": "circumferential", "y": "lateral", "z": "radial"},
        daq_rate_hz=10000.0,
        encoder_counts_per_rev=2048,
        flattrac_rate_hz=200.0,
        raw={},
    )
    return replace(spec, **daq) if daq else spec


@dataclass
class RunOutput:
    run_id: str
    revolutions: pa.Table
    run_truth: dict[str, Any]
    daq_samples: int


@dataclass
class SimulationResult:
    campaign_dir: Path
    truth_dir: Path | None
    campaign: CampaignSpec
    plan: list[PlanRow]
    n_daq_samples: int
    n_revolutions: int
    seconds: float = 0.0


# --------------------------------------------------------------------------------------- one run


def _first_order_lag(x: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """A servo's first-order lag, started at rest on the first value."""
    if tau_s <= 0 or x.size < 2:
        return x.astype(np.float64, copy=True)
    a = math.exp(-dt_s / tau_s)
    b, den = [1.0 - a], [1.0, -a]
    out, _ = lfilter(b, den, x, zi=lfilter_zi(b, den) * x[0])
    return out


def _crossings_up(signal: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fractional sample positions where ``signal`` crosses zero upwards, where ``valid`` holds."""
    below, above = signal[:-1], signal[1:]
    k = np.flatnonzero((below < 0) & (above >= 0) & valid[:-1] & valid[1:])
    return k + (-below[k]) / (above[k] - below[k])


def _at(values: np.ndarray, positions: np.ndarray) -> np.ndarray:
    return np.interp(positions, np.arange(values.size), values)


def _window_means(values: np.ndarray, start: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """Mean of ``values`` over each [start, stop) sample range, from one cumulative sum."""
    csum = np.concatenate([[0.0], np.cumsum(values, dtype=np.float64)])
    lo = np.clip(start, 0, values.size)
    hi = np.clip(np.maximum(stop, start + 1), 0, values.size)
    return (csum[hi] - csum[lo]) / np.maximum(hi - lo, 1)


def simulate_run(
    row: PlanRow,
    run_index: int,
    spec: CampaignSpec,
    preset: Preset,
    cfg: SimulatorConfig,
    mount: acquisition.SensorMount,
    seed: int,
    origin_s: float,
    day_folder: Path,
    chip_cross_axis: np.ndarray | None = None,
) -> RunOutput:
    """Simulate one run, write its ``.tdms`` and ``.dat`` into ``day_folder``, return its truth."""
    rng = np.random.default_rng([seed, _STREAM_RUN, run_index])
    tire = tire_model.TireParams.from_campaign(spec, **cfg.tire_overrides)
    fs, f_ft = spec.daq_rate_hz, spec.flattrac_rate_hz
    clocks = draw_run_clocks(rng, cfg.clocks)
    clocks = replace(
        clocks,
        daq_start_s=clocks.daq_start_s - clocks.test_start_s + origin_s,
        ft_start_s=clocks.ft_start_s - clocks.test_start_s + origin_s,
        test_start_s=origin_s,
    )
    first_load = row.load_n.values[0] if row.load_n.kind != "ramp" else 0.5 * (row.load_n.lo + row.load_n.hi)
    r_e0 = float(
        tire_model.effective_rolling_radius_m(
            first_load, row.pressure_kpa, tire, speed_mps=row.speed_kph / 3.6
        )
    )
    preroll = clocks.test_start_s - clocks.daq_start_s
    program = build_program(row, preset, r_e0, preroll)
    daq_end = clocks.test_start_s + program.duration_s + program.postroll_s
    ft_end = daq_end + float(rng.uniform(*cfg.rig.ft_stop_after_daq_s))
    n = round((daq_end - clocks.daq_start_s) * fs * (1.0 + clocks.daq_drift))
    # The physics runs on the DAQ's sample grid, extended to cover the Flat-Trac's recording too
    # (it may start seconds earlier and stops later): the load cells measure real forces there.
    per_s = fs * (1.0 + clocks.daq_drift)
    before = math.ceil(max(0.0, clocks.daq_start_s - clocks.ft_start_s) * per_s) + 2
    after = math.ceil(max(0.0, ft_end - daq_end) * per_s) + 2
    tau_ext = clocks.daq_start_s + np.arange(-before, n + after) / per_s
    dt_s = 1.0 / fs
    state_ext = _true_state(program, tau_ext - clocks.test_start_s, dt_s, row, tire, cfg, rng, mount)
    state = {k: (v[before : before + n] if v.shape == tau_ext.shape else v) for k, v in state_ext.items()}
    state["sensor_rev"] = state["sensor_rev"] - state["sensor_rev"][0]
    tau = tau_ext[before : before + n]

    ax, ay, az, edges = _liner_signals(state, tire, cfg, fs, dt_s, rng)
    run_sensor = acquisition.draw_run_sensor(rng, cfg.sensor, chip_cross_axis)
    chain_ax, chain_ay, chain_az, report = acquisition.sensor_chain(
        ax, ay, az, fs, spec.sensor_range_g, mount, run_sensor, rng, cfg.sensor
    )
    encoder, index = acquisition.encoder_channels(
        state["theta_rim"], spec.encoder_counts_per_rev, rng, cfg.encoder
    )
    daq_sync = sync_line(tau, clocks.test_start_s, cfg.clocks, rng)
    start_time = _timestamp(row.day, clocks.daq_start_s)
    recording = DaqRecording(
        run_id=row.run_id,
        campaign_id=spec.campaign_id,
        start_time=start_time,
        sensor_serial="TA500-0417",
        sample_rate_hz=fs,
        ax=chain_ax,
        ay=chain_ay,
        az=chain_az,
        encoder=encoder,
        index=index,
        sync=daq_sync.astype(np.float32),
        properties={"daq": "NI cDAQ-9185 / NI-9234 (simulated)", "simulated": "true"},
    )
    write_daq_tdms(recording, day_folder / f"{row.run_id}.tdms")

    n_ft = math.floor((ft_end - clocks.ft_start_s) * f_ft * (1.0 + clocks.ft_drift))
    tau_ft = clocks.ft_sample_times(n_ft, f_ft)
    ft = _flattrac(state_ext, tau_ext, tau_ft, clocks, row, tire, cfg, rng, f_ft)
    write_flattrac_dat(ft, day_folder / f"{row.run_id}.dat")

    revolutions = _revolution_truth(state, edges, fs, spec, row, report)
    run_truth = {
        "campaign": spec.campaign_id,
        "day": row.day,
        "run": row.run_id,
        "ft_to_daq_offset_s": clocks.ft_to_daq_offset_s,
        "ft_to_daq_scale": clocks.ft_to_daq_scale,
        "daq_start_s": clocks.daq_start_s,
        "ft_start_s": clocks.ft_start_s,
        "test_start_s": clocks.test_start_s,
        "daq_drift_ppm": clocks.daq_drift * 1e6,
        "ft_drift_ppm": clocks.ft_drift * 1e6,
        "encoder_zero_offset_deg": math.degrees(mount.encoder_zero_offset_rad),
        **acquisition.installation_truth(mount, run_sensor, cfg.sensor),
        "daq_samples": n,
        "flattrac_samples": n_ft,
        "dropout_samples": int(report.dropout_samples),
        "clipped_samples": int(report.clipped_samples),
        "revolutions": revolutions.num_rows,
    }
    return RunOutput(row.run_id, revolutions, run_truth, n)


def _true_state(
    program: Program,
    t_s: np.ndarray,
    dt_s: float,
    row: PlanRow,
    tire: tire_model.TireParams,
    cfg: SimulatorConfig,
    rng: np.random.Generator,
    mount: acquisition.SensorMount,
) -> dict[str, np.ndarray]:
    """What the tire really does at each DAQ sample: forces, rotation, the sensor's angle.

    Per-revolution variability (tire_model.draw_revolution_variability) is indexed by the
    sensor's revolution, counted from top to top so that each patch passage is one revolution.
    """
    cmd = program.commanded(t_s)
    load = _first_order_lag(cmd["load_n"], dt_s, cfg.rig.load_lag_s)
    slip = _first_order_lag(cmd["slip_angle_deg"], dt_s, cfg.rig.slip_lag_s)
    torque = _first_order_lag(cmd["torque_nm"], dt_s, cfg.rig.torque_lag_s)
    belt = row.speed_kph / 3.6
    pressure = np.full(t_s.size, row.pressure_kpa)
    fs = 1.0 / dt_s

    fy_ss = tire_model.lateral_force_n(slip, load, tire)
    sigma_y = float(np.mean(tire_model.relaxation_length_m("lateral", load, tire)))
    fy = tire_model.relax(fy_ss, belt, fs, sigma_y)
    fx_ss, slip_ratio = _drive_force(torque, load, row.pressure_kpa, belt, tire)
    sigma_x = float(np.mean(tire_model.relaxation_length_m("longitudinal", load, tire)))
    fx = tire_model.relax(fx_ss, belt, fs, sigma_x)
    r_e = tire_model.effective_rolling_radius_m(load, pressure, tire, speed_mps=belt)
    windup = tire_model.windup_rad(torque, tire) if cfg.liner.windup else np.zeros_like(torque)
    theta0 = float(rng.uniform(0.0, 2.0 * math.pi))
    glued = math.radians(cfg.sensor.sensor_angle_deg)

    def rotation(speed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        omega = speed * (1.0 + slip_ratio) / r_e
        theta = theta0 + np.concatenate([[0.0], np.cumsum(0.5 * (omega[1:] + omega[:-1]) * dt_s)])
        # The patch centre passes the sensor ``sensor_angle_deg`` after the index (180: the index
        # fires with the sensor at the top, the patch mid-revolution), give or take the mount offset.
        psi = theta - glued + mount.encoder_zero_offset_rad - windup
        rev = np.floor((psi + math.pi) / (2.0 * math.pi)).astype(np.int64)
        return omega, theta, rev - rev[0]

    _, _, nominal_rev = rotation(np.full(t_s.size, belt))
    n_revs = int(nominal_rev[-1]) + 2
    var = tire_model.draw_revolution_variability(rng, n_revs, cfg.variability)
    speed = belt * var["belt_speed_scale"][nominal_rev]
    omega, theta_rim, sensor_rev = rotation(speed)
    sensor_rev = np.minimum(sensor_rev, n_revs - 1)
    psi_unwrapped = theta_rim - glued + mount.encoder_zero_offset_rad - windup
    fz = load + var["rfv_amplitude_n"][sensor_rev] * np.cos(theta_rim + var["rfv_phase_rad"][sensor_rev])
    half_length = (
        tire_model.contact_half_length_m(fz, pressure, tire, speed_mps=speed)
        * var["half_length_scale"][sensor_rev]
    )
    return {
        "t_s": t_s,
        "load_cmd": cmd["load_n"],
        "fz": fz,
        "fy": fy,
        "fx": fx,
        "slip": slip,
        "torque": torque,
        "speed": speed,
        "pressure": pressure,
        "omega": omega,
        "theta_rim": theta_rim,
        "windup": windup,
        "psi": np.mod(psi_unwrapped + math.pi, 2.0 * math.pi) - math.pi,
        "sensor_rev": sensor_rev,
        "half_length": half_length,
        # what the belt shows the sensor but the load cells do not see (not in the labels)
        "fy_liner": fy * var["lateral_deflection_scale"][sensor_rev],
        "fx_liner": fx * var["longitudinal_shear_scale"][sensor_rev],
        "entry_jitter": var["entry_jitter_rad"][sensor_rev],
        "exit_jitter": var["exit_jitter_rad"][sensor_rev],
    }


def _drive_force(
    torque: np.ndarray, load: np.ndarray, pressure_kpa: float, speed_mps: float, tire: tire_model.TireParams
) -> tuple[np.ndarray, np.ndarray]:
    """Fx and slip ratio from the wheel moment balance, solved every few samples.

    Torque and load change over tenths of a second; solving the saturating balance on every
    10 kHz sample would cost most of the run's time for nothing, so it is solved on a 16-sample
    grid and interpolated.
    """
    stride = 16
    grid = np.arange(0, torque.size, stride)
    if grid[-1] != torque.size - 1:
        grid = np.append(grid, torque.size - 1)
    fx_g, kappa_g = tire_model.drive_force_n(
        torque[grid], load[grid], pressure_kpa, tire, speed_mps=speed_mps
    )
    at = np.arange(torque.size)
    return np.interp(at, grid, fx_g), np.interp(at, grid, kappa_g)


def _liner_signals(
    state: dict[str, np.ndarray],
    tire: tire_model.TireParams,
    cfg: SimulatorConfig,
    fs: float,
    dt_s: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    jitter = {"entry_jitter_rad": state["entry_jitter"], "exit_jitter_rad": state["exit_jitter"]}
    ax, ay, az = liner.liner_acceleration(
        state["psi"],
        state["omega"],
        state["fz"],
        state["fy_liner"],
        state["fx_liner"],
        state["slip"],
        state["half_length"],
        tire,
        cfg.liner,
        **jitter,
    )
    entry, exit_ = liner.patch_edges_rad(
        state["half_length"], state["fy_liner"], state["fx_liner"], state["fz"], tire, cfg.liner, **jitter
    )
    near = np.abs(state["psi"]) < 0.5 * math.pi
    entry_idx = np.round(_crossings_up(state["psi"] + entry, near)).astype(np.int64)
    exit_idx = np.round(_crossings_up(state["psi"] - exit_, near)).astype(np.int64)
    centripetal_g = state["omega"] ** 2 * tire.liner_radius_m / G
    dax, day_, daz = vibration.structural_vibration(
        state["t_s"], entry_idx, exit_idx, centripetal_g, fs, rng, cfg.vibration
    )
    travelled = np.concatenate([[0.0], np.cumsum(state["speed"][1:] * dt_s)])
    width = np.maximum(0.5 * (entry + exit_), 1e-3)
    in_patch = np.exp(-0.5 * (state["psi"] / width) ** 8)
    tax, tay, taz = vibration.tread_pitch_excitation(travelled, in_patch, centripetal_g, rng, cfg.vibration)
    edges = {"entry": entry, "exit": exit_}
    return ax + dax + tax, ay + day_ + tay, az + daz + taz, edges


def _flattrac(
    state: dict[str, np.ndarray],
    tau: np.ndarray,
    tau_ft: np.ndarray,
    clocks: RunClocks,
    row: PlanRow,
    tire: tire_model.TireParams,
    cfg: SimulatorConfig,
    rng: np.random.Generator,
    f_ft: float,
) -> FlatTracRecording:
    """The Flat-Trac's view: true values at its own sample instants, through its load cells."""

    def at_ft(values: np.ndarray) -> np.ndarray:
        return np.interp(tau_ft, tau, values)

    fz, fy, fx = at_ft(state["fz"]), at_ft(state["fy"]), at_ft(state["fx"])
    slip, torque = at_ft(state["slip"]), at_ft(state["torque"])
    pressure = np.full(tau_ft.size, row.pressure_kpa)
    true = {
        "fx_n": fx,
        "fy_n": fy,
        "fz_n": fz,
        "mx_nm": tire_model.overturning_moment_nm(fy, fz, tire),
        "mz_nm": tire_model.aligning_moment_nm(slip, fy, fz, tire),
        "speed_kph": np.full(tau_ft.size, row.speed_kph),
        "wheel_rpm": at_ft(state["omega"]) * 60.0 / (2.0 * math.pi),
        "slip_angle_deg": slip,
        "inclination_deg": np.zeros(tau_ft.size),
        "pressure_kpa": pressure,
        "torque_nm": torque,
        "loaded_radius_mm": 1000.0
        * tire_model.loaded_radius_m(fz, pressure, tire, speed_mps=row.speed_kph / 3.6),
    }
    measured = acquisition.flattrac_channels(true, f_ft, rng, cfg.load_cell)
    sync = sync_line(tau_ft, clocks.test_start_s, cfg.clocks, rng)
    channels = {
        "ET": np.arange(tau_ft.size) / f_ft,
        "V": measured["speed_kph"],
        "N": measured["wheel_rpm"],
        "SA": measured["slip_angle_deg"],
        "IA": measured["inclination_deg"],
        "P": measured["pressure_kpa"],
        # The lake's signs are SAE but Fz > 0 under load; the rig writes SAE, FZ < 0 under load.
        "FX": measured["fx_n"],
        "FY": measured["fy_n"],
        "FZ": -measured["fz_n"],
        "MX": measured["mx_nm"],
        "MZ": measured["mz_nm"],
        "TQ": measured["torque_nm"],
        "RL": measured["loaded_radius_mm"],
        "SYNC": sync,
    }
    return FlatTracRecording(channels)


def _revolution_truth(
    state: dict[str, np.ndarray],
    edges: dict[str, np.ndarray],
    fs: float,
    spec: CampaignSpec,
    row: PlanRow,
    report: Any,
    window_deg: float = 35.0,
) -> pa.Table:
    """One row per passage of the sensor through the patch centre (ψ = 0)."""
    psi = state["psi"]
    near = np.abs(psi) < 0.5 * math.pi
    centre = _crossings_up(psi, near)
    omega_c = _at(state["omega"], centre)
    half_window = math.radians(window_deg / 2.0)
    span = half_window / np.maximum(omega_c, 1e-6) * fs  # samples from C to a window edge
    start = np.floor(centre - span).astype(np.int64)
    stop = np.ceil(centre + span).astype(np.int64) + 1
    complete = (start >= 0) & (stop <= psi.size)
    rim_deg = np.degrees(np.mod(_at(state["theta_rim"], centre), 2.0 * math.pi))
    entry_deg = np.degrees(_at(edges["entry"], centre))
    exit_deg = np.degrees(_at(edges["exit"], centre))
    dropout = np.zeros(psi.size, dtype=bool)
    for lo, hi in getattr(report, "dropout_ranges", ()):
        dropout[lo:hi] = True
    dropout_in_window = _window_means(dropout.astype(np.float64), start, stop) > 0
    columns = {
        "campaign": pa.array([spec.campaign_id] * centre.size, pa.string()),
        "day": pa.array([row.day] * centre.size, pa.date32()),
        "run": pa.array([row.run_id] * centre.size, pa.string()),
        "revolution": pa.array(_at(state["sensor_rev"].astype(np.float64), centre).round().astype(np.int32)),
        "sample_center": pa.array(centre),
        "t_center_daq_s": pa.array(centre / fs),
        "encoder_center_deg": pa.array(rim_deg),
        "entry_deg": pa.array(entry_deg),
        "exit_deg": pa.array(exit_deg),
        "patch_b_deg": pa.array(np.mod(rim_deg - entry_deg, 360.0)),
        "patch_d_deg": pa.array(np.mod(rim_deg + exit_deg, 360.0)),
        "half_length_m": pa.array(_at(state["half_length"], centre)),
        "fz_n": pa.array(_at(state["fz"], centre)),
        "fy_n": pa.array(_at(state["fy"], centre)),
        "fx_n": pa.array(_at(state["fx"], centre)),
        "fz_window_n": pa.array(_window_means(state["fz"], start, stop)),
        "fy_window_n": pa.array(_window_means(state["fy"], start, stop)),
        "fx_window_n": pa.array(_window_means(state["fx"], start, stop)),
        "load_cmd_n": pa.array(_at(state["load_cmd"], centre)),
        "slip_angle_deg": pa.array(_at(state["slip"], centre)),
        "torque_nm": pa.array(_at(state["torque"], centre)),
        "windup_deg": pa.array(np.degrees(_at(state["windup"], centre))),
        "omega_rad_s": pa.array(omega_c),
        "speed_kph": pa.array(_at(state["speed"], centre) * 3.6),
        "window_complete": pa.array(complete),
        "dropout_in_window": pa.array(dropout_in_window),
    }
    return pa.table(columns)


def _timestamp(day: dt.date, seconds_of_day: float) -> str:
    moment = dt.datetime.combine(day, dt.time()) + dt.timedelta(seconds=seconds_of_day)
    return moment.isoformat(timespec="microseconds")


# --------------------------------------------------------------------------------------- campaign


def _check_output(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise BadInputError(f"{out}: is a file, not a folder; give --out a folder to write the campaign into")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise BadInputError(f"{out}: is not empty; choose an empty folder or pass --force to replace it")


def _staging(target: Path) -> Path:
    staging = target.parent / f".{target.name}.tmp-{uuid.uuid4().hex[:8]}"
    staging.mkdir(parents=True)
    return staging


def _commit(staging: Path, target: Path) -> None:
    """Put a finished folder in place; an old one (``--force``) is removed only once the new one is whole."""
    if target.exists():
        trash = target.parent / f".{target.name}.old-{uuid.uuid4().hex[:8]}"
        target.rename(trash)
        staging.rename(target)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        staging.rename(target)


def _run_origins(plan: Sequence[PlanRow], preset: Preset) -> list[float]:
    """Controller time of each run's start pulse: the day's runs follow each other from 08:30."""
    origins: list[float] = []
    clock: dict[dt.date, float] = {}
    budget = {
        "free_rolling": preset.free_rolling_revs,
        "cornering": preset.cornering_revs,
        "driving": preset.driving_revs,
    }
    nominal_radius_m = 0.3  # only spaces the runs' start times; nothing is computed from it
    for row in plan:
        now = clock.get(row.day, 8.5 * 3600.0)
        origins.append(float(math.floor(now)))
        duration = budget[row.maneuver] / (row.speed_kph / 3.6 / (2 * math.pi * nominal_radius_m)) + 10.0
        clock[row.day] = now + duration + 120.0
    return origins


def simulate(
    preset: str = "paper",
    seed: int = 20201013,
    out: str | Path = "data/campaigns/demo",
    truth: str | Path | None = None,
    force: bool = False,
    config: SimulatorConfig | None = None,
    campaign: CampaignSpec | None = None,
    days: Sequence[int] | None = None,
    runs: Sequence[str] | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    variants: Sequence[str] = (),
    reglue: Sequence[str] = (),
) -> SimulationResult:
    """Write a complete campaign folder (and optionally its ground truth) for a preset.

    ``days`` (1-based) and ``runs`` select part of the matrix, e.g. to rehearse one day. The run
    ids, random streams and bytes of the selected runs are those of the full campaign.
    ``variants`` (``rig.variants``) change the liner signal, the mount or the loads; they are
    recorded in campaign.yaml's ``simulated`` section. ``reglue`` names runs before which the
    sensor is glued anew (a new tilt and encoder-zero offset, as on a new day) for the rest of
    their day: an installation change the featurize step must find at that run.
    """
    started = time.perf_counter()
    if preset not in PRESETS:
        raise BadInputError(f"unknown preset '{preset}'; choose one of {', '.join(PRESETS)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0 or seed >= 2**63:
        raise BadInputError(f"bad seed {seed!r}: the seed is a whole number from 0 to 2^63 - 1")
    cfg, chosen = apply_variants(variants, config or SimulatorConfig(), PRESETS[preset])
    if cfg.variability.rfv_phase_rad is None:  # non-uniformity belongs to the tire: one phase per campaign
        phase = float(np.random.default_rng([seed, _STREAM_TIRE]).uniform(0.0, 2.0 * math.pi))
        cfg = replace(cfg, variability=replace(cfg.variability, rfv_phase_rad=phase))
    spec = campaign or default_campaign(preset)
    spec = replace(
        spec,
        raw=spec.to_document()
        | {
            "simulated": {
                "preset": preset,
                "seed": seed,
                "simulator_version": SIMULATOR_VERSION,
                **({"variants": list(variants)} if variants else {}),
                **({"reglued_before": list(reglue)} if reglue else {}),
            },
        },
    )
    out_dir = Path(out)
    truth_dir = Path(truth) if truth is not None else None
    _check_output(out_dir, force)
    if truth_dir is not None:
        if truth_dir.resolve() == out_dir.resolve() or out_dir.resolve() in truth_dir.resolve().parents:
            raise BadInputError(
                f"{truth_dir}: the ground truth must be kept outside the campaign folder {out_dir}"
            )
        _check_output(truth_dir, force)

    full_plan = build_plan(chosen)
    origins = _run_origins(full_plan, chosen)
    selected = [
        (i, row)
        for i, row in enumerate(full_plan)
        if (days is None or chosen.days.index(row.day) + 1 in days) and (runs is None or row.run_id in runs)
    ]
    if not selected:
        raise BadInputError("the day/run selection matches no run of the preset")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = _staging(out_dir)
    truth_staging = _staging(truth_dir) if truth_dir is not None else None
    try:
        plan = [row for _, row in selected]
        write_campaign_yaml(spec, staging / "campaign.yaml")
        write_test_plan(plan, staging / "test_plan.csv")
        mounts = {
            day: acquisition.draw_mount(np.random.default_rng([seed, _STREAM_DAY, k]), cfg.sensor)
            for k, day in enumerate(chosen.days, start=1)
        }
        # Cross-axis sensitivity belongs to the chip: one sensor for the whole campaign.
        chip = acquisition.draw_run_sensor(np.random.default_rng([seed, _STREAM_CHIP]), cfg.sensor).cross_axis
        for row in plan:
            (staging / row.day_folder).mkdir(exist_ok=True)
        run_mounts = _run_mounts(full_plan, mounts, reglue, seed, cfg)
        jobs = [
            (row, i, spec, chosen, cfg, run_mounts[i], seed, origins[i], staging / row.day_folder, chip)
            for i, row in selected
        ]
        outputs = _run_all(jobs, workers, progress)
        if truth_staging is not None:
            _write_truth(truth_staging, outputs)
        _commit(staging, out_dir)
        if truth_staging is not None and truth_dir is not None:
            _commit(truth_staging, truth_dir)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        if truth_staging is not None:
            shutil.rmtree(truth_staging, ignore_errors=True)
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise BadInputError(
                f"{out_dir}: no space left on the device to write the campaign; nothing was written"
            ) from exc
        if exc.errno in (errno.EACCES, errno.EROFS, errno.EPERM):
            raise BadInputError(
                f"{out_dir}: cannot write there ({exc.strerror}); nothing was written"
            ) from exc
        raise
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if truth_staging is not None:
            shutil.rmtree(truth_staging, ignore_errors=True)
        raise
    return SimulationResult(
        campaign_dir=out_dir,
        truth_dir=truth_dir,
        campaign=spec,
        plan=plan,
        n_daq_samples=sum(o.daq_samples for o in outputs),
        n_revolutions=sum(o.revolutions.num_rows for o in outputs),
        seconds=time.perf_counter() - started,
    )


def _run_mounts(
    plan: Sequence[PlanRow],
    day_mounts: dict[dt.date, acquisition.SensorMount],
    reglue: Sequence[str],
    seed: int,
    cfg: SimulatorConfig,
) -> list[acquisition.SensorMount]:
    """Each run's mount: its day's, or a new gluing from a ``reglue`` run to the end of its day."""
    known = {row.run_id for row in plan}
    unknown = [r for r in reglue if r not in known]
    if unknown:
        raise BadInputError(f"--reglue names runs the preset does not have: {', '.join(unknown)}")
    out: list[acquisition.SensorMount] = []
    current: dict[dt.date, acquisition.SensorMount] = dict(day_mounts)
    for k, row in enumerate(plan):
        if row.run_id in reglue:
            rng = np.random.default_rng([seed, _STREAM_REGLUE, k])
            current[row.day] = acquisition.draw_mount(rng, cfg.sensor)
        out.append(current[row.day])
    return out


def _simulate_job(job: tuple[Any, ...]) -> RunOutput:
    return simulate_run(*job)


def _run_all(
    jobs: list[tuple[Any, ...]], workers: int | None, progress: Callable[[str], None] | None
) -> list[RunOutput]:
    workers = workers if workers is not None else min(len(jobs), os.cpu_count() or 1)
    outputs: list[RunOutput] = []
    if workers <= 1 or len(jobs) == 1:
        for job in jobs:
            outputs.append(_simulate_job(job))
            if progress:
                progress(outputs[-1].run_id)
        return outputs
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for output in pool.map(_simulate_job, jobs):
            outputs.append(output)
            if progress:
                progress(output.run_id)
    return outputs


def _write_truth(folder: Path, outputs: list[RunOutput]) -> None:
    revolutions = pa.concat_tables([o.revolutions for o in outputs])
    pq.write_table(revolutions, folder / "revolutions.parquet")
    runs = pa.Table.from_pylist([o.run_truth for o in outputs])
    pq.write_table(runs, folder / "runs.parquet")
    (folder / "README.md").write_text(
        "# Simulator ground truth\n\n"
        "Not part of a campaign: what the simulator knows and a rig cannot tell. `runs.parquet` has\n"
        "each run's clocks (t_daq = ft_to_daq_offset_s + ft_to_daq_scale * t_ft) and sensor mount;\n"
        "`revolutions.parquet` has one row per passage of the sensor through the patch centre C:\n"
        "its DAQ sample, its encoder angle (degrees after the index), the true entry B and exit D\n"
        "(patch_b_deg, patch_d_deg; entry_deg/exit_deg are their angles from C) and the true forces\n"
        "(lake signs: SAE axes, Fz > 0 under load), at C and averaged over the 35° window.\n",
        encoding="utf-8",
    )


__all__ = ["FORMAT_ID", "SimulationResult", "SimulatorConfig", "default_campaign", "simulate", "simulate_run"]
