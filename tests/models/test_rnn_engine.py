"""The RNN's numba engine: autograd's gradients, exact deduplication, learning, determinism, threads."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from sklearn.base import clone

from tirelake.errors import BadInputError
from tirelake.models import dataset_for, make_estimator, nrms
from tirelake.models import rnn_kernels as kernels
from tirelake.models.rnn import (
    RecurrentRegressor,
    _build,
    _kernel_order,
    _NumbaTraining,
    dedupe_revolutions,
    input_subspace,
)
from tirelake.models.synthetic import SyntheticLayout, synthetic_revolutions


def _shared_sequences(rng: np.random.Generator, n_revs: int, n: int, steps: int, features: int):
    """Sequences cut from one run of ``n_revs`` revolutions, so consecutive ones share steps."""
    revs = rng.random((n_revs, features), dtype=np.float32)
    starts = np.sort(rng.choice(n_revs - steps + 1, n, replace=False))
    return revs[starts[:, None] + np.arange(steps)[None, :]]


@pytest.mark.parametrize("shared", [True, False])
def test_kernel_gradients_equal_autograd(shared):
    """Loss and every weight's gradient of a batch, numba kernel vs a torch GRU + dense + output.

    With ``shared`` the batch's samples overlap by several revolutions, so ∂loss/∂P of a
    revolution sums over every (sample, step) that reads it.
    """
    import torch

    rng = np.random.default_rng(4)
    steps, features, hidden, dense, n = 10, 7, 10, 5, 24
    if shared:
        X = _shared_sequences(rng, 40, n, steps, features)
    else:
        X = rng.random((n, steps, features), dtype=np.float32)
    y = rng.random(n, dtype=np.float32)
    est = RecurrentRegressor(hidden=hidden, dense=dense, batch_size=n)
    train = _NumbaTraining(est, X, y, X[:3], y[:3])
    assert (train.U.shape[0] < n * steps) == shared
    flat = train._init(np.random.default_rng(0))
    flat += rng.normal(0.0, 0.3, flat.shape).astype(np.float32)  # away from a symmetric start
    w = train._views(flat)
    grad = np.zeros_like(flat)
    g = train._views(grad)

    ids = rng.permutation(n)[:20]  # a batch in any order, not all samples
    k = kernels.batch_rows(train.index, ids, train.mark, train.rows, train.local)
    np.matmul(train.U[train.rows[:k]], w[0].T, out=train.P[:k])  # the engine's projection
    np.testing.assert_allclose(train.P[:k], train.U[train.rows[:k]] @ w[0].T, rtol=1e-5, atol=1e-6)
    loss = kernels.forward_backward(
        train.P, train.local, ids, train.y, k, *_kernel_order(w), train.g_p, *_kernel_order(g)
    )
    np.matmul(train.g_p[:k].T, train.U[train.rows[:k]], out=g[0])
    assert (train.mark == -1).all()

    torch.manual_seed(0)
    net = _build(features, "gru", hidden, dense).double()
    names = [name for name, _, _ in train.layout]
    assert list(net.state_dict()) == names
    assert [tuple(v.shape) for v in net.state_dict().values()] == [a.shape for a in w]
    net.load_state_dict(
        {name: torch.from_numpy(a.astype(np.float64)) for name, a in zip(names, w, strict=True)}
    )
    xt = torch.from_numpy(X[ids].astype(np.float64))
    expected_loss = torch.mean((net(xt) - torch.from_numpy(y[ids].astype(np.float64))) ** 2)
    expected_loss.backward()
    assert loss == pytest.approx(expected_loss.item(), rel=1e-5)
    for name, (_, param), mine in zip(names, net.named_parameters(), g, strict=True):
        expected = param.grad.numpy()
        assert np.abs(expected).max() > 1e-4, name  # a gradient worth comparing
        np.testing.assert_allclose(
            mine, expected, rtol=2e-4, atol=2e-6 * np.abs(expected).max(), err_msg=name
        )

    out = np.empty(n, np.float32)
    P_all = train.U @ w[0].T
    kernels.forward(P_all, train.index, *_kernel_order(w), out)
    with torch.no_grad():
        np.testing.assert_allclose(
            out, net(torch.from_numpy(X.astype(np.float64))).numpy(), rtol=1e-5, atol=1e-6
        )


def test_dedupe_reconstructs_the_input_exactly():
    rng = np.random.default_rng(1)
    X = _shared_sequences(rng, 300, 200, 10, 12)
    X[5, 3] = X[100, 0]  # a repeat far away, not in sequence order
    perm = rng.permutation(200)  # no order assumed
    U, index = dedupe_revolutions(X[perm])
    assert U.shape[0] <= 300 and index.dtype == np.int64
    np.testing.assert_array_equal(U[index], X[perm])
    assert len(np.unique(U, axis=0)) == U.shape[0]  # every row once

    fresh = rng.random((30, 10, 12), dtype=np.float32)  # nothing shared
    U, index = dedupe_revolutions(fresh)
    assert U.shape[0] == 300
    np.testing.assert_array_equal(U[index], fresh)


def test_dedupe_falls_back_to_the_rows_on_a_hash_collision(monkeypatch):
    X = np.random.default_rng(2).random((6, 10, 4), dtype=np.float32)
    monkeypatch.setattr(kernels, "row_hashes", lambda rows, v, out: out.fill(1.0))  # all collide
    U, index = dedupe_revolutions(X)
    assert U.shape[0] == 60
    np.testing.assert_array_equal(U[index], X)


@pytest.fixture(scope="module")
def fz_rnn():
    """Free-rolling Fz sequences (54 runs × 20 revolutions) and a 70 / 15 / 15 split.

    Larger than test_estimators' campaign: on 89 training sequences some seeds (of either engine)
    sit on the mean-predictor plateau for the whole small budget.
    """
    ds = dataset_for(synthetic_revolutions(SyntheticLayout(1080, 0, 0), seed=11), "Fz", "rnn")
    order = np.random.default_rng(0).permutation(len(ds))
    a, b = int(0.7 * len(ds)), int(0.85 * len(ds))
    tr, va, te = (np.sort(i) for i in (order[:a], order[a:b], order[b:]))
    return ds, tr, va, te


BUDGET = {"max_epochs": 60, "batch_size": 32, "patience": 15}


def _fit(ds, tr, va, **params):
    est = make_estimator("rnn", {**BUDGET, **params}, dataset=ds)
    return est.fit(ds.X[tr], ds.y[tr], ds.X[va], ds.y[va])


def test_numba_fit_learns_and_is_deterministic(fz_rnn):
    ds, tr, va, te = fz_rnn
    est = _fit(ds, tr, va)
    assert est.engine == "numba" and est.get_params()["engine"] == "numba"
    val = est.history_["val_mse_scaled"]
    assert len(val) == est.n_epochs_ and est.best_epoch_ == int(np.argmin(val))
    y_val_scaled = est.scaler_.transform_y(ds.y[va])
    assert val.min() < 0.05 * np.var(y_val_scaled)
    baseline = nrms(ds.y[te], np.full(te.size, ds.y[tr].mean()))
    assert nrms(ds.y[te], est.predict(ds.X[te])) < 0.25 * baseline
    assert set(est.state_) == set(_build(ds.X.shape[-1], "gru", 10, 5).state_dict())
    again = clone(est).fit(ds.X[tr], ds.y[tr], ds.X[va], ds.y[va])
    np.testing.assert_array_equal(again.history_["val_mse_scaled"], val)
    np.testing.assert_array_equal(again.predict(ds.X[te]), est.predict(ds.X[te]))
    other = clone(est).set_params(random_state=1).fit(ds.X[tr], ds.y[tr], ds.X[va], ds.y[va])
    assert not np.array_equal(other.history_["val_mse_scaled"], val)


def test_two_fits_in_two_threads_equal_the_sequential_ones(fz_rnn):
    ds, tr, va, _ = fz_rnn
    params = [{"random_state": 0}, {"random_state": 3, "optimizer": "sgd", "learning_rate": 0.1}]
    alone = [_fit(ds, tr, va, **p) for p in params]
    together: list = [None, None]

    def run(i: int) -> None:
        together[i] = _fit(ds, tr, va, **params[i])

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a.history_["val_mse_scaled"], b.history_["val_mse_scaled"])
        for name in a.state_:
            np.testing.assert_array_equal(a.state_[name], b.state_[name])


def test_lstm_needs_the_torch_engine_which_still_works(fz_rnn):
    ds, tr, va, te = fz_rnn
    with pytest.raises(BadInputError, match="engine='torch'"):
        _fit(ds, tr, va, cell="lstm")
    with pytest.raises(BadInputError, match="unknown engine"):
        _fit(ds, tr, va, engine="cuda")
    for cell in ("gru", "lstm"):
        est = _fit(ds, tr, va, cell=cell, engine="torch", max_epochs=30)
        baseline = nrms(ds.y[te], np.full(te.size, ds.y[tr].mean()))
        assert nrms(ds.y[te], est.predict(ds.X[te])) < 0.5 * baseline, cell


def test_the_input_subspace_holds_all_but_tol_of_the_windows_energy():
    rng = np.random.default_rng(5)
    basis = np.linalg.qr(rng.standard_normal((40, 6)))[0]  # windows in a 6-dimensional subspace
    windows = (rng.standard_normal((500, 6)) @ basis.T).astype(np.float32)
    found = input_subspace(windows, 1e-6)
    assert found is not None and found.shape == (40, 6) and found.dtype == np.float32
    np.testing.assert_allclose(found.T @ found, np.eye(6), atol=1e-5)  # orthonormal
    np.testing.assert_allclose(windows @ found @ found.T, windows, atol=1e-4)  # nothing lost
    noisy = windows + 1e-2 * rng.standard_normal(windows.shape).astype(np.float32)
    kept = input_subspace(noisy, 1e-6)
    assert kept is None or kept.shape[1] > 6  # the noise carries more than 1e-6 of the energy
    assert input_subspace(noisy, 1e-3).shape[1] == 6
    assert input_subspace(windows, None) is None and input_subspace(windows[:10], 1e-6) is None


def test_a_fit_in_the_subspace_is_a_plain_gru_over_every_input(fz_rnn):
    """W_ih is learnt in the windows' subspace and saved as a projection of every input: its rows
    lie in the subspace, the rebuilt torch GRU predicts, and the recorded best validation MSE is
    that of the saved model's predictions."""
    ds, tr, va, te = fz_rnn
    est = _fit(ds, tr, va)
    full = _fit(ds, tr, va, subspace_tol=None)
    w = est.state_["rnn.weight_ih_l0"]
    assert w.shape == full.state_["rnn.weight_ih_l0"].shape == (30, ds.X.shape[-1])
    scaled = est.scaler_.transform_x(ds.X[tr]).reshape(-1, ds.X.shape[-1])
    basis = input_subspace(dedupe_revolutions(scaled.reshape(len(tr), -1, ds.X.shape[-1]))[0], 1e-6)
    assert basis is not None and basis.shape[1] < ds.X.shape[-1]
    np.testing.assert_allclose(w @ basis @ basis.T, w, atol=1e-5)
    assert not np.allclose(full.state_["rnn.weight_ih_l0"] @ basis @ basis.T, full.state_["rnn.weight_ih_l0"])
    predicted = est.scaler_.transform_y(est.predict(ds.X[va]))
    best = est.history_["val_mse_scaled"][est.best_epoch_]
    np.testing.assert_allclose(np.mean((predicted - est.scaler_.transform_y(ds.y[va])) ** 2), best, rtol=1e-4)
    baseline = nrms(ds.y[te], np.full(te.size, ds.y[tr].mean()))
    assert nrms(ds.y[te], est.predict(ds.X[te])) < 0.25 * baseline
