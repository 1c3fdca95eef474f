"""What an ideal accelerometer on the inner liner reads as it rolls through the contact patch.

The path-curvature model of ``docs/physics.md`` §2.2(b), made kinematically exact for an
inextensible belt (its neutral axis at radius R_b = r_s + h) with the liner as the curve offset by
h inside it. The sensor's arc-length position along the belt is σ = R_b·ψ, ψ being its angle from
the patch centre, and the material moves along the belt at V_b = Ω·R_b. With κ(σ) the belt's
curvature:

* radial (towards the wheel centre):  A_z = V_b²·κ·(1 − h·κ)  (exactly Ω²·r_s outside the patch);
* circumferential:                   A_x = −V_b²·h·dκ/dσ + V_b²·dε_shear/dσ;
* lateral:                           A_y = V_b²·d²y/dσ²  (y: the belt's lateral deflection);
* gravity (axle horizontal):         + g·cos θ radially, + g·sin θ circumferentially, θ the liner's
  tangent angle from the bottom (θ = ψ far from the patch, 0 in the flat patch).

κ(σ) is 1/R_b far away, 0 in the flat patch (|σ| < a), and carries an excess lobe just outside
each edge that gives back the turning the flat patch removed (∫(κ − 1/R_b)dσ = a/R_b per edge) over
the bending-transition length ℓ_b. Steps are tanh-smoothed (width w) so that A_x is finite and
sampling-independent. Every term is a closed-form function of ψ and of the sample's own forces,
so the model evaluates any mix of revolutions and sweeps sample by sample, in blocks, with no loop
over samples or revolutions.

Signs (docs/dev/simulator-interfaces.md): az > 0 towards the wheel centre; ax > 0 in the sensor's
direction of travel; ay along the wheel's SAE +y (to the right). Because the liner lies inside the
belt's neutral axis it is stretched where the belt is flat, so it *speeds up* entering the patch:
ax has its positive peak at the entry edge B and its negative peak at the exit edge D. The
dominant ay extremum, at the trailing edge, has the sign of the slip angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tirelake.rig import tire_model
from tirelake.rig.tire_model import TireParams

Array = NDArray[np.float64]
G = 9.80665
_LN2 = math.log(2.0)


@dataclass(frozen=True)
class LinerParams:
    """The liner model's parameters [E] (physics.md §2.2, §2.4, §8), and one switch per effect."""

    # Radial/circumferential bending.
    bending_length_m: float = 0.14  # ℓ_b, length of the edge transition [E] §2.2 (0.10-0.20 m)
    edge_width_m: float = 0.008  # tanh smoothing width w of the edge steps [E] §2.2 (5-10 mm)
    liner_offset_m: float = 0.004  # h, liner inside the belt neutral axis [E] §2.2 (4-8 mm)
    lobe_decay_fraction: float = 0.25  # tanh width of the lobe's decay, as a fraction of ℓ_b [E]
    # Liner variants (``rig.variants``): real liners differ from this one shape.
    exit_edge_width_m: float | None = None  # the exit step's tanh width; None: ``edge_width_m``
    lobe_asymmetry: float = 0.0  # entry lobe c·(1 − k), exit lobe c·(1 + k), whatever Fx [E]

    # Gravity (specific force: + g·cos θ radial, + g·sin θ circumferential).
    gravity: bool = True

    # Wind-up (θ = T/k_θ) shifts the waveform against the encoder. The caller applies it on ψ
    # (tire_model.windup_rad); the switch lives here so every signal effect is in one place.
    windup: bool = True

    # Lateral string model.
    lateral: bool = True
    kink_width_m: float = 0.12  # tanh width of the trailing-edge kink (belt bending) [E] §2.4
    sliding_kink_fraction: float = 0.5  # × the brush sliding length added to the kink width [E]
    min_string_length_m: float = 0.05  # floor of the free string's decay length σ_y − a [E]
    lateral_patch_shortening: bool = True  # the tread's shear moves the patch off the sensor's line [K]
    footprint_exponent: float = 2.0  # superellipse footprint, a(y) = a·(1 − |y/b|^n)^(1/n) [E]

    # Driving/braking.
    fx_asymmetry: bool = True
    fx_asymmetry_gain: float = 0.2  # entry/exit transition lengths × (1 ± gain·Fx/Fz) [E] §2.3
    fx_shear: bool = True
    fx_shear_strain: float = 0.002  # liner strain drop across the patch per unit Fx/Fz [E] §2.3

    # Evaluation block size (samples): keeps the temporaries in cache.
    block_size: int = 65_536


