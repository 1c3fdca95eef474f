"""The acquisition chains: accelerometer → slip ring → NI DAQ, spindle encoder, Flat-Trac F&M system.

The liner model gives the specific force the liner point *really* feels. What the lab hands over
is that signal after a glued sensor (tilted, with cross-axis sensitivity and a gain error), its
electronics (noise), a slip ring (contact noise, dropouts), the sensor's range (clipping) and an
ADC (quantisation); an encoder whose counts carry a little timing jitter; and Flat-Trac force
channels that are filtered and noisy. The pipeline must survive all of these, and the labels'
noise floor is set here (physics.md §5, §8.4).

Three time scales of randomness, mirrored by three kinds of object:

* per **test day** (the sensor is re-glued): ``SensorMount`` (tilt, encoder-zero offset), ``draw_mount``;
* per **run**: ``RunSensorState`` (gains, cross-axis matrix), ``draw_run_sensor``;
* per **sample**: noise, dropouts, jitter, drawn inside ``sensor_chain`` / ``encoder_channels`` /
  ``flattrac_channels``.

Every effect has an ``*_enabled`` flag; off means exactly no change. Random numbers come from a
passed ``numpy.random.Generator``; each function always consumes it the same way (child
generators spawned in a fixed number, fixed-size draws) whatever the flags, so switching one effect
off leaves the realisation of all the others unchanged. Defaults carry their provenance label
(physics.md §0: [S] sourced, [D] derived, [K] textbook, [E] estimate) in the field metadata.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import signal

from tirelake.rig.vibration import parameter_sources

_TWO_PI = 2.0 * math.pi


def _param(default: Any, source: str) -> Any:
    """A dataclass field whose default carries its provenance (read by the docs and the ground truth)."""
    if isinstance(default, dict):
        frozen = dict(default)
        return field(default_factory=lambda: dict(frozen), metadata={"source": source})
    return field(default=default, metadata={"source": source})


# ================================================================================================
# Accelerometer chain
# ================================================================================================


@dataclass(frozen=True)
class SensorChainParams:
    """Knobs of the accelerometer chain, in the order the chain applies them."""

    # --- mount, per test day (re-gluing the sensor changes both) --------------------------------
    tilt_enabled: bool = _param(True, "switch")
    tilt_deg_range: tuple[float, float] = _param(
        (1.0, 3.0), "[E] physics.md §5 mounting misalignment 1–3°; tilt of z off the liner normal"
    )
    yaw_deg_range: tuple[float, float] = _param(
        (1.0, 3.0), "[E] physics.md §5 mounting misalignment 1–3° (yaw)"
    )
    mount_reversed: bool = _param(
        False, "[E] the sensor glued the other way round: x against the rolling direction, y to the left"
    )
    sensor_angle_deg: float = _param(
        180.0,
        "[E] where the sensor is glued: its angle after the encoder's index mark, i.e. where the patch "
        "centre passes it (180: mid-revolution; a few degrees below 360: just before the index)",
    )
    encoder_offset_enabled: bool = _param(True, "switch")
    encoder_offset_max_deg: float = _param(
        4.0, "[E] physics.md §5: angular offset vs encoder zero, a few degrees"
    )
    # --- sensor part and conditioning, per run ------------------------------------------------
    gain_enabled: bool = _param(True, "switch")
    gain_error_max_frac: float = _param(
        0.02, "[E] physics.md §5 per-run gain error ±1–3% (temperature, conditioning); uniform in ±max"
    )
    cross_axis_enabled: bool = _param(True, "switch")
    cross_axis_frac_range: tuple[float, float] = _param(
        (0.01, 0.03), "[S] ±1% (ADXL313) … ±3% (ADXL350), physics.md §5; magnitude uniform, random sign"
    )
    # --- per sample ---------------------------------------------------------------------------
    mems_noise_enabled: bool = _param(True, "switch")
    mems_noise_density_g_rthz: float = _param(
        0.005, "[E] high-g MEMS 2–9 mg/√Hz (physics.md §5): ≈0.1 g rms over 400 Hz"
    )
    mems_bandwidth_hz: tuple[float, float, float] = _param(
        (1300.0, 1300.0, 1000.0),
        "[S] ADXL377 bandwidth x, y 1300 Hz / z 1000 Hz (physics.md §5); single pole",
    )
    slip_ring_noise_enabled: bool = _param(True, "switch")
    slip_ring_noise_rms_g: float = _param(
        0.3, "[E] physics.md §5: contact noise 0.1–1 g equivalent, broadband (white to Nyquist)"
    )
    dropout_enabled: bool = _param(True, "switch")
    dropout_rate_per_s: float = _param(0.05, "[E] rare: about one per 20 s of recording (Poisson)")
    dropout_length_samples: tuple[int, int] = _param((1, 20), "[E] 0.1–2 ms contact loss at 10 kHz")
    dropout_spike_fraction: float = _param(0.5, "[E] share of dropouts that are spikes rather than zeros")
    dropout_spike_level_frac: tuple[float, float] = _param(
        (0.5, 1.5), "[E] spike level as a fraction of range_g (above 1 → rail after clipping)"
    )
    clipping_enabled: bool = _param(True, "switch; the range itself is the campaign's sensor.range_g")
    quantisation_enabled: bool = _param(True, "switch")
    adc_bits: int = _param(
        14, "[E] physics.md §5 10–16 bit over ±range_g: a 16-bit DAQ of which the sensor swing uses ~1/4"
    )


@dataclass(frozen=True, eq=False)
class SensorMount:
    """How the sensor sits on the liner for one test day.

    ``tilt_matrix`` maps the liner's true (circumferential, lateral, radial) specific force to the
    sensor's axes; it is a proper rotation (tilt of z by ``tilt_deg`` about an in-plane axis at
    ``tilt_azimuth_deg``, then ``yaw_deg`` about z). ``encoder_zero_offset_rad``: the sensor sits
    that far ahead of the encoder's zero mark in the rolling direction, see ``rim_angle_from_sensor``.
    """

    tilt_matrix: np.ndarray
    encoder_zero_offset_rad: float
    tilt_deg: float = 0.0
    tilt_azimuth_deg: float = 0.0
    yaw_deg: float = 0.0

    @classmethod
    def ideal(cls) -> SensorMount:
        """A perfectly glued sensor: no tilt, on the encoder's zero."""
        return cls(tilt_matrix=np.eye(3), encoder_zero_offset_rad=0.0)

    def as_truth(self) -> dict[str, Any]:
        """Plain values for the ground-truth file."""
        return {
            "tilt_matrix": self.tilt_matrix.tolist(),
            "encoder_zero_offset_rad": self.encoder_zero_offset_rad,
            "tilt_deg": self.tilt_deg,
            "tilt_azimuth_deg": self.tilt_azimuth_deg,
            "yaw_deg": self.yaw_deg,
        }


