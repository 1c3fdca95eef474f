"""The sensor's self-calibration: its installation read from the run's own signal, away from the patch.

Outside the contact patch the liner rolls on a circle and the truth is known from physics
(docs/physics.md §2.2–2.3): the circumferential specific force is the gravity swing g·sin ψ, the
lateral one is zero (no camber), the radial one is ω²r + g·cos ψ, ψ being the sensor's angle
after the patch centre, ω the encoder's speed and r the campaign's ``tire.liner_radius_m``. A glued
sensor reads ``m = A·t + b``: ``A`` its tilt, cross-axis leaks and gains, ``b`` its zero offsets
(physics.md §5). Regressing each axis's out-of-patch samples on ``sin ψ``, ``ω²r/g + cos ψ`` and a
constant gives two columns of ``A`` — how the sensor sees the circumferential and the radial
directions — and ``b``:

* the radial column comes mostly from the ω²r level (tens to hundreds of g), which a constant-
  speed run cannot tell from a zero offset; the gravity swing (1 g) tells them apart without any
  assumption. The two are combined through the datasheet's prior on the offsets (±0.1 g, the
  conditional-Gaussian update of the offset-free fit), and the radial gain of the gravity swing
  alone is kept as the independent check: where it disagrees with the combined one beyond its
  uncertainty (a wrong liner radius, an offset far beyond any datasheet, a far-field deformation
  the model does not have), the calibration is refused and says so. The swing is drowned by the
  belt's free vibrations as the speed grows (they scale as V², below), so the check's tolerance
  grows with ω²r: it is sharp at 30 km/h and loose at 90. The same vibrations can pull the
  offset-free fit's offset far beyond any sensor's; where the combined offset of an axis exceeds
  ``max_offset_g`` (1 g), the datasheet's zero is taken for it (its sd then NaN);
* the circumferential column is measured from the gravity swing too, and recorded, but not
  applied: away from the patch the liner still carries the belt's free vibrations, excited at
  every exit and growing as V², and their 1st-harmonic share biases a 1 g swing beyond use above
  about 30 km/h (a 90 km/h run reads a circumferential gain of 0.7 or 1.5 depending on the arc
  used). The correction takes the circumferential direction as the sensor's x axis made
  orthogonal to the measured radial direction, at unit gain, its sign from the patch's x-peaks
  (``PatchPhase.polarity``; the gravity swing's sign must agree);
* the lateral column cannot be seen (the true lateral signal is zero there): it completes the
  other two to a right-handed frame at unit gain (a mount reversed 180° about the radial axis
  flips it with the x axis, as it should).

So what is corrected is the radial direction — the apparent tilt, the radial→lateral and
radial→circumferential leaks that put the large patch signal into ay and ax — the radial gain
and the zero offsets; a yaw about the radial axis is measured but not undone.

Uncertainties are jackknife estimates over blocks of revolutions, so they include the noise's
correlation (vibration, tread pitch) that a per-sample formula would miss, plus the spread of the
same fit over nested arcs farther from the patch: a signal the same in every revolution (the
belt's free vibrations, a constant Fy's lateral deflection out of the patch) is invisible to the
jackknife but moves the gravity swing's fit with the arc (by ±2–4 % of leak on the demo's 30 km/h
runs, where the jackknife said ±0.2 %). Where it does, the ω²r level carries the estimate. The correction
``A⁻¹(m − b)`` turns the run's three axes into the liner's own frame before any window is cut,
so runs and days with different gluings give the same windows for the same forces.

Pure: arrays in, a ``SensorCalibration`` out.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

G = 9.80665
BLOCKS = 10  # jackknife blocks (contiguous stretches of the run)


@dataclass(frozen=True)
class CalibrationParams:
    """The knobs of the self-calibration (``params.yaml`` ``featurize:`` ``calibration_*``)."""

    enabled: bool = True  # False: windows from the uncorrected axes (the estimates are still made)
    clearance_deg: float = 75.0  # samples at least this far from the patch centre are "out of patch"
    offset_prior_g: float = 0.1  # the datasheets' zero-g offset (physics.md §5: ±50–150 mg)
    min_revolutions: int = 5  # fewer: no calibration
    arc_steps_deg: tuple[float, ...] = (15.0, 30.0, 45.0)  # the gravity fit repeated this much farther out
    max_tilt_deg: float = 15.0  # beyond: not a glued sensor, or the axes are mislabelled
    gain_range: tuple[float, float] = (0.7, 1.3)
    max_offset_g: float = 1.0  # beyond: not a sensor's offset (datasheets ±0.15 g); the zero is taken
    check_sigmas: float = 5.0  # the gravity swing's radial gain must agree within this many sd …
    check_floor: float = 0.03  # … plus this share (the liner radius is nominal, the top not a circle)
    check_per_g: float = 0.001  # … plus this share per g of ω²r (the belt's vibrations grow as V²)


@dataclass(frozen=True)
class SensorCalibration:
    """One run's sensor installation: ``reading = matrix · true + offset_g``.

    Axes x, y, z: circumferential, lateral, radial.
    """

    matrix: np.ndarray  # (3, 3) the correction's; columns 0 and 1 constructed, column 2 measured
    offset_g: np.ndarray  # (3,)
    matrix_sd: np.ndarray  # (3, 3); NaN for the constructed columns
    offset_sd_g: np.ndarray  # (3,)
    circumferential: np.ndarray  # (3,) the gravity swing's circumferential column (recorded, not applied)
    circumferential_sd: np.ndarray
    radial_gain_gravity: float  # the radial gain from the gravity swing alone (the check)
    radial_gain_gravity_sd: float
    samples: int  # out-of-patch samples used
    revolutions: int
    problem: str = ""  # why the calibration cannot be trusted (empty: it can)
    centripetal_g: float = math.nan  # the run's mean ω²r (g) over the samples used

    @property
    def trusted(self) -> bool:
        return not self.problem and bool(np.isfinite(self.matrix).all())

    @property
    def tilt_deg(self) -> float:
        """The radial direction's angle off the sensor's z axis (mount tilt and chip leaks together)."""
        c = self.matrix[:, 2]
        return math.degrees(math.atan2(math.hypot(c[0], c[1]), abs(c[2])))

    @property
    def radial_gain(self) -> float:
        return float(np.linalg.norm(self.matrix[:, 2]))

    def leak(self, into: int, source: int) -> float:
        """How much of the liner's ``source`` axis the sensor's ``into`` axis reads, per unit of it."""
        return float(self.matrix[into, source] / self.matrix[source, source])

    def leak_sd(self, into: int, source: int) -> float:
        return ratio_sd(
            self.matrix[into, source], self.matrix[source, source],
            self.matrix_sd[into, source], self.matrix_sd[source, source],
        )  # fmt: skip

    @property
    def circumferential_leak(self) -> tuple[float, float]:
        """The gravity swing's circumferential→lateral leak and its sd (recorded, not applied)."""
        c, sd = self.circumferential, self.circumferential_sd
        return float(c[1] / c[0]), ratio_sd(c[1], c[0], sd[1], sd[0])

    def correct(self, ax: np.ndarray, ay: np.ndarray, az: np.ndarray) -> tuple[np.ndarray, ...]:
        """The three axes in the liner's frame, ``A⁻¹(m − b)``, float32 like the input (NaN stays NaN)."""
        out = self.correct_block(np.stack([np.asarray(a, dtype=np.float32) for a in (ax, ay, az)]))
        return out[0], out[1], out[2]

    def correct_block(self, m: np.ndarray) -> np.ndarray:
        """A (3, n) block of the axes in the liner's frame, float32.

        The stream corrects its low-passed segments with it: the correction is linear and the
        low-pass passes a constant unchanged, so correcting before or after filtering agree.
        """
        inverse = np.linalg.inv(self.matrix).astype(np.float32)
        return inverse @ (np.asarray(m, dtype=np.float32) - self.offset_g.astype(np.float32)[:, None])

    def uncorrect(self, windows: np.ndarray) -> np.ndarray:
        """Corrected (3, …) windows back to what the sensor read: ``A·w + b`` (the correction is linear)."""
        w = np.asarray(windows, dtype=np.float64)
        flat = w.reshape(3, -1)
        return (self.matrix @ flat + self.offset_g[:, None]).reshape(w.shape).astype(np.float32)