def belt_radius_m(tire: TireParams, p: LinerParams) -> float:
    """R_b = r_s + h: the belt's neutral axis; about the effective rolling radius, as it should be."""
    return tire.liner_radius_m + p.liner_offset_m


def _f(x: ArrayLike) -> Array:
    return np.asarray(x, dtype=np.float64)


def _edge_lengths_m(
    half_length_m: ArrayLike,
    fy_n: ArrayLike,
    fz_n: ArrayLike,
    tire: TireParams,
    p: LinerParams,
    entry_jitter_rad: ArrayLike,
    exit_jitter_rad: ArrayLike,
) -> tuple[Array, Array]:
    """Belt arc lengths from the patch centre to B and to D (m)."""
    a = np.maximum(_f(half_length_m), 1e-4)
    if p.lateral_patch_shortening and np.any(_f(fy_n) != 0.0):  # skip the cube root when Fy = 0
        # The footprint moves off the sensor's line only by the tread's shear against the belt. The
        # carcass deflection Fy/C_y moves the belt sideways, and the liner and the sensor glued under
        # it move with the belt, so it shifts the patch against the wheel plane (Mx), not against the
        # sensor. The tread's share is bounded by the brush model with a rigid carcass: mean bristle
        # deflection over the adhesion zone |Fy|/(2a·c_p) with c_p = K_yα/(2a²), i.e. a·|Fy|/K_yα
        # (a·tan α at small slip). Calibration against the paper: docs/simulator.md.
        k_ya = np.maximum(tire_model.cornering_stiffness_n_per_rad(fz_n, tire), 1.0)
        shift = np.abs(_f(fy_n)) * a / k_ya
        width = tire_model.contact_half_width_m(fz_n, tire.nominal_pressure_kpa, tire)
        ratio = np.minimum(shift / width, 0.9) ** p.footprint_exponent
        a = a * (1.0 - ratio) ** (1.0 / p.footprint_exponent)
    r_b = belt_radius_m(tire, p)
    floor = 1e-4
    return (
        np.maximum(a + r_b * _f(entry_jitter_rad), floor),
        np.maximum(a + r_b * _f(exit_jitter_rad), floor),
    )


def patch_edges_rad(
    half_length_m: ArrayLike,
    fy_n: ArrayLike,
    fx_n: ArrayLike,
    fz_n: ArrayLike,
    tire: TireParams,
    p: LinerParams,
    *,
    entry_jitter_rad: ArrayLike = 0.0,
    exit_jitter_rad: ArrayLike = 0.0,
) -> tuple[Array, Array]:
    """The true patch edges as positive angles: B at ψ = −entry, D at ψ = +exit.

    Exactly the edges :func:`liner_acceleration` draws: a/R_b, shortened when Fy pushes the patch
    off the sensor's line, plus the per-revolution jitter. Fx does not move the edges (it changes
    the peak heights; its waveform shift is the caller's wind-up on ψ); ``fx_n`` is accepted so
    the interface does not change if a future model lets it.
    """
    del fx_n
    a_b, a_d = _edge_lengths_m(half_length_m, fy_n, fz_n, tire, p, entry_jitter_rad, exit_jitter_rad)
    r_b = belt_radius_m(tire, p)
    return a_b / r_b, a_d / r_b


def _log_cosh(x: Array, w: float | Array) -> Array:
    """w·ln cosh(x/w), overflow-free: the antiderivative of tanh(x/w).

    ``log(1 + z)`` rather than ``log1p``: z ≤ 1 and the result is added to |x|, so the absolute
    error stays at rounding level, at half the cost.
    """
    ax = np.abs(x)
    return ax + w * (np.log(1 + np.exp(-2 * ax / w)) - np.float32(_LN2))


