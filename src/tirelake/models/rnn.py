"""A recurrent estimator over the windows of the last 10 revolutions (the paper's "10 times data").

Cell: a GRU. The paper does not name its recurrent cell; we take the GRU because on sequences
this short (10 steps) it is as accurate as an LSTM with a quarter fewer weights and no separate
cell state, so it is faster on a CPU and simpler to export (a single hidden state to carry in
online estimation); the intelligent-tire side-slip work the paper cites (Graber et al. 2019) also
uses gated recurrent units. Shape as in the paper's "10-5-1": a GRU of 10 units reads one
revolution's concatenated windows per step; its last state goes through 5 logistic units to one
linear output; MSE loss.

Two configurations (``PRESETS``):

* ``paper``: SGD, learning rate 0.001, batch 50, 10 000 epochs (the paper's, which took 6779 s
  for Fz on a laptop);
* ``default``: Adam at 0.01 with batches of 128 and early stopping (patience 30 epochs, best
  weights kept, at most 1000 epochs). Adam's per-weight step sizes need no learning-rate
  schedule on min-max scaled data, and larger batches make each epoch cheaper in Python
  overhead; the benchmark (benchmarks/bench_train.py) shows it reaching the paper
  configuration's validation error in a small fraction of the time (numbers in docs/models.md).

A fit can stall on the mean-predictor plateau: the dense layer's logistic units saturate in the
first epochs at Adam's 0.01 and the validation error stays at the variance of the target until
early stopping ends the fit (seen on 2 of 10 folds of Fy on the demo campaign: 51 % NRMS next to
2.4 %). ``plateau_fraction`` guards against it: a fit whose best validation MSE is not below that
fraction of the validation target's variance (R² under 1 − fraction) is started again from the same
initial weights at a third of the learning rate, at most ``plateau_retries`` times; ``restarts_`` says how
often. A lower rate from the start escapes too, but costs every fit about 3x the epochs.

Both keep the weights of the best validation epoch. ``max_seconds`` caps training time (the
benchmark uses it to run the paper configuration for a bounded time and extrapolates nothing).

Two training engines. ``engine="torch"``: torch's GRU (or LSTM) and autograd, with torch's fused
optimizer kernels (``fused=True``: one call updates every weight; 5–9 % less time per epoch than
the per-tensor loop). ``engine="numba"`` (the default, GRU only): the same network, loss and
optimizers (Adam with torch's defaults, plain SGD) on a flat numpy weight vector, with the
forward pass and back-propagation through time in compiled kernels (``rnn_kernels``). It is
faster because one kernel call per batch replaces the hundreds of small autograd operations
(≈ 4 ms of fixed cost per batch in torch), and the input projections W_ih·x are two one-thread
BLAS products per batch over the batch's distinct revolutions (the fit deduplicates them once:
consecutive sequences of a run share 9 of their 10), and once per epoch over the validation
set's. W_ih is learnt in the subspace the training windows span (``subspace_tol``: all but 1e-6
of their energy, 32–51 of 142–213 directions on the demo campaign; ``input_subspace``) and saved
as a projection of every input: a quarter of the products, and lower NRMS (docs/models.md, "Two
engines"). The torch engine trains W_ih over the whole input space. Batches are single shuffled
samples, as torch's: batches of chunks of consecutive samples would share more projections, but
neighbouring samples are near-copies and such batches cost accuracy (docs/models.md, "Two
engines"). Weights start from torch's default distributions drawn from
``np.random.default_rng(random_state)``; nothing process-wide is set (no global seed, no thread
count), and the kernels release the GIL, so fits in a thread pool run in parallel and each gives
what it gives alone. The weights are stored under torch's names either way.
The fitted model stores numpy arrays only; the torch module is rebuilt on demand for prediction.
"""

from __future__ import annotations

import functools
import time
from typing import Any, ClassVar

import numpy as np

from tirelake.errors import BadInputError
from tirelake.models.base import ForceEstimator, blas_threads, carve_validation, load_torch, torch_threads

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "optimizer": "sgd",
        "learning_rate": 0.001,
        "batch_size": 50,
        "max_epochs": 10000,
        "patience": None,
        "plateau_fraction": None,  # the paper's configuration as written: one run, no restarts,
        "subspace_tol": None,  # and W_ih over the whole input space
    },
    "default": {
        "optimizer": "adam",
        "learning_rate": 0.01,
        "batch_size": 128,
        "max_epochs": 1000,
        "patience": 30,
    },
}

ENGINES = ("numba", "torch")


