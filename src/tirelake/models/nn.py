"""The paper's estimator: a 10-5-1 network of logistic units trained full-batch with Rprop.

Why these choices (Xu et al. 2020, §III-B): Rprop adapts one step size per weight from the *sign*
of the gradient only, so it is insensitive to the learning rate and to the scale of the error, and
on a small full batch it converges in a few thousand epochs without tuning. The network is tiny
(≈1.5 k weights for 142 inputs) so that it runs on an ECU in real time.

What makes it fast here (the paper: 1500 s for Fz on a laptop):

* full batch, float32, one thread (two threads on the 2-core machine were 3–6x *slower*: the
  products are too small to share), explicit back-propagation (the chain rule of a 3-layer
  logistic net is a few lines; building an autograd graph per epoch doubled the fixed cost);
* all weights in one flat vector viewed as the layers' matrices, so the Rprop update is one pass
  over one array;
* the batch stored feature-major (features × samples) so both big products, W₁·Xᵀ forward and
  δ₁·X backward, run in the BLAS's fast layout;
* an epoch is one forward pass over the training and validation columns together (the
  validation error of the weights the last update produced, and the training error the next
  update starts from, are errors of the same weights) and one backward pass and update; the best
  weights are copied only when the validation error improves;
* the small work of an epoch (the 5- and 1-unit layers, their gradients, the errors and the
  Rprop step) in six calls of compiled kernels (``nn_kernels``) instead of about thirty numpy
  calls: what is left is the two big products, which are 0.7 of an epoch on Fy.

Two engines compute the same thing. ``engine="torch"`` updates the weights with
``torch.optim.Rprop``; ``engine="numpy"`` (the default) applies the identical update rule to numpy
arrays, with the big products in numpy's OpenBLAS and the rest in the kernels. On the lab's AMD
EPYC machines torch's MKL runs these (10 × 142) · (142 × n) products 1.5–3x slower than
OpenBLAS and each torch call costs several microseconds more, so the numpy engine trains
1.7–5x faster per epoch (measured on the demo campaign's paper split: Fz 1.75 against 2.94 ms,
Fy 0.88 against 1.70 ms, Fx 0.13 against 0.70 ms). Tests check that both engines follow the
same trajectory from the same initial weights, and both back-propagations against autograd.

Rprop variant (``variant``): iRprop+ by default (Igel & Hüsken 2000). Where a weight's gradient
changes sign, its step halves, its gradient is forgotten for one epoch, and, if the training
error rose, its last step is taken back. R's ``neuralnet``, which the paper's group used,
defaults to Rprop+, which backtracks on every sign change; iRprop+ backtracks only when the
error rose. ``"irprop-"`` is torch's ``torch.optim.Rprop``: it halves the step and skips the
update, and never backtracks. Step bounds 1e-6…50, factors 0.5 / 1.2. On the demo campaign's
paper split, iRprop+ has a validation NRMS of 2.48 % on Fy after 1000 epochs, where iRprop− has
2.63 % after 3000; on Fz it is a little slower in the first thousand epochs (0.58 against 0.56 %)
and ends lower.

Early stopping: an epoch counts as progress when the validation MSE drops by at least ``tol``
(relative, 1 %) below the last progress; training stops ``patience`` (150) epochs after the
last progress, or at ``max_epochs`` (5000), and keeps the weights of the best validation epoch
(the paper stops "on the validation split"). Rprop on this loss has long shallow tails: the
tolerance stops it where further epochs buy hundredths of a percent of NRMS. Over five split
seeds of the demo campaign, against iRprop− stopped at 0.5 % / 300 epochs, the median test
NRMS moved from 0.55 to 0.56 % (Fz), from 2.42 to 2.51 % (Fy) and from 4.98 to 3.65 % (Fx),
in 0.4–0.5x the time. Initial step 0.05 rather than torch's 0.01: over three seeds on the
paper-sized synthetic data it reached the same or lower validation error in fewer epochs.

The fitted model keeps numpy weights only and predicts with numpy (no torch at inference).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from tirelake.errors import BadInputError
from tirelake.models.base import (
    ForceEstimator,
    blas_threads,
    carve_validation,
    load_torch,
    torch_threads,
)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))  # overflow-free logistic


def _views(flat: Any, shapes: list[tuple[int, ...]]) -> list[Any]:
    """The layers' weight matrices and bias columns as views of one flat array (no copies)."""
    out, offset = [], 0
    for shape in shapes:
        size = int(np.prod(shape))
        out.append(flat[offset : offset + size].reshape(shape))
        offset += size
    return out