def liner_acceleration(
    psi_rad: ArrayLike,
    omega_rad_s: ArrayLike,
    fz_n: ArrayLike,
    fy_n: ArrayLike,
    fx_n: ArrayLike,
    slip_angle_deg: ArrayLike,
    half_length_m: ArrayLike,
    tire: TireParams,
    p: LinerParams,
    *,
    entry_jitter_rad: ArrayLike = 0.0,
    exit_jitter_rad: ArrayLike = 0.0,
) -> tuple[Array, Array, Array]:
    """(ax, ay, az) in g, sensor frame, float64: an ideal accelerometer before any acquisition effect.

    All inputs are per-sample arrays of one length, or scalars. ``half_length_m`` is the MF
    half-length of the sample's revolution (variability already applied); ``fy_n``/``fx_n`` are
    the forces the belt carries (relaxed). The jitters are the per-revolution edge offsets of
    :func:`tirelake.rig.tire_model.draw_revolution_variability`.
    """
    inputs = np.broadcast_arrays(
        _f(psi_rad),
        _f(omega_rad_s),
        _f(fz_n),
        _f(fy_n),
        _f(fx_n),
        _f(slip_angle_deg),
        _f(half_length_m),
        _f(entry_jitter_rad),
        _f(exit_jitter_rad),
    )
    shape = inputs[0].shape
    flat = [x.reshape(-1) for x in inputs]
    n = flat[0].size
    out = np.empty((3, n), dtype=np.float64)
    step = max(int(p.block_size), 1)
    for start in range(0, n, step):  # blocks of samples, not samples
        block = slice(start, min(start + step, n))
        out[:, block] = _liner_block(*(x[block] for x in flat), tire, p)
    return out[0].reshape(shape), out[1].reshape(shape), out[2].reshape(shape)


def _liner_block(
    psi: Array,
    omega: Array,
    fz: Array,
    fy: Array,
    fx: Array,
    slip_deg: Array,
    half_length: Array,
    entry_jitter: Array,
    exit_jitter: Array,
    tire: TireParams,
    p: LinerParams,
) -> Array:
    r_b = belt_radius_m(tire, p)
    if psi.size and float(np.max(np.abs(psi))) > math.pi:  # the contract is [−π, π); wrap if not
        psi = np.mod(psi + math.pi, 2.0 * math.pi) - math.pi
    a_b, a_d = _edge_lengths_m(half_length, fy, fz, tire, p, entry_jitter, exit_jitter)
    sigma = r_b * psi
    v2 = (omega * r_b) ** 2
    fx_over_fz = fx / np.maximum(fz, 1.0)
    c_b, c_d = _lobe_lengths(fx_over_fz, p)

    # Far from the patch the belt is a circle: κ = 1/R_b, κ' = 0, θ = ψ. Only the samples within
    # reach of the edge terms (their tanh tails below 1e-5 of the signal) need the full model.
    d_max = 2.0 * p.lobe_decay_fraction * float(max(c_b.max(), c_d.max()))
    d_max = max(d_max, p.edge_width_m, p.exit_edge_width_m or 0.0)
    reach = float(max(a_b.max(), a_d.max())) + float(max(c_b.max(), c_d.max())) + 6.5 * d_max
    near = np.flatnonzero(np.abs(sigma) < reach)
    kappa = np.full(sigma.shape, 1.0 / r_b)
    dkappa = np.zeros(sigma.shape)
    patch = np.zeros(sigma.shape)
    theta = psi.astype(np.float32)
    k_near, dk_near, patch_near, theta_near = _bending(
        sigma[near], a_b[near], a_d[near], c_b[near], c_d[near], r_b, p
    )
    kappa[near], dkappa[near], patch[near] = k_near, dk_near, patch_near
    if theta_near is not None:
        theta[near] = theta_near

    h = p.liner_offset_m
    az = v2 * kappa * (1.0 - h * kappa)
    ax = -v2 * h * dkappa
    if p.fx_shear:
        ax += v2 * _shear_strain_slope(fx_over_fz, patch, a_b + a_d, r_b, p)
    if p.gravity:
        # A 1 g term: single precision trigonometry is ample (error < 1e-6 g) and three times faster.
        az += G * np.cos(theta)
        ax += G * np.sin(theta)
    if p.lateral and np.any(fy != 0.0):
        ay = v2 * _lateral_curvature(sigma, fz, fy, slip_deg, a_b, a_d, patch, r_b, tire, p)
    else:
        ay = np.zeros_like(az)
    return np.stack([ax, ay, az]) / G


def _tanh(x: Array) -> Array:
    """tanh through one exponential (numpy's tanh is several times slower than its exp)."""
    return 1.0 - 2.0 / (1.0 + np.exp(np.clip(2.0 * x, -80.0, 80.0)))


