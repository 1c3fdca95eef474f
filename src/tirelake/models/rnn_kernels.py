"""The RNN's numba engine: a GRU's forward pass and back-propagation through time, compiled.

Why: a torch fit of the 10-unit GRU spent ~170 ms per epoch on 4300 sequences for two reasons.
(1) The input projection W_ih·x was recomputed for every (sequence, step), although consecutive
sequences of a run share 9 of their 10 revolutions: 10x the FLOPs needed. (2) Autograd's
per-operation overhead on tiny tensors (10 steps × a dozen ops, forward and backward) was about
4 ms per batch of 128 however small the arithmetic. Here the fit deduplicates the revolutions
(``row_hashes``), a batch lists the distinct revolutions it reads (``batch_rows``), numpy's BLAS
projects only those (P = U·W_ihᵀ, one product), and one kernel call runs the whole recurrence,
the dense and output layers, the loss and the full backward pass for the batch
(``forward_backward``); the gradient of W_ih is then one more product, dPᵀ·U.

Equations and gate order are PyTorch's ([r, z, n] in the rows of ``weight_ih_l0`` and
``weight_hh_l0``), so the weights load into ``torch.nn.GRU`` unchanged::

    r = σ(P_r + b_ir + W_hr h + b_hr)        z = σ(P_z + b_iz + W_hz h + b_hz)
    n = tanh(P_n + b_in + r ⊙ (W_hn h + b_hn))    h' = (1 − z) ⊙ n + z ⊙ h,   h₀ = 0
    out = w_o · σ(W_d h_T + b_d) + b_o            loss = mean((out − y)²)

Float32 arithmetic per sample, float64 accumulation of the weight gradients (each a sum over
batch × steps terms) and of the loss. ``fastmath`` allows reassociation and contraction but
assumes nothing about NaN or inf; ``row_hashes`` is compiled without it so that equal rows hash
equally wherever they lie in memory. Every kernel releases the GIL (``nogil``) and keeps its
scratch in its own allocations, so fits in different Python threads run in parallel and do not
interact. Compiled once per machine (``cache=True``); ``warm_up`` loads them before the fit clock
starts. The tests compare the gradients with torch autograd.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_FAST = {"reassoc", "contract", "nsz", "arcp"}  # vectorised sums; inf stays inf


@njit(cache=True, nogil=True)
def row_hashes(rows: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
    """``out[i] = rows[i] · v`` in float64, in a fixed order (equal rows → equal hashes)."""
    n, f = rows.shape
    for i in range(n):
        acc = 0.0
        for k in range(f):
            acc += np.float64(rows[i, k]) * v[k]
        out[i] = acc


@njit(cache=True, nogil=True)
def batch_rows(
    index: np.ndarray, ids: np.ndarray, mark: np.ndarray, rows: np.ndarray, local: np.ndarray
) -> int:
    """The distinct revolutions the samples ``ids`` read, in first-seen order.

    ``index`` (n, T) maps each sample's steps to rows of the unique revolutions; on return
    ``rows[:k]`` holds the k distinct rows and ``local[s, t]`` the position in ``rows`` of sample
    ``ids[s]``'s step t. ``mark`` (one int per unique revolution, all −1) is scratch and is left
    all −1 again. Returns k.
    """
    steps = index.shape[1]
    k = 0
    for s in range(ids.shape[0]):
        for t in range(steps):
            g = index[ids[s], t]
            m = mark[g]
            if m < 0:
                m = k
                mark[g] = k
                rows[k] = g
                k += 1
            local[s, t] = m
    for j in range(k):
        mark[rows[j]] = -1
    return k


BLOCK = 128  # samples advanced together: the inner loops run over them (vectorised)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _sigmoid(x: np.float32) -> np.float32:
    return np.float32(1.0) / (np.float32(1.0) + np.exp(-x))


@njit(cache=True, nogil=True, fastmath=_FAST)
def _tanh(x: np.float32) -> np.float32:
    """tanh as 2σ(2x) − 1: one ``exp`` (libm's float32 ``tanh`` was 4x slower here)."""
    return np.float32(2.0) / (np.float32(1.0) + np.exp(np.float32(-2.0) * x)) - np.float32(1.0)


@njit(cache=True, nogil=True, fastmath=_FAST)
def _forward_block(
    P: np.ndarray,
    index: np.ndarray,
    s0: int,
    nb: int,
    b_ih: np.ndarray,
    w_hh: np.ndarray,
    b_hh: np.ndarray,
    hs: np.ndarray,
    r: np.ndarray,
    z: np.ndarray,
    nn: np.ndarray,
    hn: np.ndarray,
    pt: np.ndarray,
    a: np.ndarray,
) -> None:
    """The recurrence of samples ``s0 … s0 + nb − 1`` (rows of ``index``), all steps.

    Sample-minor buffers (hs: (T + 1, H, B); r, z, n, hn = W_hn h + b_hn: (T, H, B); scratch pt
    and a: (3H, B)), so every inner loop runs over the block's samples and vectorises; the
    products by W_hh are H × 3H such loops.
    """
    steps = index.shape[1]
    hidden = w_hh.shape[1]
    h3 = 3 * hidden
    one = np.float32(1.0)
    for k in range(hidden):
        for s in range(nb):
            hs[0, k, s] = 0.0
    for t in range(steps):
        for s in range(nb):
            row = index[s0 + s, t]
            for c in range(h3):
                pt[c, s] = P[row, c] + b_ih[c]
        for j in range(h3):
            bj = b_hh[j]
            for s in range(nb):
                a[j, s] = bj
            for k in range(hidden):
                wjk = w_hh[j, k]
                for s in range(nb):
                    a[j, s] += wjk * hs[t, k, s]
        for k in range(hidden):
            for s in range(nb):
                rk = _sigmoid(pt[k, s] + a[k, s])
                zk = _sigmoid(pt[hidden + k, s] + a[hidden + k, s])
                hnk = a[2 * hidden + k, s]
                nk = _tanh(pt[2 * hidden + k, s] + rk * hnk)
                r[t, k, s] = rk
                z[t, k, s] = zk
                nn[t, k, s] = nk
                hn[t, k, s] = hnk
                hs[t + 1, k, s] = (one - zk) * nk + zk * hs[t, k, s]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _dense_block(
    h_last: np.ndarray,
    nb: int,
    w_d: np.ndarray,
    b_d: np.ndarray,
    w_o: np.ndarray,
    b_o: np.ndarray,
    s_d: np.ndarray,
    out: np.ndarray,
) -> None:
    """The logistic dense layer (into ``s_d``, (D, B)) and the linear output (``out``, (B,))."""
    hidden = h_last.shape[0]
    for s in range(nb):
        out[s] = b_o[0]
    for u in range(w_d.shape[0]):
        bu = b_d[u]
        for s in range(nb):
            s_d[u, s] = bu
        for k in range(hidden):
            wuk = w_d[u, k]
            for s in range(nb):
                s_d[u, s] += wuk * h_last[k, s]
        wo = w_o[0, u]
        for s in range(nb):
            sig = _sigmoid(s_d[u, s])
            s_d[u, s] = sig
            out[s] += wo * sig


@njit(cache=True, nogil=True)
def _block_scratch(steps: int, hidden: int, dense: int):
    """One block's forward buffers (``_forward_block``, ``_dense_block``), for both passes:
    states hs (T + 1, H, B); r, z, n, W_hn h + b_hn (T, H, B); pt, a (3H, B); s_d (D, B); out (B,)."""
    f32 = np.float32
    return (
        np.empty((steps + 1, hidden, BLOCK), f32),
        np.empty((steps, hidden, BLOCK), f32),
        np.empty((steps, hidden, BLOCK), f32),
        np.empty((steps, hidden, BLOCK), f32),
        np.empty((steps, hidden, BLOCK), f32),
        np.empty((3 * hidden, BLOCK), f32),
        np.empty((3 * hidden, BLOCK), f32),
        np.empty((dense, BLOCK), f32),
        np.empty(BLOCK, f32),
    )


@njit(cache=True, nogil=True, fastmath=_FAST)
def forward(
    P: np.ndarray,
    index: np.ndarray,
    b_ih: np.ndarray,
    w_hh: np.ndarray,
    b_hh: np.ndarray,
    w_d: np.ndarray,
    b_d: np.ndarray,
    w_o: np.ndarray,
    b_o: np.ndarray,
    out: np.ndarray,
) -> None:
    """The network's output for every sample: ``index`` (n, T) are rows of ``P`` (projections)."""
    n_samples, steps = index.shape
    hs, r, z, nn, hn, pt, a, s_d, o = _block_scratch(steps, w_hh.shape[1], w_d.shape[0])
    for s0 in range(0, n_samples, BLOCK):
        nb = min(BLOCK, n_samples - s0)
        _forward_block(P, index, s0, nb, b_ih, w_hh, b_hh, hs, r, z, nn, hn, pt, a)
        _dense_block(hs[steps], nb, w_d, b_d, w_o, b_o, s_d, o)
        for s in range(nb):
            out[s0 + s] = o[s]


@njit(cache=True, nogil=True, fastmath=_FAST)
def forward_backward(
    P: np.ndarray,
    local: np.ndarray,
    ids: np.ndarray,
    y: np.ndarray,
    n_rows: int,
    b_ih: np.ndarray,
    w_hh: np.ndarray,
    b_hh: np.ndarray,
    w_d: np.ndarray,
    b_d: np.ndarray,
    w_o: np.ndarray,
    b_o: np.ndarray,
    g_p: np.ndarray,
    g_b_ih: np.ndarray,
    g_w_hh: np.ndarray,
    g_b_hh: np.ndarray,
    g_w_d: np.ndarray,
    g_b_d: np.ndarray,
    g_w_o: np.ndarray,
    g_b_o: np.ndarray,
) -> float:
    """A batch's MSE and its gradient with respect to every weight but W_ih, and to P.

    The batch is the samples ``ids`` (targets ``y[ids]``); sample ``ids[s]``'s step t reads row
    ``local[s, t]`` of ``P`` (the first ``n_rows`` rows are used). ``g_p[:n_rows]`` receives
    ∂loss/∂P, summed over every (sample, step) that reads a row, so that ∂loss/∂W_ih = g_pᵀ·U and
    ∂loss/∂b_ih (``g_b_ih``) is its column sum. The other ``g_*`` are overwritten with the
    gradients of the weights of the same names. Back-propagation through time over blocks of
    ``BLOCK`` samples advanced together: a block's forward states (r, z, n, W_hn h + b_hn and
    the T + 1 states h) are kept and read backwards right after.
    """
    n_samples = ids.shape[0]
    steps = local.shape[1]
    hidden = w_hh.shape[1]
    h3 = 3 * hidden
    dense = w_d.shape[0]
    one = np.float32(1.0)
    for j in range(n_rows):
        for c in range(h3):
            g_p[j, c] = 0.0
    acc_w_hh = np.zeros((h3, hidden))
    acc_b_hh = np.zeros(h3)
    acc_w_d = np.zeros((dense, hidden))
    acc_b_d = np.zeros(dense)
    acc_w_o = np.zeros(dense)
    acc_b_o = 0.0
    hs, r, z, nn, hn, pt, a, s_d, o = _block_scratch(steps, hidden, dense)
    da_d, d_out = np.empty((dense, BLOCK), np.float32), np.empty(BLOCK, np.float32)
    dh, dh_prev = np.empty((hidden, BLOCK), np.float32), np.empty((hidden, BLOCK), np.float32)
    gp, gh = np.empty((h3, BLOCK), np.float32), np.empty((h3, BLOCK), np.float32)
    scale = np.float32(2.0 / n_samples)
    loss = 0.0
    for s0 in range(0, n_samples, BLOCK):
        nb = min(BLOCK, n_samples - s0)
        _forward_block(P, local, s0, nb, b_ih, w_hh, b_hh, hs, r, z, nn, hn, pt, a)
        h_last = hs[steps]
        _dense_block(h_last, nb, w_d, b_d, w_o, b_o, s_d, o)
        total = 0.0
        for s in range(nb):
            err = o[s] - y[ids[s0 + s]]
            loss += np.float64(err) * np.float64(err)
            d_out[s] = scale * err
            total += d_out[s]
        acc_b_o += total
        for u in range(dense):
            wo = w_o[0, u]
            total = 0.0
            for s in range(nb):
                total += d_out[s] * s_d[u, s]
                da_d[u, s] = d_out[s] * wo * s_d[u, s] * (one - s_d[u, s])
            acc_w_o[u] += total
            total = 0.0
            for s in range(nb):
                total += da_d[u, s]
            acc_b_d[u] += total
            for k in range(hidden):
                total = 0.0
                for s in range(nb):
                    total += da_d[u, s] * h_last[k, s]
                acc_w_d[u, k] += total
        for k in range(hidden):
            for s in range(nb):
                dh[k, s] = 0.0
            for u in range(dense):
                wuk = w_d[u, k]
                for s in range(nb):
                    dh[k, s] += wuk * da_d[u, s]
        for t in range(steps - 1, -1, -1):
            for k in range(hidden):
                for s in range(nb):
                    dhk = dh[k, s]
                    rk, zk, nk, hnk = r[t, k, s], z[t, k, s], nn[t, k, s], hn[t, k, s]
                    da_n = dhk * (one - zk) * (one - nk * nk)
                    da_z = dhk * (hs[t, k, s] - nk) * zk * (one - zk)
                    da_r = da_n * hnk * rk * (one - rk)
                    gp[k, s] = da_r
                    gp[hidden + k, s] = da_z
                    gp[2 * hidden + k, s] = da_n
                    gh[k, s] = da_r
                    gh[hidden + k, s] = da_z
                    gh[2 * hidden + k, s] = da_n * rk  # ∂ / ∂(W_hn h + b_hn)
                    dh_prev[k, s] = dhk * zk
            for s in range(nb):
                row = local[s0 + s, t]
                for c in range(h3):
                    g_p[row, c] += gp[c, s]
            for j in range(h3):
                total = 0.0
                for s in range(nb):
                    total += gh[j, s]
                acc_b_hh[j] += total
                for k in range(hidden):
                    total = 0.0
                    for s in range(nb):
                        total += gh[j, s] * hs[t, k, s]
                    acc_w_hh[j, k] += total
            for k in range(hidden):
                for s in range(nb):
                    dh[k, s] = dh_prev[k, s]
                for j in range(h3):
                    wjk = w_hh[j, k]
                    for s in range(nb):
                        dh[k, s] += wjk * gh[j, s]
    for c in range(h3):
        total = 0.0
        for j in range(n_rows):
            total += g_p[j, c]
        g_b_ih[c] = total
        g_b_hh[c] = acc_b_hh[c]
        for k in range(hidden):
            g_w_hh[c, k] = acc_w_hh[c, k]
    for u in range(dense):
        g_b_d[u] = acc_b_d[u]
        g_w_o[0, u] = acc_w_o[u]
        for k in range(hidden):
            g_w_d[u, k] = acc_w_d[u, k]
    g_b_o[0] = acc_b_o
    return loss / n_samples


@njit(cache=True, nogil=True, fastmath=_FAST)
def adam_step(
    flat: np.ndarray,
    grad: np.ndarray,
    m: np.ndarray,
    v: np.ndarray,
    lr: float,
    beta1: float,
    beta2: float,
    eps: float,
    step: int,
) -> None:
    """One Adam update in place, torch.optim.Adam's (bias-corrected, no weight decay, no amsgrad)."""
    c1 = 1.0 - beta1**step
    c2_sqrt = np.sqrt(1.0 - beta2**step)
    step_size = np.float32(lr / c1)
    b1, b2 = np.float32(beta1), np.float32(beta2)
    inv_c2, e = np.float32(1.0 / c2_sqrt), np.float32(eps)
    for i in range(flat.shape[0]):
        g = grad[i]
        mi = b1 * m[i] + (np.float32(1.0) - b1) * g
        vi = b2 * v[i] + (np.float32(1.0) - b2) * g * g
        m[i] = mi
        v[i] = vi
        flat[i] -= step_size * mi / (np.sqrt(vi) * inv_c2 + e)


def warm_up() -> None:
    """Load (or, the first time on a machine, compile) every kernel with the fit's own types."""
    f32, i64 = np.float32, np.int64
    rows = np.ones((4, 3), f32)
    row_hashes(rows, np.ones(3), np.empty(4))
    index = np.zeros((4, 2), i64)
    ids = np.arange(4, dtype=i64)
    local = np.empty((4, 2), i64)
    rows8 = np.zeros(8, i64)
    batch_rows(index, ids, np.full(1, -1, i64), rows8, local)
    hidden, dense = 2, 2
    P = np.zeros((1, 3 * hidden), f32)
    weights = (
        np.zeros(3 * hidden, f32),
        np.zeros((3 * hidden, hidden), f32),
        np.zeros(3 * hidden, f32),
        np.zeros((dense, hidden), f32),
        np.zeros(dense, f32),
        np.zeros((1, dense), f32),
        np.zeros(1, f32),
    )
    forward(P, index, *weights, np.empty(4, f32))
    grads = (np.empty_like(P), *(np.empty_like(w) for w in weights))
    forward_backward(P, local, ids, np.zeros(4, f32), 1, *weights, *grads)
    flat = np.zeros(4, f32)
    adam_step(flat, flat.copy(), flat.copy(), flat.copy(), 0.01, 0.9, 0.999, 1e-8, 1)