def _build(n_features: int, cell: str, hidden: int, dense: int) -> Any:
    import torch

    class _Net(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            rnn = {"gru": torch.nn.GRU, "lstm": torch.nn.LSTM}[cell]
            self.rnn = rnn(n_features, hidden, batch_first=True)
            self.dense = torch.nn.Linear(hidden, dense)
            self.out = torch.nn.Linear(dense, 1)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            seq, _ = self.rnn(x)
            return self.out(torch.sigmoid(self.dense(seq[:, -1, :])))[:, 0]

    return _Net()


class RecurrentRegressor(ForceEstimator):
    """GRU (or LSTM) over (n, history, features) sequences of windows → the last revolution's force."""

    method = "rnn"
    needs_sequences = True
    uses_validation = True
    presets: ClassVar[dict[str, dict[str, Any]]] = PRESETS

    def __init__(
        self,
        cell: str = "gru",
        hidden: int = 10,
        dense: int = 5,
        optimizer: str = "adam",
        learning_rate: float = 0.01,
        batch_size: int = 128,
        max_epochs: int = 1000,
        patience: int | None = 30,
        max_seconds: float | None = None,
        validation_fraction: float = 0.15,
        random_state: int | None = 0,
        num_threads: int | None = 1,
        plateau_fraction: float | None = 0.5,
        plateau_retries: int = 2,
        engine: str = "numba",
        subspace_tol: float | None = 1e-6,
    ):
        self.cell = cell
        self.hidden = hidden
        self.dense = dense
        self.optimizer = optimizer
        self.learning_rate = learning_rate
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.max_seconds = max_seconds
        self.validation_fraction = validation_fraction
        self.random_state = random_state
        self.num_threads = num_threads
        self.plateau_fraction = plateau_fraction
        self.plateau_retries = plateau_retries
        self.engine = engine
        self.subspace_tol = subspace_tol

    @classmethod
    def from_preset(cls, preset: str = "default", **overrides: Any) -> RecurrentRegressor:
        if preset not in PRESETS:
            raise BadInputError(f"unknown RNN preset {preset!r}: choose one of {', '.join(PRESETS)}")
        return cls(**{**PRESETS[preset], **overrides})

    @property
    def parallel_safe(self) -> bool:
        # torch's training seeds torch's process-wide generator (fork_rng); the numba engine's
        # fit draws from its own numpy generator and sets nothing process-wide
        return self.engine != "torch"

    def _load_framework(self) -> None:
        if self.engine == "numba":
            from tirelake.models import rnn_kernels

            rnn_kernels.warm_up()  # compiled once per machine; loaded from the cache after that
        else:
            load_torch()

    def _check_engine(self) -> None:
        if self.engine not in ENGINES:
            raise BadInputError(f"unknown engine {self.engine!r}: choose one of {', '.join(ENGINES)}")
        if self.engine == "numba" and self.cell != "gru":
            raise BadInputError(
                f"the numba engine trains a GRU only, not cell={self.cell!r}: use engine='torch' for it"
            )

    def _fit_scaled(
        self, X: np.ndarray, y: np.ndarray, X_val: np.ndarray | None, y_val: np.ndarray | None
    ) -> None:
        if self.cell not in ("gru", "lstm"):
            raise BadInputError(f"unknown recurrent cell {self.cell!r}: choose gru or lstm")
        if self.optimizer not in ("adam", "sgd"):
            raise BadInputError(f"unknown optimizer {self.optimizer!r}: choose adam or sgd")
        self._check_engine()
        if X_val is None:
            train, val = carve_validation(X.shape[0], self.validation_fraction, self.random_state)
            X, X_val, y, y_val = X[train], X[val], y[train], y[val]
        assert y_val is not None
        plateau = None
        if self.plateau_fraction is not None and y_val.size > 1:
            plateau = float(self.plateau_fraction) * float(np.var(y_val))
        learning_rate, seed = (
            float(self.learning_rate),
            0 if self.random_state is None else int(self.random_state),
        )
        if self.engine == "numba":
            # The projections are small BLAS products: one thread each (two made them 50–100x
            # slower on the shared machine). Inside a FitPool this changes nothing: the pool has
            # set one thread for the whole process (base.threads_pinned).
            one_fit: Any = _NumbaTraining(self, X, y, X_val, y_val)
            context: Any = blas_threads(self.num_threads)
        else:
            one_fit, context = (
                functools.partial(self._train, X, y, X_val, y_val),
                torch_threads(self.num_threads),
            )
        with context:
            for attempt in range(int(self.plateau_retries) + 1):
                best_val = one_fit(learning_rate, seed)
                self.restarts_ = attempt
                if plateau is None or best_val < plateau:
                    break
                learning_rate /= 3.0

    def _train(
        self,
        X: np.ndarray,
        y: np.ndarray,
        X_val: np.ndarray,
        y_val: np.ndarray,
        learning_rate: float,
        seed: int,
    ) -> float:
        """One torch training from fresh weights; returns the best validation MSE (scaled)."""
        import torch

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = _build(X.shape[-1], self.cell, self.hidden, self.dense)
        gen = torch.Generator().manual_seed(seed)
        xs, ys = torch.from_numpy(X), torch.from_numpy(y)
        xv, yv = torch.from_numpy(X_val), torch.from_numpy(y_val)
        if self.optimizer == "adam":
            opt: torch.optim.Optimizer = torch.optim.Adam(net.parameters(), lr=learning_rate, fused=True)
        else:
            opt = torch.optim.SGD(net.parameters(), lr=learning_rate, fused=True)
        n, bs = xs.shape[0], int(self.batch_size)
        best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        epochs, epoch = _Epochs(self.patience, self.max_seconds), 0
        for epoch in range(self.max_epochs):
            net.train()
            order = torch.randperm(n, generator=gen)
            for lo in range(0, n, bs):
                idx = order[lo : lo + bs]
                opt.zero_grad(set_to_none=True)
                loss = torch.mean((net(xs[idx]) - ys[idx]) ** 2)
                loss.backward()
                opt.step()
            net.eval()
            with torch.no_grad():
                val = float(torch.mean((net(xv) - yv) ** 2))
            if epochs.improved(epoch, val):
                for k, v in net.state_dict().items():
                    best_state[k].copy_(v)
            elif epochs.out_of_patience(epoch):
                break
            if epochs.out_of_time():
                break
        state = {k: v.numpy().copy() for k, v in best_state.items()}
        return epochs.finish(self, state, epoch + 1, learning_rate)

    def _module(self) -> Any:
        """The torch module for prediction, rebuilt from the numpy weights once and cached."""
        import torch

        if getattr(self, "_net", None) is None:
            net = _build(self.input_shape_[-1], self.cell, self.hidden, self.dense)
            net.load_state_dict({k: torch.from_numpy(v) for k, v in self.state_.items()})
            net.eval()
            self._net = net
        return self._net

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state.pop("_net", None)  # pickles and skops files hold numpy weights, never a torch object
        return state

    def _predict_scaled(self, X: np.ndarray) -> np.ndarray:
        import torch

        with torch_threads(self.num_threads), torch.no_grad():
            return self._module()(torch.from_numpy(X)).numpy().astype(np.float64)


class _Epochs:
    """One training attempt's epochs, for both engines: the validation curve, the best epoch, and
    when to stop (``patience`` epochs without improvement, or ``max_seconds``)."""

    def __init__(self, patience: int | None, max_seconds: float | None) -> None:
        self.patience, self.max_seconds = patience, max_seconds
        self.best_val, self.best_epoch = float("inf"), 0
        self.curve: list[float] = []
        self.seconds: list[float] = []
        self.start = time.perf_counter()

    def improved(self, epoch: int, val: float) -> bool:
        """Record the epoch's validation MSE; True when it is the best so far (keep the weights)."""
        self.curve.append(val)
        self.seconds.append(time.perf_counter() - self.start)
        if val < self.best_val:
            self.best_val, self.best_epoch = val, epoch
            return True
        return False

    def out_of_patience(self, epoch: int) -> bool:
        return self.patience is not None and epoch - self.best_epoch >= self.patience

    def out_of_time(self) -> bool:
        return self.max_seconds is not None and self.seconds[-1] >= self.max_seconds

    def finish(
        self, est: RecurrentRegressor, state: dict[str, np.ndarray], n_epochs: int, lr: float
    ) -> float:
        """Give the estimator the best weights and the attempt's record; return the best MSE."""
        est.state_ = state
        est.best_epoch_ = self.best_epoch
        est.n_epochs_ = n_epochs
        est.history_ = {"val_mse_scaled": np.array(self.curve), "seconds": np.array(self.seconds)}
        est.learning_rate_ = lr
        est._net = None
        return self.best_val


def dedupe_revolutions(X: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The distinct revolutions ``U`` (n_u, F) of sequences ``X`` (n, T, F), and ``index`` (n, T).

    ``U[index]`` is ``X`` exactly. Why: consecutive sequences of a run share 9 of their 10
    revolutions, so the input projection of a revolution need be computed once, not 10 times.
    Nothing is assumed about the order of ``X``: each row is hashed (its dot product with a fixed
    random vector, in float64), equal hashes are taken as equal rows, and the result is checked
    element by element; should two different rows ever share a hash, the rows are returned as they
    are (no deduplication, still exact).
    """
    from tirelake.models import rnn_kernels

    n, steps, features = X.shape
    rows = np.ascontiguousarray(X.reshape(n * steps, features), dtype=np.float32)
    hashes = np.empty(rows.shape[0])
    rnn_kernels.row_hashes(rows, np.random.default_rng(seed).standard_normal(features), hashes)
    _, first, inverse = np.unique(hashes, return_index=True, return_inverse=True)
    unique = rows[first]
    if np.array_equal(unique[inverse], rows):
        return unique, inverse.reshape(n, steps).astype(np.int64)
    return rows, np.arange(n * steps, dtype=np.int64).reshape(n, steps)


def input_subspace(U: np.ndarray, tol: float | None) -> np.ndarray | None:
    """An orthonormal basis (F, k) of the subspace holding all but ``tol`` of the energy (sum of
    squares) of the distinct revolutions ``U`` (n_u, F); None when it is the whole space.

    Why: the input projection W_ih·x is most of a batch's cost (three products over the batch's
    ~900 distinct revolutions of 142–213 window samples each), and the windows are smooth (a
    400 Hz low-pass at 0.5° steps): on the demo campaign all but 1e-6 of their energy lies in
    32 (Fx, Fz: 142 samples) and 51 (Fy: 213) directions. Learning W_ih as W'·basisᵀ there costs
    a quarter of the products; the model is still a GRU over every sample, W_ih = W'·basisᵀ.
    """
    if tol is None or tol <= 0 or U.shape[0] < U.shape[1]:
        return None
    gram = U.astype(np.float64).T @ U.astype(np.float64)
    values, vectors = np.linalg.eigh(gram)  # ascending
    values, vectors = values[::-1].clip(min=0.0), vectors[:, ::-1]
    energy = np.cumsum(values) / max(float(values.sum()), np.finfo(float).tiny)
    k = int(np.searchsorted(energy, 1.0 - float(tol))) + 1
    if k >= U.shape[1]:
        return None
    return np.ascontiguousarray(vectors[:, :k], dtype=np.float32)


def _kernel_order(w: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """The weights after W_ih in the kernels' order: b_ih, W_hh, b_hh, W_d, b_d, w_o, b_o."""
    return (w[2], w[1], *w[3:])


class _NumbaTraining:
    """The numba engine for one fit: the deduplicated data and buffers; one call per attempt.

    Per batch: the batch's distinct revolutions (``batch_rows``), their projections
    P = U_b·W_ihᵀ in numpy's BLAS, one kernel call for the recurrence, the loss and every gradient
    but W_ih's (``forward_backward``), W_ih's as dPᵀ·U_b in BLAS, and the optimizer's step on the
    flat weight vector. Batches are cut from a shuffle of single samples (``_order``).
    """

    def __init__(
        self, est: RecurrentRegressor, X: np.ndarray, y: np.ndarray, X_val: np.ndarray, y_val: np.ndarray
    ) -> None:
        self.est = est
        self.U, self.index = dedupe_revolutions(X)
        self.U_val, self.index_val = dedupe_revolutions(X_val)
        self.y = np.ascontiguousarray(y, dtype=np.float32)
        self.y_val = np.asarray(y_val, dtype=np.float64)
        self.inputs, steps = X.shape[-1], X.shape[1]
        self.basis = input_subspace(self.U, est.subspace_tol)
        if self.basis is not None:  # the windows in the basis of the subspace they span
            self.U = np.ascontiguousarray(self.U @ self.basis)
            self.U_val = np.ascontiguousarray(self.U_val @ self.basis)
        features = self.U.shape[1]
        hidden, dense = int(est.hidden), int(est.dense)
        h3 = 3 * hidden
        self.layout = [  # torch's state_dict names, shapes and default uniform bounds, in order
            ("rnn.weight_ih_l0", (h3, features), hidden),
            ("rnn.weight_hh_l0", (h3, hidden), hidden),
            ("rnn.bias_ih_l0", (h3,), hidden),
            ("rnn.bias_hh_l0", (h3,), hidden),
            ("dense.weight", (dense, hidden), hidden),
            ("dense.bias", (dense,), hidden),
            ("out.weight", (1, dense), dense),
            ("out.bias", (1,), dense),
        ]
        self.size = sum(int(np.prod(shape)) for _, shape, _ in self.layout)
        bs = max(1, int(est.batch_size))
        self.batch_size = bs
        self.mark = np.full(self.U.shape[0], -1, dtype=np.int64)
        self.rows = np.empty(bs * steps, dtype=np.int64)
        self.local = np.empty((bs, steps), dtype=np.int64)
        self.P = np.empty((bs * steps, h3), dtype=np.float32)
        self.g_p = np.empty_like(self.P)
        self.P_val = np.empty((self.U_val.shape[0], h3), dtype=np.float32)
        self.out_val = np.empty(self.index_val.shape[0], dtype=np.float32)

    def _views(self, flat: np.ndarray) -> list[np.ndarray]:
        out, offset = [], 0
        for _, shape, _ in self.layout:
            size = int(np.prod(shape))
            out.append(flat[offset : offset + size].reshape(shape))
            offset += size
        return out

    def _init(self, rng: np.random.Generator) -> np.ndarray:
        """torch's defaults: GRU and Linear weights and biases uniform in ±1/sqrt(fan_in or hidden);
        W_ih drawn over every input, then taken into the subspace (W_ih·basis) when there is one."""
        parts = []
        for i, (_, shape, bound) in enumerate(self.layout):
            drawn = (shape[0], self.inputs) if i == 0 else shape
            part = rng.uniform(-1.0 / np.sqrt(bound), 1.0 / np.sqrt(bound), drawn).astype(np.float32)
            if i == 0 and self.basis is not None:
                part = part @ self.basis
            parts.append(part.ravel())
        return np.concatenate(parts)

    def _order(self, rng: np.random.Generator) -> np.ndarray:
        """An epoch's order of samples: a plain shuffle.

        Not chunks of consecutive samples, although a batch of 8 chunks of 16 would share its
        projections (8 × 25 distinct revolutions instead of 1280): neighbouring samples are
        near-copies, so such a batch holds about 8 operating points. Measured on the demo's
        10-fold CV: Fy NRMS 4.9 / 6.6 / 8.6 % (min / mean / max) with chunks of 16 against
        2.4 / 2.75 / 3.2 % with single samples (torch's engine: 1.9 / 2.7 / 3.5 %).
        """
        return rng.permutation(self.index.shape[0])

    def _validation_mse(self, w: list[np.ndarray]) -> float:
        from tirelake.models import rnn_kernels

        np.matmul(self.U_val, w[0].T, out=self.P_val)
        rnn_kernels.forward(self.P_val, self.index_val, *_kernel_order(w), self.out_val)
        return float(np.mean((self.out_val - self.y_val) ** 2))

    def __call__(self, learning_rate: float, seed: int) -> float:
        """One training from fresh weights; returns the best validation MSE (scaled)."""
        from tirelake.models import rnn_kernels

        est = self.est
        rng = np.random.default_rng(seed)
        flat = self._init(rng)
        grad = np.zeros_like(flat)
        w, g = self._views(flat), self._views(grad)
        kw, kg = _kernel_order(w), _kernel_order(g)
        adam = est.optimizer == "adam"
        m, v = np.zeros_like(flat), np.zeros_like(flat)
        step = 0
        U, index, y, bs = self.U, self.index, self.y, self.batch_size
        best = flat.copy()
        epochs, epoch = _Epochs(est.patience, est.max_seconds), 0
        for epoch in range(est.max_epochs):
            order = self._order(rng)
            for lo in range(0, order.shape[0], bs):
                ids = order[lo : lo + bs]
                k = rnn_kernels.batch_rows(index, ids, self.mark, self.rows, self.local)
                U_b = np.take(U, self.rows[:k], axis=0)  # the batch's distinct revolutions
                np.matmul(U_b, w[0].T, out=self.P[:k])
                rnn_kernels.forward_backward(self.P, self.local, ids, y, k, *kw, self.g_p, *kg)
                np.matmul(self.g_p[:k].T, U_b, out=g[0])
                step += 1
                if adam:
                    rnn_kernels.adam_step(flat, grad, m, v, learning_rate, 0.9, 0.999, 1e-8, step)
                else:
                    flat -= np.float32(learning_rate) * grad
            if epochs.improved(epoch, self._validation_mse(w)):
                np.copyto(best, flat)
            elif epochs.out_of_patience(epoch):
                break
            if epochs.out_of_time():
                break
        state = {name: a.copy() for (name, _, _), a in zip(self.layout, self._views(best), strict=True)}
        if self.basis is not None:  # back to a projection of every input: the model is a plain GRU
            state["rnn.weight_ih_l0"] = np.ascontiguousarray(state["rnn.weight_ih_l0"] @ self.basis.T)
        return epochs.finish(est, state, epoch + 1, learning_rate)