@dataclass(frozen=True, eq=False)
class RunSensorState:
    """The sensor's transfer for one run: ``reading = diag(gains) · cross_axis · (mount tilt) · true``.

    ``cross_axis`` has ones on the diagonal; ``cross_axis[i, j]`` is how much of axis j leaks into
    axis i (``[1, 2]``: radial into lateral, the leak that matters for Fy).
    """

    gains: np.ndarray
    cross_axis: np.ndarray

    @classmethod
    def ideal(cls) -> RunSensorState:
        return cls(gains=np.ones(3), cross_axis=np.eye(3))

    def as_truth(self) -> dict[str, Any]:
        return {"gains": self.gains.tolist(), "cross_axis": self.cross_axis.tolist()}


@dataclass(frozen=True, eq=False)
class ChainReport:
    """What the chain did to one run that the ground truth must record.

    ``dropout_ranges`` is (k, 2) int64 of ``[start, stop)`` sample ranges (all three axes at once:
    a slip-ring ground/supply contact), ``dropout_kinds`` ``"zeros"`` or ``"spike"`` per range,
    ``clipped_per_axis`` the number of samples set to the rail per axis (ax, ay, az) and
    ``clipped_samples`` the number of samples where at least one axis sits on the rail (the
    "saturated sample" the ingest flags).
    """

    dropout_ranges: np.ndarray
    dropout_kinds: tuple[str, ...]
    clipped_per_axis: tuple[int, int, int]
    clipped_samples: int

    @property
    def n_dropouts(self) -> int:
        return int(self.dropout_ranges.shape[0])

    @property
    def dropout_samples(self) -> int:
        """Samples inside a dropout (the ranges are disjoint)."""
        return int(np.sum(self.dropout_ranges[:, 1] - self.dropout_ranges[:, 0]))

    def dropout_mask(self, n_samples: int) -> np.ndarray:
        """Boolean per sample: inside a dropout."""
        edges = np.zeros(n_samples + 1, dtype=np.int64)
        np.add.at(edges, self.dropout_ranges[:, 0], 1)
        np.add.at(edges, self.dropout_ranges[:, 1], -1)
        return np.cumsum(edges[:-1]) > 0

    def as_truth(self) -> dict[str, Any]:
        return {
            "dropout_ranges": self.dropout_ranges.tolist(),
            "dropout_kinds": list(self.dropout_kinds),
            "clipped_per_axis": list(self.clipped_per_axis),
            "clipped_samples": self.clipped_samples,
        }


