"""The test matrix of a campaign and each run's commanded program.

``paper`` reproduces the paper's Table 1 over three test days; ``smoke`` is the same matrix cut to
a few seconds per condition, for tests. A preset is sized in *revolutions*, not seconds, because
the paper reports its data sizes in usable revolutions (about 6800 for the vertical force, 2700
for the lateral, 350 for the longitudinal): a hold is as many seconds as the revolutions it must
yield at that speed.

How the matrix is laid over the days (the paper says only that free rolling was repeated on three
days): free rolling runs on every day; cornering and driving run on days 2 and 3, every condition
once per day. Every maneuver thus has at least two days, which the leave-one-day-out protocol needs
(the sensor is re-glued between days), and enough runs for grouped cross-validation.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field

import numpy as np

from tirelake.rig.test_plan import PlanRow, Setpoints

# The paper's Table 1.
FREE_ROLLING_SPEEDS_KPH = (30.0, 60.0, 90.0)
CORNERING_SPEEDS_KPH = (30.0, 60.0)
DRIVING_SPEEDS_KPH = (30.0, 60.0)
STEP_LOADS_N = (2080.0, 4160.0, 6240.0)
TRIANGULAR_LOAD_N = (2080.0, 6240.0)
SLIP_MAGNITUDES_DEG = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0)
TRIANGULAR_SLIP_DEG = (-6.0, 6.0)
DRIVE_TORQUES_NM = (207.0, 218.0, 343.0, 400.0, 442.0, 526.0, 565.0, 650.0)
DRIVING_LOAD_N = 2080.0
PRESSURE_KPA = 220.0


@dataclass(frozen=True)
class Preset:
    """How long a campaign's runs are, in revolutions per run of each maneuver."""

    name: str
    days: tuple[dt.date, ...]
    free_rolling_revs: float  # per run, pre-roll and transitions included
    cornering_revs: float
    driving_revs: float
    postroll_s: float
    settle_s: float  # hold of the first setpoint after the test-start pulse
    min_program_s: float  # the clock fit needs a few one-second sync pulses after the start pulse
    cornering_days: tuple[int, ...] = (2, 3)
    driving_days: tuple[int, ...] = (2, 3)
    load_scale: float = 1.0  # every load (and drive torque) of Table 1 times this (``rig.variants``)
    pressure_kpa: float = PRESSURE_KPA


_DAYS = (dt.date(2019, 6, 10), dt.date(2019, 6, 11), dt.date(2019, 6, 12))

PRESETS: dict[str, Preset] = {
    # Sized so that the usable revolutions land near the paper's 6833 / 2713 / 352:
    # 18 free-rolling runs × 209 + 24 cornering runs × 113 + 4 driving runs × 88.
    "paper": Preset("paper", _DAYS, 211.0, 115.0, 90.0, 0.5, 1.0, 4.0),
    "smoke": Preset("smoke", _DAYS, 24.0, 40.0, 40.0, 0.2, 0.3, 3.2),
}


@dataclass(frozen=True)
class Program:
    """A run's commanded setpoints as piecewise-linear knots in seconds after the test-start pulse.

    ``preroll_s`` is how long the recording runs before the test-start pulse; the rig holds the
    first setpoint during it. The recording ends ``postroll_s`` after the last knot.
    """

    row: PlanRow
    knots_s: np.ndarray
    load_n: np.ndarray
    slip_angle_deg: np.ndarray
    torque_nm: np.ndarray
    preroll_s: float
    postroll_s: float
    holds: tuple[tuple[float, float], ...] = field(default=())  # (start, end) of each step hold

    @property
    def duration_s(self) -> float:
        return float(self.knots_s[-1])

    def commanded(self, t_s: np.ndarray) -> dict[str, np.ndarray]:
        """Setpoints at times ``t_s`` after the test start (held before the first and after the last knot)."""
        return {
            "load_n": np.interp(t_s, self.knots_s, self.load_n),
            "slip_angle_deg": np.interp(t_s, self.knots_s, self.slip_angle_deg),
            "torque_nm": np.interp(t_s, self.knots_s, self.torque_nm),
        }


def revolution_rate_hz(speed_kph: float, rolling_radius_m: float) -> float:
    return speed_kph / 3.6 / (2.0 * math.pi * rolling_radius_m)