def ratio_sd(a: float, b: float, sa: float, sb: float) -> float:
    """First-order sd of ``a / b`` from independent sds of ``a`` and ``b``."""
    return float(math.hypot(sa / b, a * sb / (b * b)))


def _failed(reason: str, samples: int = 0, revolutions: int = 0) -> SensorCalibration:
    nan3, nan = np.full((3, 3), np.nan), np.full(3, np.nan)
    return SensorCalibration(nan3, nan, nan3, nan, nan, nan, math.nan, math.nan, samples, revolutions, reason)


def estimate_calibration(
    ax: np.ndarray,
    ay: np.ndarray,
    az: np.ndarray,
    encoder: np.ndarray,
    counts_per_rev: int,
    patch_centre_counts: float,
    omega_rad_s: np.ndarray,
    liner_radius_m: float,
    bad: np.ndarray | None = None,
    x_polarity: int = 1,
    params: CalibrationParams | None = None,
) -> SensorCalibration:
    """The sensor's installation from one run's out-of-patch samples.

    ``encoder`` counts up (the caller turned a down-counting one round); ``patch_centre_counts``
    is where the patch centre lies modulo ``counts_per_rev``; ``omega_rad_s`` is each sample's
    wheel speed; ``bad`` marks samples not to use (the ingest's quality bits, NaN);
    ``x_polarity`` is +1 where the patch's x maximum comes first (the sensor's x axis along the
    rolling direction), −1 where the minimum does.
    """
    params = params or CalibrationParams()
    cpr = int(counts_per_rev)
    if not (math.isfinite(liner_radius_m) and liner_radius_m > 0):
        return _failed("the campaign gives no liner radius (tire.liner_radius_m): ω²r is unknown")
    counts = np.asarray(encoder, dtype=np.float64)
    psi = ((counts - patch_centre_counts) % cpr) * (2.0 * math.pi / cpr)
    clearance = math.radians(params.clearance_deg)
    m = np.stack([np.asarray(a, dtype=np.float64) for a in (ax, ay, az)])
    use = (psi >= clearance) & (psi <= 2.0 * math.pi - clearance) & np.isfinite(m).all(axis=0)
    use &= np.isfinite(omega_rad_s)
    if bad is not None:
        use &= ~np.asarray(bad, dtype=bool)
    idx = np.flatnonzero(use)
    turns = (counts[-1] - counts[0]) / cpr if counts.size else 0.0
    revolutions = int(turns)
    if revolutions < params.min_revolutions or idx.size < 100:
        return _failed(
            f"only {revolutions} revolutions with {idx.size} out-of-patch samples "
            f"(at least {params.min_revolutions} revolutions are needed)",
            int(idx.size), revolutions,
        )  # fmt: skip
    psi_u = psi[idx]
    centripetal = omega_rad_s[idx] ** 2 * liner_radius_m / G
    x = np.stack([np.sin(psi_u), centripetal + np.cos(psi_u), np.ones(idx.size)])  # (3, n)
    y = m[:, idx]  # (3 axes, n)
    # Sums per (block, arc): blocks are contiguous stretches of the run (the jackknife), arcs the
    # nested bands of distance from the patch centre (the systematic error, below).
    distance = np.minimum(psi_u, 2.0 * math.pi - psi_u)
    arc_edges = [clearance + math.radians(step) for step in params.arc_steps_deg]
    band = np.searchsorted(np.asarray(arc_edges), distance, side="right")  # 0: nearest the patch
    n_arcs = len(arc_edges) + 1
    edges = np.linspace(0, idx.size, BLOCKS + 1).astype(np.int64)
    grams = np.zeros((BLOCKS, n_arcs, 3, 3))
    moments = np.zeros((BLOCKS, n_arcs, 3, 3))
    for k, (a, b) in enumerate(itertools.pairwise(edges)):
        for arc in range(n_arcs):
            sel = a + np.flatnonzero(band[a:b] == arc)
            grams[k, arc], moments[k, arc] = x[:, sel] @ x[:, sel].T, x[:, sel] @ y[:, sel].T
    gram, moment = grams.sum(axis=(0, 1)), moments.sum(axis=(0, 1))
    if np.linalg.cond(gram) > 1e12:
        reason = "the out-of-patch samples do not cover enough of the revolution"
        return _failed(reason, int(idx.size), revolutions)
    # least squares from the normal equations: (3 coefficients, 3 axes), the offset-free (gravity) fit
    full = np.linalg.solve(gram, moment)
    block_grams, block_moments = grams.sum(axis=1), moments.sum(axis=1)
    jack = np.stack(
        [np.linalg.solve(gram - block_grams[k], moment - block_moments[k]) for k in range(BLOCKS)]
    )
    # jackknife covariance of each axis's three coefficients
    dev = jack - jack.mean(axis=0)
    cov = (BLOCKS - 1) / BLOCKS * np.einsum("kia,kja->aij", dev, dev)  # (axes, 3, 3)
    weights_cov = cov + _arc_covariance(grams, moments, full)
    prior = params.offset_prior_g**2
    coef = np.empty((3, 3))
    coef_sd = np.empty((3, 3))
    for axis in range(3):
        beta, sigma = full[:, axis], weights_cov[axis]
        # the datasheet's prior "offset ≈ 0 ± offset_prior_g" as a pseudo-measurement of b
        for variance in (prior, 0.0):
            gain = sigma[:, 2] / (sigma[2, 2] + variance)
            coef[:, axis] = beta - gain * beta[2]
            post = sigma - np.outer(gain, sigma[2, :])
            coef_sd[:, axis] = np.sqrt(np.clip(np.diag(post), 0.0, None))
            if abs(coef[2, axis]) <= params.max_offset_g:
                break
            # An offset beyond any sensor's: the gravity swing that separates it from the ω²r level
            # is drowned by the belt's vibrations (they grow as V², the jackknife does not see a
            # bias). Take the datasheet's zero instead; the offset is then not measured (sd NaN).
        if variance == 0.0:
            coef_sd[2, axis] = np.nan
    circ, radial, offset = coef[0], coef[1], coef[2]
    r_hat = radial / np.linalg.norm(radial)
    sign = 1.0 if x_polarity >= 0 else -1.0
    x_dir = sign * (np.eye(3)[0] - r_hat[0] * r_hat)
    x_dir /= np.linalg.norm(x_dir)
    lateral = np.cross(r_hat, x_dir)
    matrix = np.column_stack([x_dir, lateral, radial])
    nan = np.full(3, np.nan)
    matrix_sd = np.column_stack([nan, nan, coef_sd[1]])
    gravity_gain, gravity_sd = float(full[1, 2]), float(math.sqrt(max(cov[2][1, 1], 0.0)))
    calibration = SensorCalibration(
        matrix,
        offset,
        matrix_sd,
        coef_sd[2],
        circ,
        coef_sd[0],
        gravity_gain,
        gravity_sd,
        int(idx.size),
        revolutions,
    )
    return _checked(calibration, params)