def _rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues' rotation matrix about a unit ``axis``."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1.0 - math.cos(angle_rad)) * (k @ k)


def mount_matrix(tilt_deg: float, tilt_azimuth_deg: float, yaw_deg: float) -> np.ndarray:
    """Rotation of a glued sensor: z tilted off the liner normal, then yawed about it.

    A wedge of glue tilts the sensor's z axis by ``tilt_deg`` about an in-plane axis at
    ``tilt_azimuth_deg`` from x; placing it by hand yaws it about z. The tilt leaks the large
    radial level into x and y (sin 1–3° = 1.7–5 %), the yaw mixes the circumferential S into y.
    """
    beta = math.radians(tilt_azimuth_deg)
    tilt = _rotation(np.array([math.cos(beta), math.sin(beta), 0.0]), math.radians(tilt_deg))
    yaw = _rotation(np.array([0.0, 0.0, 1.0]), math.radians(yaw_deg))
    return yaw @ tilt


def draw_mount(rng: np.random.Generator, p: SensorChainParams) -> SensorMount:
    """One test day's gluing: tilt magnitude and yaw uniform in their ranges, random directions and signs."""
    u = rng.random(5)  # always five draws, whatever the flags
    tilt_deg = tilt_azimuth_deg = yaw_deg = 0.0
    matrix = np.eye(3)
    if p.tilt_enabled:
        lo, hi = p.tilt_deg_range
        tilt_deg = lo + (hi - lo) * u[0]
        tilt_azimuth_deg = 360.0 * u[1]
        lo, hi = p.yaw_deg_range
        yaw_deg = (lo + (hi - lo) * u[2]) * (1.0 if u[3] < 0.5 else -1.0)
        matrix = mount_matrix(tilt_deg, tilt_azimuth_deg, yaw_deg)
    offset = math.radians(p.encoder_offset_max_deg) * (2.0 * u[4] - 1.0) if p.encoder_offset_enabled else 0.0
    return SensorMount(matrix, float(offset), float(tilt_deg), float(tilt_azimuth_deg), float(yaw_deg))


def rim_angle_from_sensor(sensor_rotation_rad: np.ndarray, mount: SensorMount) -> np.ndarray:
    """The encoder's rim angle given the sensor's cumulative rotation (both in the rolling direction).

    The sensor sits ``encoder_zero_offset_rad`` ahead of the encoder's zero mark, so the index
    fires when the sensor is that far past the reference: the pipeline's C point, not the index,
    tells where the sensor really is (Xu et al. remove the offset that way).
    """
    return np.asarray(sensor_rotation_rad, dtype=np.float64) - mount.encoder_zero_offset_rad


