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

Both keep the weights of the best validation epoch and use torch's fused optimizer kernels
(``fused=True``: one call updates every weight; 5–9 % less time per epoch than the per-tensor
loop). ``max_seconds`` caps training time (the benchmark uses it to run the paper configuration
for a bounded time and extrapolates nothing).
The fitted model stores numpy arrays only; the torch module is rebuilt on demand for prediction.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np

from tirelake.errors import BadInputError
from tirelake.models.base import ForceEstimator, carve_validation, load_torch, torch_threads

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "optimizer": "sgd",
        "learning_rate": 0.001,
        "batch_size": 50,
        "max_epochs": 10000,
        "patience": None,
        "plateau_fraction": None,  # the paper's configuration as written: one run, no restarts
    },
    "default": {
        "optimizer": "adam",
        "learning_rate": 0.01,
        "batch_size": 128,
        "max_epochs": 1000,
        "patience": 30,
    },
}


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

    @classmethod
    def from_preset(cls, preset: str = "default", **overrides: Any) -> RecurrentRegressor:
        if preset not in PRESETS:
            raise BadInputError(f"unknown RNN preset {preset!r}: choose one of {', '.join(PRESETS)}")
        return cls(**{**PRESETS[preset], **overrides})

    @property
    def parallel_safe(self) -> bool:
        return False  # torch's training seeds torch's process-wide generator (fork_rng)

    def _load_framework(self) -> None:
        load_torch()

    def _fit_scaled(
        self, X: np.ndarray, y: np.ndarray, X_val: np.ndarray | None, y_val: np.ndarray | None
    ) -> None:
        if self.cell not in ("gru", "lstm"):
            raise BadInputError(f"unknown recurrent cell {self.cell!r}: choose gru or lstm")
        if self.optimizer not in ("adam", "sgd"):
            raise BadInputError(f"unknown optimizer {self.optimizer!r}: choose adam or sgd")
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
        with torch_threads(self.num_threads):
            for attempt in range(int(self.plateau_retries) + 1):
                best_val = self._train(X, y, X_val, y_val, learning_rate, seed)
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
        """One training from fresh weights; returns the best validation MSE (scaled)."""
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
        best_val, best_epoch, epoch = float("inf"), 0, 0
        val_curve: list[float] = []
        seconds: list[float] = []
        start = time.perf_counter()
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
            val_curve.append(val)
            seconds.append(time.perf_counter() - start)
            if val < best_val:
                best_val, best_epoch = val, epoch
                for k, v in net.state_dict().items():
                    best_state[k].copy_(v)
            elif self.patience is not None and epoch - best_epoch >= self.patience:
                break
            if self.max_seconds is not None and seconds[-1] >= self.max_seconds:
                break
        self.state_ = {k: v.numpy().copy() for k, v in best_state.items()}
        self.best_epoch_ = best_epoch
        self.n_epochs_ = epoch + 1
        self.history_ = {"val_mse_scaled": np.array(val_curve), "seconds": np.array(seconds)}
        self.learning_rate_ = learning_rate
        self._net = None
        return best_val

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