def _arc_covariance(grams: np.ndarray, moments: np.ndarray, full: np.ndarray) -> np.ndarray:
    """Per axis, the covariance of the gravity fit's coefficients across the nested arcs.

    The fit is repeated without the band nearest the patch, then without the two nearest, …;
    where the out-of-patch signal is what the model says, the fits agree within their noise.
    A signal the same in every revolution (the belt's free vibrations rung at every exit, a
    lateral deflection carried by a constant Fy, a liner not quite a circle) moves them by more,
    and the jackknife over revolutions cannot see it; their spread is its size. Arcs too narrow
    to separate the three regressors are left out.
    """
    per_arc = grams.sum(axis=0), moments.sum(axis=0)  # (arcs, 3, 3)
    fits = [full]
    for start in range(1, per_arc[0].shape[0]):
        g, mo = per_arc[0][start:].sum(axis=0), per_arc[1][start:].sum(axis=0)
        if np.linalg.cond(g) < 1e10:
            fits.append(np.linalg.solve(g, mo))
    if len(fits) < 2:
        return np.zeros((3, 3, 3))
    dev = np.stack(fits) - np.mean(fits, axis=0)
    return np.einsum("kia,kja->aij", dev, dev) / (len(fits) - 1)


def _checked(c: SensorCalibration, params: CalibrationParams) -> SensorCalibration:
    """The calibration with ``problem`` set where it fails a plausibility or the independent check."""
    problem = ""
    lo, hi = params.gain_range
    radial_gain = c.radial_gain
    x_sign = float(np.sign(c.matrix[0, 0]))
    if c.tilt_deg > params.max_tilt_deg:
        problem = (
            f"the radial direction reads {c.tilt_deg:.1f}° off the sensor's z axis (more than "
            f"{params.max_tilt_deg:g}°): not a glued sensor's tilt; check campaign.yaml's sensor.axes"
        )
    elif not lo <= radial_gain <= hi:
        problem = (
            f"an implausible radial gain ({radial_gain:.3f}; expected {lo:g}–{hi:g}): check "
            "sensor.axes, the sensor's units and tire.liner_radius_m"
        )
    elif c.circumferential[0] * x_sign < 0 and abs(c.circumferential[0]) > 3.0 * c.circumferential_sd[0]:
        problem = (
            "the gravity swing and the patch's circumferential peaks disagree on which way the "
            "sensor's x axis points"
        )
    else:
        share = params.check_floor + params.check_per_g * c.centripetal_g
        tolerance = params.check_sigmas * c.radial_gain_gravity_sd + share * radial_gain
        if abs(c.radial_gain_gravity - c.matrix[2, 2]) > tolerance:
            problem = (
                f"the radial gain from the gravity swing ({c.radial_gain_gravity:.3f} ± "
                f"{c.radial_gain_gravity_sd:.3f}) and from the ω²r level ({c.matrix[2, 2]:.3f}) disagree: "
                "tire.liner_radius_m may be wrong, or an offset is far beyond the datasheet's"
            )
    if problem:
        return SensorCalibration(
            c.matrix, c.offset_g, c.matrix_sd, c.offset_sd_g, c.circumferential, c.circumferential_sd,
            c.radial_gain_gravity, c.radial_gain_gravity_sd, c.samples, c.revolutions, problem,
            c.centripetal_g,
        )  # fmt: skip
    return c


__all__ = ["CalibrationParams", "SensorCalibration", "estimate_calibration"]