def _forward(params: list[Any], xt: Any) -> list[Any]:
    """Torch activations of every layer, feature-major (units × samples); the last is the output."""
    import torch

    acts = [xt]
    for k in range(0, len(params) - 2, 2):
        acts.append(torch.sigmoid(torch.addmm(params[k + 1], params[k], acts[-1])))
    acts.append(torch.addmm(params[-1], params[-2], acts[-1]))
    return acts


def _backward(params: list[Any], grads: list[Any], acts: list[Any], x: Any, err: Any) -> None:
    """Write the MSE gradient into ``grads`` (torch) by explicit back-propagation of ``err``."""
    import torch

    delta = err * (2.0 / err.shape[1])
    for k in range(len(params) - 2, -1, -2):
        inp = acts[k // 2]
        if k == 0:
            torch.mm(delta, x, out=grads[0])  # δ₁ @ X, with X sample-major: the fast layout
        else:
            torch.mm(delta, inp.T, out=grads[k])
        torch.sum(delta, dim=1, keepdim=True, out=grads[k + 1])
        if k > 0:
            delta = torch.mm(params[k].T, delta) * inp * (1.0 - inp)


class _TorchEngine:
    """Gradients in torch, the update by ``torch.optim.Rprop`` on the flat parameter.

    Both engines make one forward pass per epoch over the training *and* validation columns
    (``forward``): the validation error of the weights an update produced is computed together
    with the next update's training error, at the same weights, in one product.
    """

    def __init__(
        self,
        init: list[np.ndarray],
        X: np.ndarray,
        y: np.ndarray,
        X_val: np.ndarray,
        y_val: np.ndarray,
        est: Any,
    ):
        import torch

        self.n = X.shape[0]
        self.shapes = [w.shape for w in init]
        self.flat = torch.nn.Parameter(torch.from_numpy(np.concatenate([w.ravel() for w in init])))
        self.flat.grad = torch.zeros_like(self.flat)
        self.params = _views(self.flat.data, self.shapes)
        self.grads = _views(self.flat.grad, self.shapes)
        self.xt = torch.from_numpy(np.ascontiguousarray(np.concatenate([X, X_val]).T))  # W @ Xᵀ
        self.x = torch.from_numpy(np.ascontiguousarray(X))  # sample-major: δ @ X
        self.targets = torch.from_numpy(np.concatenate([y, y_val]).astype(np.float32))[None, :]
        self.opt = torch.optim.Rprop(
            [self.flat],
            lr=est.initial_step,
            etas=tuple(est.etas),
            step_sizes=tuple(est.step_sizes),
            foreach=False,
        )
        self._no_grad = torch.no_grad()
        self._no_grad.__enter__()
        self.backtrack = est.variant == "irprop+"
        self.last_update = torch.zeros_like(self.flat.data)
        self.loss, self.prev_loss = float("inf"), float("inf")

    def forward(self) -> tuple[float, float]:
        import torch

        n = self.n
        self.acts = _forward(self.params, self.xt)
        err = self.acts[-1] - self.targets
        self.err = err[:, :n]
        self.loss = float(torch.mean(self.err**2))
        return self.loss, float(torch.mean(err[:, n:] ** 2))

    def update(self) -> None:
        n = self.n
        _backward(self.params, self.grads, [a[:, :n] for a in self.acts], self.x, self.err)
        if not self.backtrack:
            self.opt.step()
            return
        # iRprop+ around torch's iRprop−: torch skips the flipped weights' step; take theirs back.
        state = self.opt.state.get(self.flat)
        flipped = self.flat.grad * state["prev"] < 0 if state else None
        before = self.flat.data.clone()
        self.opt.step()
        if flipped is not None and self.loss > self.prev_loss:
            self.flat.data[flipped] -= self.last_update[flipped]
        self.last_update = self.flat.data - before
        self.prev_loss = self.loss

    def snapshot(self) -> np.ndarray:
        return self.flat.detach().numpy().copy()

    def close(self) -> None:
        self._no_grad.__exit__(None, None, None)


class _NumpyEngine:
    """The same network and the same Rprop updates on numpy arrays, in preallocated buffers.

    The big products run in OpenBLAS, the logistic in torch, the rest in the compiled kernels of
    ``nn_kernels`` (six calls an epoch in place of about thirty numpy calls).
    """

    def __init__(
        self,
        init: list[np.ndarray],
        X: np.ndarray,
        y: np.ndarray,
        X_val: np.ndarray,
        y_val: np.ndarray,
        est: Any,
    ):
        import torch

        from tirelake.models import nn_kernels

        self.kernels = nn_kernels
        self.sigmoid = torch.sigmoid
        self.n = X.shape[0]
        self.shapes = [w.shape for w in init]
        self.flat = np.concatenate([w.ravel() for w in init]).astype(np.float32)
        self.grad = np.zeros_like(self.flat)
        self.params = _views(self.flat, self.shapes)
        self.grads = _views(self.grad, self.shapes)
        self.xt = np.ascontiguousarray(np.concatenate([X, X_val]).T, dtype=np.float32)  # train, val
        self.x = np.ascontiguousarray(X, dtype=np.float32)
        self.targets = np.concatenate([y, y_val])[None, :].astype(np.float32)
        columns = self.xt.shape[1]
        units = [w.shape[0] for w in init[::2]]
        self.acts = [np.empty((u, columns), np.float32) for u in units]  # the last: the error
        self.deltas = [np.empty((u, columns), np.float32) for u in units[:-1]]  # hidden layers
        # torch's vectorised logistic, in place on the numpy buffers (shared memory, no copies):
        # 3x faster than numpy's tanh, scipy's expit or a compiled scalar exp on these arrays.
        self._t = [torch.from_numpy(a) for a in self.acts[:-1]]
        self.lo, self.hi = (np.float32(v) for v in est.step_sizes)
        self.eta_minus, self.eta_plus = (np.float32(v) for v in est.etas)
        self.step_size = np.full_like(self.flat, est.initial_step)
        self.prev = np.zeros_like(self.flat)
        self.scale = np.float32(2.0 / self.n)
        self.backtrack = est.variant == "irprop+"
        self.last_update = np.zeros_like(self.flat)
        self.loss, self.prev_loss = np.inf, np.inf
        # rprop_step's arguments but the last: buffers updated in place, fixed for the fit
        self.rprop_args = (self.flat, self.grad, self.prev, self.step_size, self.last_update)
        self.rprop_args += (self.eta_minus, self.eta_plus, self.lo, self.hi)

    def forward(self) -> tuple[float, float]:
        kernels, p, acts = self.kernels, self.params, self.acts
        np.matmul(p[0], self.xt, out=acts[0])
        np.add(acts[0], p[1], out=acts[0])
        self.sigmoid(self._t[0], out=self._t[0])
        for k in range(1, len(acts) - 1):
            kernels.dense(p[2 * k], p[2 * k + 1], acts[k - 1], acts[k])
            self.sigmoid(self._t[k], out=self._t[k])
        train, val = kernels.output_error(p[-2], p[-1], acts[-2], self.targets, acts[-1], self.n)
        self.loss = float(train)
        return self.loss, float(val)

    def backward(self) -> None:
        """Write the training MSE gradient at the weights of the last ``forward`` into ``grad``."""
        kernels, n, p, g = self.kernels, self.n, self.params, self.grads
        delta, scale = self.acts[-1], self.scale  # the error; δ = 2 / n · error
        for layer in range(len(self.acts) - 1, 0, -1):
            k = 2 * layer
            below = self.deltas[layer - 1]
            kernels.layer_backward(delta, scale, self.acts[layer - 1], p[k], g[k], g[k + 1], below, n)
            delta, scale = below, np.float32(1.0)
        np.matmul(delta[:, :n], self.x, out=g[0])
        kernels.row_sums(delta, g[1], n)

    def update(self) -> None:
        self.backward()
        # iRprop−, exactly as torch.optim.Rprop; iRprop+ takes flipped weights' last step back
        # when the training error rose.
        take_back = self.backtrack and self.loss > self.prev_loss
        self.kernels.rprop_step(*self.rprop_args, take_back)
        self.prev_loss = self.loss

    def snapshot(self) -> np.ndarray:
        return self.flat.copy()

    def close(self) -> None:
        pass


ENGINES: dict[str, Any] = {"numpy": _NumpyEngine, "torch": _TorchEngine}
VARIANTS = ("irprop+", "irprop-")


class RpropNetRegressor(ForceEstimator):
    """Feed-forward network (logistic hidden units, linear output), MSE loss, full-batch Rprop."""

    method = "nn"
    uses_validation = True

    def __init__(
        self,
        hidden: tuple[int, ...] = (10, 5),
        max_epochs: int = 5000,
        patience: int = 150,
        tol: float = 0.01,
        initial_step: float = 0.05,
        etas: tuple[float, float] = (0.5, 1.2),
        step_sizes: tuple[float, float] = (1e-6, 50.0),
        variant: str = "irprop+",
        engine: str = "numpy",
        validation_fraction: float = 0.15,
        random_state: int | None = 0,
        num_threads: int | None = 1,
    ):
        self.hidden = hidden
        self.max_epochs = max_epochs
        self.patience = patience
        self.tol = tol
        self.initial_step = initial_step
        self.etas = etas
        self.step_sizes = step_sizes
        self.variant = variant
        self.engine = engine
        self.validation_fraction = validation_fraction
        self.random_state = random_state
        self.num_threads = num_threads

    def _load_framework(self) -> None:
        load_torch(optimizers=self.engine == "torch")  # the numpy engine borrows torch's logistic
        if self.engine == "numpy":
            from tirelake.models import nn_kernels

            nn_kernels.warm_up()  # compiled once per machine; loaded from the cache after that

    def _fit_scaled(
        self, X: np.ndarray, y: np.ndarray, X_val: np.ndarray | None, y_val: np.ndarray | None
    ) -> None:
        if X_val is None:
            train, val = carve_validation(X.shape[0], self.validation_fraction, self.random_state)
            X, X_val, y, y_val = X[train], X[val], y[train], y[val]
        with torch_threads(self.num_threads), blas_threads(self.num_threads):
            self._train(X, y, X_val, y_val)

    def _init_weights(self, n_inputs: int) -> list[np.ndarray]:
        """PyTorch's default Linear initialisation (uniform ±1/sqrt(fan_in)), from ``random_state``."""
        rng = np.random.default_rng(self.random_state)
        sizes = [n_inputs, *self.hidden, 1]
        weights = []
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / np.sqrt(fan_in)
            weights.append(rng.uniform(-bound, bound, (fan_out, fan_in)).astype(np.float32))
            weights.append(rng.uniform(-bound, bound, (fan_out, 1)).astype(np.float32))
        return weights

    def _train(self, X: np.ndarray, y: np.ndarray, X_val: np.ndarray, y_val: np.ndarray) -> None:
        if self.engine not in ENGINES:
            raise BadInputError(f"unknown engine {self.engine!r}: choose one of {', '.join(ENGINES)}")
        if self.variant not in VARIANTS:
            choices = ", ".join(VARIANTS)
            raise BadInputError(f"unknown Rprop variant {self.variant!r}: choose one of {choices}")
        if not self.hidden or min(self.hidden) < 1:
            raise BadInputError(f"hidden {self.hidden!r}: give one hidden layer or more, of 1 unit or more")
        init = self._init_weights(X.shape[1])
        engine = ENGINES[self.engine](init, X, y, X_val, y_val, self)
        best = engine.snapshot()
        best_val, best_epoch, epoch = float("inf"), 0, 0
        progress_val, progress_epoch = float("inf"), 0  # last improvement of at least ``tol``
        train_curve = np.empty(self.max_epochs, np.float32)
        val_curve = np.empty(self.max_epochs, np.float32)
        try:
            for epoch in range(self.max_epochs + 1):
                train, val = engine.forward()  # at the weights after ``epoch`` updates
                if epoch:
                    val_curve[epoch - 1] = val
                    if val < best_val:
                        best_val, best_epoch = val, epoch - 1
                        best = engine.snapshot()
                    if val < progress_val * (1.0 - self.tol):
                        progress_val, progress_epoch = val, epoch - 1
                    elif epoch - 1 - progress_epoch >= self.patience:
                        break
                if epoch == self.max_epochs:
                    break
                train_curve[epoch] = train
                engine.update()
        finally:
            engine.close()
        n = epoch
        self.weights_ = [w.copy() for w in _views(best, [w.shape for w in init])]
        self.best_epoch_ = best_epoch
        self.n_epochs_ = n
        self.history_ = {"train_mse_scaled": train_curve[:n].copy(), "val_mse_scaled": val_curve[:n].copy()}

    def _predict_scaled(self, X: np.ndarray) -> np.ndarray:
        h = X.T
        w = self.weights_
        for k in range(0, len(w) - 2, 2):
            h = _sigmoid(w[k] @ h + w[k + 1])
        return (w[-2] @ h + w[-1])[0]