def build_plan(preset: Preset) -> list[PlanRow]:
    """The campaign's test plan: every run of the matrix, in the order the lab runs them."""
    rows: list[PlanRow] = []

    def add(
        day_no: int,
        run_id: str,
        maneuver: str,
        profile: str,
        speed: float,
        load: str,
        slip: str,
        torque: str,
        repeat: int,
        notes: str,
    ) -> None:
        rows.append(
            PlanRow(
                run_id=run_id,
                day=preset.days[day_no - 1],
                maneuver=maneuver,
                profile=profile,
                speed_kph=speed,
                pressure_kpa=preset.pressure_kpa,
                load_n=Setpoints.parse(load),
                slip_angle_deg=Setpoints.parse(slip),
                torque_nm=Setpoints.parse(torque),
                repeat=repeat,
                notes=notes,
            )
        )

    scale = preset.load_scale
    step_loads = "|".join(f"{v * scale:g}" for v in STEP_LOADS_N)
    tri_load = f"{TRIANGULAR_LOAD_N[0] * scale:g}:{TRIANGULAR_LOAD_N[1] * scale:g}"
    slips = [-m for m in reversed(SLIP_MAGNITUDES_DEG)] + list(SLIP_MAGNITUDES_DEG)
    step_slips = "|".join(f"{v:g}" for v in slips)
    tri_slip = f"{TRIANGULAR_SLIP_DEG[0]:g}:{TRIANGULAR_SLIP_DEG[1]:g}"
    torques = "|".join(f"{v * scale:g}" for v in DRIVE_TORQUES_NM)  # the same Fx/Fz
    for day_no in range(1, len(preset.days) + 1):
        d = f"d{day_no}"
        for speed in FREE_ROLLING_SPEEDS_KPH:
            v = f"v{speed:03.0f}"
            add(
                day_no,
                f"{d}_fr_{v}_step",
                "free_rolling",
                "step",
                speed,
                step_loads,
                "0",
                "0",
                day_no,
                "load steps",
            )
            add(
                day_no,
                f"{d}_fr_{v}_tri",
                "free_rolling",
                "triangular",
                speed,
                tri_load,
                "0",
                "0",
                day_no,
                "triangular load wave",
            )
        if day_no in preset.cornering_days:
            repeat = preset.cornering_days.index(day_no) + 1
            for speed in CORNERING_SPEEDS_KPH:
                v = f"v{speed:03.0f}"
                for load in (v * scale for v in STEP_LOADS_N):
                    z = f"fz{load:04.0f}"
                    add(
                        day_no,
                        f"{d}_co_{v}_{z}_step",
                        "cornering",
                        "step",
                        speed,
                        f"{load:g}",
                        step_slips,
                        "0",
                        repeat,
                        "slip-angle steps",
                    )
                    add(
                        day_no,
                        f"{d}_co_{v}_{z}_tri",
                        "cornering",
                        "triangular",
                        speed,
                        f"{load:g}",
                        tri_slip,
                        "0",
                        repeat,
                        "triangular slip-angle wave",
                    )
        if day_no in preset.driving_days:
            repeat = preset.driving_days.index(day_no) + 1
            for speed in DRIVING_SPEEDS_KPH:
                add(
                    day_no,
                    f"{d}_dr_v{speed:03.0f}_step",
                    "driving",
                    "step",
                    speed,
                    f"{DRIVING_LOAD_N * scale:g}",
                    "0",
                    torques,
                    repeat,
                    "drive-torque steps",
                )
    return rows


def build_program(row: PlanRow, preset: Preset, rolling_radius_m: float, preroll_s: float) -> Program:
    """Turn a plan row into commanded setpoint histories sized to the preset's revolution budget.

    Steps are held in turn with rate-limited transitions (the Flat-Trac slews load at about
    10 kN/s, slip angle at about 10 °/s, torque at about 2000 N·m/s); a triangular wave starts at
    the middle of its range, goes to the top, the bottom and back to the middle. ``preroll_s``
    is how long the DAQ records before the test-start pulse (set by the clocks).
    """
    budget = {
        "free_rolling": preset.free_rolling_revs,
        "cornering": preset.cornering_revs,
        "driving": preset.driving_revs,
    }[row.maneuver]
    f_rev = revolution_rate_hz(row.speed_kph, rolling_radius_m)
    preroll = preroll_s
    overhead = preroll + preset.postroll_s + preset.settle_s
    program_s = max(budget / f_rev - overhead, preset.min_program_s)
    quantities = {"load_n": row.load_n, "slip_angle_deg": row.slip_angle_deg, "torque_nm": row.torque_nm}
    slew = {"load_n": 10000.0, "slip_angle_deg": 10.0, "torque_nm": 2000.0}
    driver = next(
        (q for q in ("slip_angle_deg", "torque_nm", "load_n") if quantities[q].kind != "constant"), None
    )
    if driver is None:  # a single condition held for the whole run
        knots = np.array([0.0, preset.settle_s + program_s])
        values = {q: np.full(2, s.values[0]) for q, s in quantities.items()}
        return Program(
            row,
            knots,
            values["load_n"],
            values["slip_angle_deg"],
            values["torque_nm"],
            preroll,
            preset.postroll_s,
            ((0.0, float(knots[-1])),),
        )
    sp = quantities[driver]
    if sp.kind == "ramp":
        lo, hi = sp.values
        mid = 0.5 * (lo + hi)
        seq = np.array([mid, hi, lo, mid])
        travel = np.abs(np.diff(seq))
        t = np.concatenate(
            [[0.0, preset.settle_s], preset.settle_s + np.cumsum(travel / travel.sum() * program_s)]
        )
        path = np.concatenate([[mid], seq])
        holds: tuple[tuple[float, float], ...] = ()
    else:
        steps = np.asarray(sp.values)
        transitions = np.abs(np.diff(steps)) / slew[driver]
        hold = max((program_s - transitions.sum()) / steps.size, 0.2)
        t_list, v_list, hold_list = [0.0], [steps[0]], []
        now = 0.0
        for k, value in enumerate(steps):
            start = now
            now += hold + (preset.settle_s if k == 0 else 0.0)
            t_list.append(now)
            v_list.append(value)
            hold_list.append((start, now))
            if k + 1 < steps.size:
                now += transitions[k]
                t_list.append(now)
                v_list.append(steps[k + 1])
        t = np.asarray(t_list)
        path = np.asarray(v_list)
        holds = tuple(hold_list)
    values = {}
    for q, s in quantities.items():
        values[q] = path if q == driver else np.full(t.size, s.values[0])
    return Program(
        row,
        t,
        values["load_n"],
        values["slip_angle_deg"],
        values["torque_nm"],
        preroll,
        preset.postroll_s,
        holds,
    )