def draw_run_sensor(
    rng: np.random.Generator, p: SensorChainParams, chip_cross_axis: np.ndarray | None = None
) -> RunSensorState:
    """One run's gains (uniform in ±``gain_error_max_frac``) and cross-axis matrix.

    Cross-axis sensitivity belongs to the sensor chip, so a caller that keeps one chip for a whole
    campaign passes ``chip_cross_axis`` (e.g. from a first call) to keep it; without it, it is
    drawn here: off-diagonal magnitudes uniform in ``cross_axis_frac_range``, random signs.
    """
    u = rng.random(15)  # always fifteen draws, whatever the flags
    gains = 1.0 + p.gain_error_max_frac * (2.0 * u[:3] - 1.0) if p.gain_enabled else np.ones(3)
    cross = np.eye(3)
    if p.cross_axis_enabled:
        if chip_cross_axis is not None:
            cross = np.array(chip_cross_axis, dtype=np.float64)
            if cross.shape != (3, 3):
                raise ValueError(f"chip_cross_axis must be 3×3, got shape {cross.shape}")
        else:
            lo, hi = p.cross_axis_frac_range
            magnitude = lo + (hi - lo) * u[3:9]
            sign = np.where(u[9:15] < 0.5, 1.0, -1.0)
            cross[~np.eye(3, dtype=bool)] = magnitude * sign
    return RunSensorState(np.asarray(gains, dtype=np.float64), cross)


def _sensor_transfer(mount: SensorMount, run_state: RunSensorState, p: SensorChainParams) -> np.ndarray:
    """The 3×3 matrix of the enabled static effects: gain · cross-axis · tilt (· the reversal)."""
    matrix = np.diag([-1.0, -1.0, 1.0]) if p.mount_reversed else np.eye(3)  # 180° about the radial axis
    if p.tilt_enabled:
        matrix = np.asarray(mount.tilt_matrix, dtype=np.float64) @ matrix
    if p.cross_axis_enabled:
        matrix = np.asarray(run_state.cross_axis, dtype=np.float64) @ matrix
    if p.gain_enabled:
        matrix = np.diag(np.asarray(run_state.gains, dtype=np.float64)) @ matrix
    return matrix


def installation_truth(mount: SensorMount, run_state: RunSensorState, p: SensorChainParams) -> dict[str, Any]:
    """What the self-calibration should find: the run's static transfer ``reading = matrix · true``.

    ``matrix`` is row-major (x, y, z = circumferential, lateral, radial); the apparent tilt and
    the leaks are defined from it as ``features.calibration`` defines its estimates (tilt: the
    radial column's angle off z, mount tilt and chip cross-axis together; leak of j into i:
    ``matrix[i, j] / matrix[j, j]``).
    """
    m = _sensor_transfer(mount, run_state, p)
    c = m[:, 2]
    return {
        "sensor_matrix": [float(v) for v in m.reshape(-1)],
        "mount_tilt_deg": mount.tilt_deg,
        "mount_yaw_deg": mount.yaw_deg,
        "apparent_tilt_deg": math.degrees(math.atan2(math.hypot(c[0], c[1]), abs(c[2]))),
        "leak_radial_to_lateral": float(m[1, 2] / m[2, 2]),
        "leak_radial_to_circumferential": float(m[0, 2] / m[2, 2]),
        "leak_circumferential_to_lateral": float(m[1, 0] / m[0, 0]),
        "gain_radial": float(np.linalg.norm(c)),
    }


def add_mems_noise(
    x: np.ndarray, sample_rate_hz: float, rng: np.random.Generator, p: SensorChainParams
) -> None:
    """Add the sensor's own electronic noise, in place: flat density up to its bandwidth, then one pole.

    White noise of one-sided PSD ``density²`` over the whole DAQ band, passed through the
    single-pole low-pass that sets a high-g MEMS part's bandwidth: the passband density is the
    datasheet's, and the noise above the bandwidth is rolled off as on the real part.
    """
    n = x.shape[1]
    white_rms = p.mems_noise_density_g_rthz * math.sqrt(0.5 * sample_rate_hz)
    for axis in range(3):
        noise = rng.standard_normal(n, dtype=np.float32)
        noise *= np.float32(white_rms)
        bandwidth = p.mems_bandwidth_hz[axis]
        if bandwidth < 0.5 * sample_rate_hz:
            b, a = signal.butter(1, bandwidth, fs=sample_rate_hz)
            noise = signal.lfilter(b.astype(np.float32), a.astype(np.float32), noise)
        x[axis] += noise