def _bending(
    sigma: Array, a_b: Array, a_d: Array, c_b: Array, c_d: Array, r_b: float, p: LinerParams
) -> tuple[Array, Array, Array, Array | None]:
    """Curvature κ, dκ/dσ, the patch indicator P and the tangent angle θ near the patch.

    P is two tanh steps (1 inside, 0 outside); each edge lobe is rise × decay,
    S(u/w)·S((c − u)/d)/c with u the distance past the edge, so it is zero inside the flat patch
    (a difference of the two steps would leak a concave tail into it), peaks just outside the edge
    and returns the turning a/R_b over ℓ_b = 2c.
    """
    w_b = p.edge_width_m
    w_d = p.edge_width_m if p.exit_edge_width_m is None else p.exit_edge_width_m
    d_b, d_d = 2.0 * p.lobe_decay_fraction * c_b, 2.0 * p.lobe_decay_fraction * c_d
    t_d = _tanh((a_d - sigma) / w_d)
    t_b = _tanh((sigma + a_b) / w_b)
    t_dd = _tanh((sigma - a_d - c_d) / d_d)
    t_bd = _tanh((-sigma - a_b - c_b) / d_b)
    patch = 0.5 * (t_d + t_b)
    slope_d, slope_b = (1.0 - t_d * t_d) / (2.0 * w_d), (1.0 - t_b * t_b) / (2.0 * w_b)
    dpatch = slope_b - slope_d
    rise_d, fall_d = 0.5 * (1.0 - t_d), 0.5 * (1.0 - t_dd)
    rise_b, fall_b = 0.5 * (1.0 - t_b), 0.5 * (1.0 - t_bd)
    lobe_d = rise_d * fall_d / c_d
    lobe_b = rise_b * fall_b / c_b
    dlobe_d = (slope_d * fall_d - rise_d * (1.0 - t_dd * t_dd) / (2.0 * d_d)) / c_d
    dlobe_b = (-slope_b * fall_b + rise_b * (1.0 - t_bd * t_bd) / (2.0 * d_b)) / c_b
    kappa = (1.0 - patch + a_d * lobe_d + a_b * lobe_b) / r_b
    dkappa = (-dpatch + a_d * dlobe_d + a_b * dlobe_b) / r_b
    theta = None
    if p.gravity:  # a 1 g term: single precision is ample (angle error ~1e-7 rad) and twice as fast
        f32 = [np.asarray(v, dtype=np.float32) for v in (sigma, a_b, a_d, c_b, c_d, d_b, d_d)]
        theta = _tangent_angle(*f32, w_b, w_d, r_b)
    return kappa, dkappa, patch, theta


def _lobe_lengths(fx_over_fz: Array, p: LinerParams) -> tuple[Array, Array]:
    """Lobe plateau lengths c (ℓ_b/2 each side), made unequal by Fx.

    Driving raises the belt tension on the entry side (the sidewalls feed the torque in all round,
    the road takes it out in the patch), which stiffens the belt there: a longer, lower entry
    transition and a shorter, sharper exit one. Braking the other way round.

    A static ``lobe_asymmetry`` (a liner whose two transitions differ whatever the torque) shortens
    the entry lobe and lengthens the exit one: a taller, sharper entry lobe, so the two edges'
    steps (and the B and D peaks) differ in height.
    """
    c = 0.5 * p.bending_length_m
    k = np.full_like(fx_over_fz, -float(p.lobe_asymmetry))
    if p.fx_asymmetry:
        k = k + p.fx_asymmetry_gain * fx_over_fz
    k = np.clip(k, -0.6, 0.6)
    return c * (1.0 + k), c * (1.0 - k)


def _shear_strain_slope(
    fx_over_fz: Array, patch: Array, patch_length: Array, r_b: float, p: LinerParams
) -> Array:
    """dε_shear/dσ: the liner strain falls by ``fx_shear_strain·Fx/Fz`` across the patch.

    The belt tension drops by Fx through the patch (the road takes the drive force out there) and
    rises back evenly around the free span (the sidewalls put it in), so the strain is periodic
    and continuous: a constant negative slope in the patch under driving, a tiny positive one
    elsewhere.
    """
    swing = p.fx_shear_strain * fx_over_fz
    free = 2.0 * math.pi * r_b - patch_length
    return swing * (1.0 / free - patch * (1.0 / free + 1.0 / patch_length))


