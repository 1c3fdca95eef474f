"""The NN epoch's small work, compiled with numba: the small layers, their gradients, the Rprop step.

Why: in the paper's 10-5-1 network the two big products (the first layer, forward and backward)
run in OpenBLAS and are most of an epoch's arithmetic; everything else is about thirty numpy
calls per epoch on arrays of a few thousand numbers, each paying numpy's fixed cost of a few µs.
On Fy's paper split (1830 training revolutions, 213 inputs) that was 0.49 of 1.12 ms per epoch;
on Fx (251 revolutions) most of the epoch. Here it is six calls.

What stays outside: the big products (OpenBLAS is faster than a loop) and the logistic of the
hidden layers (torch's vectorised exp; numba's scalar ``exp`` is 3x slower on 10 × n values).

Every array is float32 and C-contiguous, and the kernels take whole buffers and a column count
(``n_train``) rather than slices, so each compiles to one signature. Reductions accumulate in
float64. ``fastmath`` allows reassociation (vectorised sums) but assumes nothing about NaN or
inf. Compiled once per machine (``cache=True``, the machine code kept beside this file or in
``NUMBA_CACHE_DIR``); ``warm_up`` loads or compiles them before the fit clock starts. The tests
compare them with autograd and with torch's Rprop.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_FAST = {"reassoc", "contract", "nsz", "arcp"}  # vectorised sums; inf stays inf


@njit(cache=True, nogil=True, fastmath=_FAST)
def dense(w: np.ndarray, b: np.ndarray, h: np.ndarray, out: np.ndarray) -> None:
    """``out = w @ h + b`` (units × samples) for a small layer; its logistic is torch's, in place."""
    units, inputs = w.shape
    n = h.shape[1]
    for u in range(units):
        for j in range(n):
            out[u, j] = b[u, 0]
        for k in range(inputs):
            wk = w[u, k]
            for j in range(n):
                out[u, j] += wk * h[k, j]


@njit(cache=True, nogil=True, fastmath=_FAST)
def output_error(
    w: np.ndarray, b: np.ndarray, h: np.ndarray, targets: np.ndarray, err: np.ndarray, n_train: int
) -> tuple[float, float]:
    """The one-unit linear output minus its target, into ``err`` (1 × samples).

    Returns the mean squared error of the first ``n_train`` columns (the training revolutions) and
    of the rest (the validation revolutions).
    """
    inputs, n = h.shape
    for j in range(n):
        err[0, j] = b[0, 0] - targets[0, j]
    for k in range(inputs):
        wk = w[0, k]
        for j in range(n):
            err[0, j] += wk * h[k, j]
    train = 0.0
    for j in range(n_train):
        train += np.float64(err[0, j]) ** 2
    val = 0.0
    for j in range(n_train, n):
        val += np.float64(err[0, j]) ** 2
    return train / max(n_train, 1), val / max(n - n_train, 1)


@njit(cache=True, nogil=True, fastmath=_FAST)
def layer_backward(
    delta: np.ndarray,
    scale: float,
    inp: np.ndarray,
    w: np.ndarray,
    gw: np.ndarray,
    gb: np.ndarray,
    delta_in: np.ndarray,
    n_train: int,
) -> None:
    """One small layer's gradient from its error signal, over the first ``n_train`` columns.

    With δ = ``scale`` · ``delta``: ``gw = δ · inpᵀ``, ``gb = Σ δ`` (per unit), and the error
    signal of the layer below, ``delta_in = (wᵀ δ) ⊙ inp ⊙ (1 − inp)`` (a logistic layer).
    """
    units, inputs = w.shape
    for u in range(units):
        total = 0.0
        for j in range(n_train):
            total += delta[u, j]
        gb[u, 0] = scale * total
        for k in range(inputs):
            acc = 0.0
            for j in range(n_train):
                acc += delta[u, j] * inp[k, j]
            gw[u, k] = scale * acc
    for k in range(inputs):
        for j in range(n_train):
            delta_in[k, j] = 0.0
        for u in range(units):
            wuk = scale * w[u, k]
            for j in range(n_train):
                delta_in[k, j] += wuk * delta[u, j]
        for j in range(n_train):
            a = inp[k, j]
            delta_in[k, j] *= a * (1.0 - a)


@njit(cache=True, nogil=True, fastmath=_FAST)
def row_sums(delta: np.ndarray, out: np.ndarray, n_train: int) -> None:
    """``out[u] = Σ_j delta[u, j]`` over the first ``n_train`` columns (the first layer's bias)."""
    for u in range(delta.shape[0]):
        total = 0.0
        for j in range(n_train):
            total += delta[u, j]
        out[u, 0] = total


@njit(cache=True, nogil=True)
def rprop_step(
    flat: np.ndarray,
    grad: np.ndarray,
    prev: np.ndarray,
    step_size: np.ndarray,
    last_update: np.ndarray,
    eta_minus: float,
    eta_plus: float,
    lo: float,
    hi: float,
    take_back: bool,
) -> None:
    """One Rprop update of every weight, in place: torch.optim.Rprop's iRprop−, or iRprop+.

    Per weight: g·g_prev > 0 grows the step (× ``eta_plus``), < 0 shrinks it (× ``eta_minus``)
    and forgets g; the step is clipped to [``lo``, ``hi``] and taken against the sign of g. With
    ``take_back`` (iRprop+ after the training error rose) a weight whose gradient flipped takes its
    last update back instead. ``last_update`` keeps each weight's update for the next epoch.
    """
    for i in range(flat.shape[0]):
        g = grad[i]
        s = g * prev[i]
        size = step_size[i]
        if s > 0.0:
            size *= eta_plus
        elif s < 0.0:
            size *= eta_minus
            g = np.float32(0.0)
        size = min(max(size, lo), hi)
        step_size[i] = size
        if s < 0.0 and take_back:
            update = -last_update[i]
        elif g > 0.0:
            update = -size
        elif g < 0.0:
            update = size
        else:
            update = np.float32(0.0)
        last_update[i] = update
        flat[i] += update
        prev[i] = g


def warm_up() -> None:
    """Load (or, the first time on a machine, compile) every kernel with the fit's own types."""
    f32 = np.float32
    w, b = np.ones((2, 3), f32), np.ones((2, 1), f32)
    h, out = np.ones((3, 4), f32), np.empty((2, 4), f32)
    dense(w, b, h, out)
    err = np.empty((1, 4), f32)
    output_error(np.ones((1, 3), f32), np.ones((1, 1), f32), h, np.ones((1, 4), f32), err, 2)
    delta_in = np.empty((3, 4), f32)
    layer_backward(out, f32(1.0), h, w, np.empty((2, 3), f32), np.empty((2, 1), f32), delta_in, 2)
    row_sums(out, np.empty((2, 1), f32), 2)
    flat = np.zeros(4, f32)
    rates = (f32(0.5), f32(1.2), f32(1e-6), f32(50.0))
    rprop_step(flat, flat.copy(), flat.copy(), flat.copy(), flat.copy(), *rates, False)