def add_slip_ring_noise(x: np.ndarray, rng: np.random.Generator, p: SensorChainParams) -> None:
    """Add the slip ring's contact noise, in place: independent per channel, white to Nyquist.

    Brush contact noise is broadband (the DAQ's own anti-alias filter makes it white up to
    Nyquist), so unlike the MEMS noise it is not rolled off by the sensor's bandwidth.
    """
    for axis in range(3):
        noise = rng.standard_normal(x.shape[1], dtype=np.float32)
        noise *= np.float32(p.slip_ring_noise_rms_g)
        x[axis] += noise


def draw_dropouts(
    n_samples: int, sample_rate_hz: float, rng: np.random.Generator, p: SensorChainParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the slip ring loses contact: Poisson in time, short, overlapping ones merged.

    Returns ``ranges`` (k, 2) ``[start, stop)``, ``is_spike`` (k,) and ``levels`` (k, 3) in units
    of range_g (signed; used by spikes only).
    """
    expected = p.dropout_rate_per_s * n_samples / sample_rate_hz
    count = int(rng.poisson(expected)) if n_samples > 0 else 0
    starts = np.sort(rng.integers(0, max(n_samples, 1), count))
    lo, hi = p.dropout_length_samples
    stops = np.minimum(starts + rng.integers(lo, hi + 1, count), n_samples)
    is_spike = rng.random(count) < p.dropout_spike_fraction
    level_lo, level_hi = p.dropout_spike_level_frac
    levels = rng.uniform(level_lo, level_hi, (count, 3)) * np.where(rng.random((count, 3)) < 0.5, 1.0, -1.0)
    if count:
        # Merge ranges that touch or overlap: a new range starts only past every earlier stop.
        reach = np.maximum.accumulate(stops)
        first = np.concatenate(([True], starts[1:] > reach[:-1]))
        stops = np.maximum.reduceat(stops, np.flatnonzero(first))
        starts, is_spike, levels = starts[first], is_spike[first], levels[first]
    return np.stack([starts, stops], axis=1).astype(np.int64).reshape(-1, 2), is_spike, levels


def apply_dropouts(
    x: np.ndarray, ranges: np.ndarray, is_spike: np.ndarray, levels: np.ndarray, range_g: float
) -> None:
    """Write the dropouts in place: zeros (open contact) or a constant spike per axis (contact bounce)."""
    for (start, stop), spike, level in zip(ranges, is_spike, levels, strict=True):  # a handful per run
        x[:, start:stop] = (level * range_g)[:, None] if spike else 0.0


def clip_to_range(x: np.ndarray, range_g: float) -> tuple[tuple[int, int, int], int]:
    """Saturate in place at ±range_g: a saturated sample reads exactly the rail value.

    Returns the clipped count per axis and the number of samples with any axis clipped.
    """
    beyond = x > range_g
    beyond |= x < -range_g
    per_axis = np.count_nonzero(beyond, axis=1)
    any_axis = int(np.count_nonzero(beyond.any(axis=0)))
    np.clip(x, -range_g, range_g, out=x)
    return (int(per_axis[0]), int(per_axis[1]), int(per_axis[2])), any_axis


def quantisation_step(range_g: float, bits: int) -> float:
    """The ADC's step over ±range_g: 2·range / 2^bits."""
    return 2.0 * range_g / 2.0**bits


def quantise(x: np.ndarray, range_g: float, bits: int) -> None:
    """Round in place to the ADC's levels k·step (mid-tread: 0 g is a level, and so are the rails).

    With step = 2·range/2^bits, ±range = ±2^(bits−1)·step exactly, so a clipped sample still reads
    the rail value after quantisation.
    """
    step = quantisation_step(range_g, bits)
    np.divide(x, step, out=x)
    np.rint(x, out=x)
    x *= step


def sensor_chain(
    ax_g: np.ndarray,
    ay_g: np.ndarray,
    az_g: np.ndarray,
    sample_rate_hz: float,
    range_g: float,
    mount: SensorMount,
    run_state: RunSensorState,
    rng: np.random.Generator,
    p: SensorChainParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, ChainReport]:
    """The liner's true specific force (g) as the DAQ records it: float32 ax, ay, az and a report.

    Order, as in the hardware: mount tilt → cross-axis → gain → MEMS noise → slip-ring noise and
    dropouts → clipping at ±``range_g`` (the campaign's ``sensor.range_g``) → quantisation.
    Works on one (3, n) float64 array in place, one pass per effect.
    """
    x = np.stack([np.asarray(a, dtype=np.float64) for a in (ax_g, ay_g, az_g)])
    if x.ndim != 2:
        raise ValueError(f"ax_g, ay_g, az_g must be 1-D arrays of one length, got shape {x.shape[1:]}")
    n = x.shape[1]
    mems_rng, slip_rng, dropout_rng = rng.spawn(3)  # always three, whatever the flags

    matrix = _sensor_transfer(mount, run_state, p)
    if not np.array_equal(matrix, np.eye(3)):
        x = matrix @ x
    if p.mems_noise_enabled:
        add_mems_noise(x, sample_rate_hz, mems_rng, p)
    if p.slip_ring_noise_enabled:
        add_slip_ring_noise(x, slip_rng, p)
    ranges, kinds = np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=bool)
    if p.dropout_enabled:
        ranges, kinds, levels = draw_dropouts(n, sample_rate_hz, dropout_rng, p)
        apply_dropouts(x, ranges, kinds, levels, range_g)
    clipped_per_axis, clipped = clip_to_range(x, range_g) if p.clipping_enabled else ((0, 0, 0), 0)
    if p.quantisation_enabled:
        quantise(x, range_g, p.adc_bits)
    out = x.astype(np.float32)
    report = ChainReport(ranges, tuple("spike" if k else "zeros" for k in kinds), clipped_per_axis, clipped)
    return out[0], out[1], out[2], report