def _tangent_angle(
    sigma: Array,
    a_b: Array,
    a_d: Array,
    c_b: Array,
    c_d: Array,
    d_b: Array,
    d_d: Array,
    w_b: float,
    w_d: float,
    r_b: float,
) -> Array:
    """θ(σ) = ∫₀^σ κ: the liner's tangent angle from the bottom, in closed form (for gravity).

    Integrated with each lobe written as the difference of its two steps, S(u/w) − S((u − c)/d),
    which has a closed antiderivative and differs from the product form only by a tail of weight
    ≈ e^(−2c/d) inside the patch: an angle error below 10⁻³ rad, i.e. below 1 mg of gravity.
    """
    int_t_d = -_log_cosh(sigma - a_d, w_d) + _log_cosh(a_d, w_d)
    int_t_b = _log_cosh(sigma + a_b, w_b) - _log_cosh(a_b, w_b)
    int_t_dd = _log_cosh(sigma - a_d - c_d, d_d) - _log_cosh(a_d + c_d, d_d)
    int_t_bd = -(_log_cosh(sigma + a_b + c_b, d_b) - _log_cosh(a_b + c_b, d_b))
    int_patch = 0.5 * (int_t_d + int_t_b)
    int_lobe_d = -(int_t_d + int_t_dd) / (2.0 * c_d)
    int_lobe_b = -(int_t_b + int_t_bd) / (2.0 * c_b)
    return (sigma - int_patch + a_d * int_lobe_d + a_b * int_lobe_b) / r_b


def _lateral_curvature(
    sigma: Array,
    fz: Array,
    fy: Array,
    slip_deg: Array,
    a_b: Array,
    a_d: Array,
    patch: Array,
    r_b: float,
    tire: TireParams,
    p: LinerParams,
) -> Array:
    """y''(σ) of a string-type lateral belt deflection carrying Fy.

    String picture (physics.md §2.4): in the adhesion zone the belt follows a straight line; ahead
    of the leading edge and behind the trailing edge the free string decays with the length
    σ_s = σ_y − a (σ_y = K_yα/C_y, the MF relaxation length, includes the half patch), and the
    trailing edge is a kink. The line's slope α_e = y_m/σ_y is set so that the mean deflection over
    the patch is y_m = Fy/C_y: α_e ≈ α at small slip and lags it as the tire saturates. The free
    span is solved on the closed ring (sinh form), so y'' is continuous through ψ = ±π. The kink
    is smoothed over the belt's bending length plus part of the brush sliding zone (which grows
    with slip), since the liner follows the belt, not the tread.
    """
    length = a_b + a_d
    half = 0.5 * length
    c_y = tire.effective_lateral_stiffness_n_per_m
    k_alpha = tire_model.cornering_stiffness_n_per_rad(fz, tire)
    s = np.maximum(k_alpha / c_y - half, p.min_string_length_m)
    slope = fy / c_y / (s + half)
    y_lead, y_trail = s * slope, (s + length) * slope

    # Free span from D (x = 0) round to B (x = free): y = [y_D·sinh((free − x)/s) + y_B·sinh(x/s)]
    # / sinh(free/s), and y'' = y/s². With q = e^(−free/s) and e = e^(−x/s) the two sinh ratios
    # are e·(1 − (q/e)²)/(1 − q²) and (q/e)·(1 − e²)/(1 − q²): two exponentials per sample.
    ring = 2.0 * math.pi * r_b
    free = ring - length
    x = sigma - a_d
    x = np.clip(np.where(x < 0.0, x + ring, x), 0.0, free)  # ψ in [−π, π): one wrap at most
    q = np.exp(-free / s)
    e = np.exp(-x / s)
    qe = q / e
    ratio_trail = e * (1.0 - qe * qe)
    ratio_lead = qe * (1.0 - e * e)
    free_curv = (y_trail * ratio_trail + y_lead * ratio_lead) / ((1.0 - q * q) * s * s) * (1.0 - patch)

    grip = tire_model.lateral_friction(fz, tire) * np.maximum(fz, 1e-9)
    theta = np.minimum(k_alpha * np.abs(np.tan(np.radians(slip_deg))) / (3.0 * grip), 1.0)
    width = p.kink_width_m + p.sliding_kink_fraction * length * theta
    jump = -slope - y_trail / s  # slope after D minus slope before it
    z = np.exp(-2.0 * np.abs(sigma - a_d) / width)
    kink = jump / (2.0 * width) * 4.0 * z / (1.0 + z) ** 2  # Δ·sech²(u/width)/(2·width)
    return free_curv + kink