# ================================================================================================
# Spindle encoder
# ================================================================================================


@dataclass(frozen=True)
class EncoderParams:
    """The encoder as the DAQ's counter input sees it."""

    jitter_enabled: bool = _param(True, "switch")
    jitter_samples: float = _param(
        1.0, "[E] count edges seen up to ±1 DAQ sample early or late (uniform per sample)"
    )


def encoder_channels(
    rim_angle_rad: np.ndarray, counts_per_rev: int, rng: np.random.Generator, p: EncoderParams
) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative encoder counts (int32) and the once-per-revolution index (uint8) per DAQ sample.

    ``rim_angle_rad`` is the rim's cumulative rotation since the start of the recording
    (monotone). Counts are floor(cpr·angle/2π) of the angle at a jittered instant (± up to
    ``jitter_samples`` of the local rotation per sample, then made monotone, as a counter is); the
    index is 1 on the one sample where the count first reaches a multiple of ``counts_per_rev``,
    i.e. where the rim passes angle 0 mod 2π (sample 0 only if it sits exactly on it).
    ``counts_per_rev`` is the campaign's ``daq.encoder_counts_per_rev``: nothing here assumes 2048.
    """
    if int(counts_per_rev) != counts_per_rev or counts_per_rev <= 0:
        raise ValueError(f"counts_per_rev must be a positive integer, got {counts_per_rev}")
    cpr = int(counts_per_rev)
    angle = np.asarray(rim_angle_rad, dtype=np.float64)
    n = angle.shape[0]
    jitter_rng = rng.spawn(1)[0]
    if n == 0:
        return np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.uint8)
    if n > 1 and np.any(np.diff(angle) < 0.0):
        raise ValueError("rim_angle_rad must be non-decreasing (the cumulative rotation of a rolling wheel)")
    position = angle * (cpr / _TWO_PI)
    if p.jitter_enabled and p.jitter_samples > 0.0 and n > 1:
        shift = jitter_rng.uniform(-p.jitter_samples, p.jitter_samples, n)
        shift *= np.gradient(position)
        position = np.maximum.accumulate(position + shift)
    counts = np.floor(position)
    if counts[-1] >= 2**31 or counts[0] < -(2**31):
        raise ValueError(
            f"encoder counts overflow int32 ({counts[-1]:.0f}): recording too long for {cpr} cpr"
        )
    counts = counts.astype(np.int64)
    revolution = np.floor_divide(counts, cpr)
    index = np.zeros(n, dtype=np.uint8)
    index[1:] = revolution[1:] > revolution[:-1]
    index[0] = position[0] == counts[0] and counts[0] % cpr == 0
    return counts.astype(np.int32), index


# ================================================================================================
# Flat-Trac force and moment system
# ================================================================================================

FLATTRAC_CHANNELS: tuple[str, ...] = (
    "fx_n",
    "fy_n",
    "fz_n",
    "mx_nm",
    "mz_nm",
    "speed_kph",
    "wheel_rpm",
    "slip_angle_deg",
    "inclination_deg",
    "pressure_kpa",
    "torque_nm",
    "loaded_radius_mm",
)


@dataclass(frozen=True)
class LoadCellParams:
    """Knobs of the Flat-Trac's measured channels (forces, moments, kinematics).

    Noise is specified as the rms *on the exported channel* (after the F&M system's own low-pass),
    which is what a lab engineer reads on a quiet channel; forces, moments and torque as a fraction
    of their full scale, the other channels in their own units.
    """

    noise_enabled: bool = _param(True, "switch")
    full_scale: Mapping[str, float] = _param(
        {"fx_n": 20_000.0, "fy_n": 20_000.0, "fz_n": 25_000.0, "mx_nm": 3_000.0, "mz_nm": 1_500.0,
         "torque_nm": 6_000.0},
        "[S] Fz 25 kN and drive torque 6000 N·m (Smithers: Flat-Trac III / CT Plus); Fx, Fy, Mx, Mz [E]",
    )  # fmt: skip
    noise_frac_fs: Mapping[str, float] = _param(
        {"fx_n": 0.001, "fy_n": 0.001, "fz_n": 0.001, "mx_nm": 0.001, "mz_nm": 0.001, "torque_nm": 0.001},
        "[E] F&M load cells 0.1–0.5% FS; the low end: the paper's 34 N Fz RMSE bounds the label noise",
    )
    channel_noise: Mapping[str, float] = _param(
        {"speed_kph": 0.05, "wheel_rpm": 0.2, "slip_angle_deg": 0.01, "inclination_deg": 0.01,
         "pressure_kpa": 0.3, "loaded_radius_mm": 0.05},
        "[E] rms in the channel's unit",
    )  # fmt: skip
    lowpass_enabled: bool = _param(True, "switch")
    lowpass_cutoff_hz: float = _param(30.0, "[E] the F&M system's own anti-alias low-pass, below 50 Hz")
    lowpass_order: int = _param(2, "[E] Butterworth")
    lowpass_zero_phase: bool = _param(
        False, "[E] a real-time filter is causal: labels lag by its group delay (≈7 ms at 30 Hz, order 2)"
    )

    def noise_rms(self, channel: str) -> float:
        """The configured rms noise of one exported channel, in its unit."""
        if channel in self.noise_frac_fs:
            return self.noise_frac_fs[channel] * self.full_scale[channel]
        return self.channel_noise.get(channel, 0.0)


def flattrac_lowpass(p: LoadCellParams, sample_rate_hz: float) -> np.ndarray:
    """Second-order sections of the F&M system's Butterworth low-pass at the Flat-Trac's rate."""
    if not 0.0 < p.lowpass_cutoff_hz < 0.5 * sample_rate_hz:
        raise ValueError(
            f"Flat-Trac low-pass cutoff {p.lowpass_cutoff_hz} Hz must lie in (0, Nyquist)"
            f" = (0, {sample_rate_hz / 2} Hz)"
        )
    return signal.butter(p.lowpass_order, p.lowpass_cutoff_hz, fs=sample_rate_hz, output="sos")


def lowpass_noise_gain(sos: np.ndarray, zero_phase: bool) -> float:
    """rms out / rms in of the filter for white noise (Parseval over a dense frequency grid)."""
    _, h = signal.sosfreqz(sos, worN=1 << 14)
    power = np.abs(h) ** (4 if zero_phase else 2)
    return float(math.sqrt(np.mean(power)))


def _apply_lowpass(values: np.ndarray, sos: np.ndarray, zero_phase: bool) -> np.ndarray:
    """Filter one channel: zero-phase, or causal and started in steady state at the first value."""
    if zero_phase:
        too_short = values.shape[0] <= 3 * (2 * sos.shape[0] + 1)  # sosfiltfilt's default padding
        return values.copy() if too_short else signal.sosfiltfilt(sos, values)
    filtered, _ = signal.sosfilt(sos, values, zi=signal.sosfilt_zi(sos) * values[0])
    return filtered


def flattrac_channels(
    true: Mapping[str, np.ndarray], sample_rate_hz: float, rng: np.random.Generator, p: LoadCellParams
) -> dict[str, np.ndarray]:
    """The Flat-Trac's exported channels from the true values at its sample instants.

    Each channel gets white noise, then the F&M system's low-pass acts on signal and noise alike
    (so it lags the truth when causal); the noise is scaled so its rms on the output is the
    configured one, with or without the filter. Keys are the lake's (``FLATTRAC_CHANNELS``); signs
    are the lake's (Fz > 0 under load), the writer converts to SAE. Each channel has its own child
    generator by its position in ``FLATTRAC_CHANNELS``, so the set of keys passed does not change
    any channel's noise.
    """
    unknown = sorted(set(true) - set(FLATTRAC_CHANNELS))
    if unknown:
        raise ValueError(
            f"unknown Flat-Trac channel(s) {unknown}; expected a subset of {list(FLATTRAC_CHANNELS)}"
        )
    children = dict(zip(FLATTRAC_CHANNELS, rng.spawn(len(FLATTRAC_CHANNELS)), strict=True))
    sos = flattrac_lowpass(p, sample_rate_hz) if p.lowpass_enabled else None
    gain = lowpass_noise_gain(sos, p.lowpass_zero_phase) if sos is not None else 1.0
    preroll = math.ceil(20.0 * sample_rate_hz / p.lowpass_cutoff_hz) if sos is not None else 0
    measured: dict[str, np.ndarray] = {}
    for name in FLATTRAC_CHANNELS:
        if name not in true:
            continue
        values = np.asarray(true[name], dtype=np.float64)
        n = values.shape[0]
        values = _apply_lowpass(values, sos, p.lowpass_zero_phase) if sos is not None and n else values.copy()
        rms = p.noise_rms(name)
        if p.noise_enabled and rms > 0.0 and n:
            # White noise through the same filter; margins on both sides keep the filter's start-up
            # (and, zero-phase, its end) transients out of the record.
            noise = children[name].standard_normal(n + 2 * preroll) * (rms / gain)
            if sos is not None:
                noise = signal.sosfiltfilt(sos, noise) if p.lowpass_zero_phase else signal.sosfilt(sos, noise)
            values += noise[preroll : preroll + n]
        measured[name] = values
    return measured


def chain_parameter_sources() -> dict[str, dict[str, str]]:
    """Provenance of every default of this module's parameter classes (for the docs and the truth)."""
    return {
        cls.__name__: parameter_sources(cls()) for cls in (SensorChainParams, EncoderParams, LoadCellParams)
    }


__all__ = [
    "FLATTRAC_CHANNELS",
    "ChainReport",
    "EncoderParams",
    "LoadCellParams",
    "RunSensorState",
    "SensorChainParams",
    "SensorMount",
    "add_mems_noise",
    "add_slip_ring_noise",
    "apply_dropouts",
    "chain_parameter_sources",
    "clip_to_range",
    "draw_dropouts",
    "draw_mount",
    "draw_run_sensor",
    "encoder_channels",
    "flattrac_channels",
    "flattrac_lowpass",
    "lowpass_noise_gain",
    "mount_matrix",
    "quantisation_step",
    "quantise",
    "rim_angle_from_sensor",
    "sensor_chain",
]
