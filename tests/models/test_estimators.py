"""Every estimator: learns the force, is deterministic, refuses NaN, saves, and is built by name."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone

from tirelake.errors import BadInputError
from tirelake.models import METHODS, SKOPS_TRUSTED_TYPES, dataset_for, make_estimator, nrms
from tirelake.models.synthetic import SyntheticLayout, synthetic_revolutions

# Small budgets: the point is that each learns, fast, not the best NRMS.
FAST = {
    "nn": {"max_epochs": 1500},
    "rf": {"n_estimators": 30},
    "rnn": {"max_epochs": 150, "batch_size": 32, "patience": 30},  # 40 epochs: a plateau on 4 of 6 seeds
    "gbm": {"max_iter": 100},
    "physics": {},
}


@pytest.fixture(scope="module")
def free_rolling():
    """Free-rolling runs long enough for 10-revolution sequences (18 runs × 20 revolutions)."""
    return synthetic_revolutions(SyntheticLayout(360, 0, 0), seed=11)


def _split(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    order = np.random.default_rng(seed).permutation(n)
    a, b = int(0.7 * n), int(0.85 * n)
    return order[:a], order[a:b], order[b:]


@pytest.fixture(scope="module")
def fitted(free_rolling):
    """Each method fitted once on Fz: (dataset, estimator, test index)."""
    out = {}
    for method in METHODS:
        ds = dataset_for(free_rolling, "Fz", method)
        tr, va, te = _split(len(ds))
        est = make_estimator(method, FAST[method], dataset=ds).fit(ds.X[tr], ds.y[tr], ds.X[va], ds.y[va])
        out[method] = (ds, est, tr, va, te)
    return out


@pytest.mark.parametrize("method", list(METHODS))
def test_learns_far_better_than_the_mean(fitted, method):
    ds, est, tr, _, te = fitted[method]
    baseline = nrms(ds.y[te], np.full(te.size, ds.y[tr].mean()))
    score = nrms(ds.y[te], est.predict(ds.X[te]))
    assert score < 0.25 * baseline, f"{method}: {score:.2f} % vs mean predictor {baseline:.2f} %"
    assert est.fit_seconds_ > 0 and est.n_train_ == tr.size


@pytest.mark.parametrize("method", list(METHODS))
def test_deterministic_given_random_state(fitted, method):
    ds, est, tr, va, te = fitted[method]
    again = clone(est).fit(ds.X[tr], ds.y[tr], ds.X[va], ds.y[va])
    np.testing.assert_array_equal(again.predict(ds.X[te]), est.predict(ds.X[te]))


def test_random_state_matters_for_the_network(fitted):
    ds, est, tr, va, te = fitted["nn"]
    other = clone(est).set_params(random_state=1, max_epochs=50).fit(ds.X[tr], ds.y[tr], ds.X[va], ds.y[va])
    assert not np.array_equal(other.predict(ds.X[te]), est.predict(ds.X[te]))


@pytest.mark.parametrize("method", list(METHODS))
def test_nan_is_refused(fitted, method):
    ds, est, tr, _, _ = fitted[method]
    X = ds.X[tr].copy()
    X[3, ...] = np.nan
    with pytest.raises(BadInputError, match="NaN"):
        clone(est).fit(X, ds.y[tr])
    with pytest.raises(BadInputError, match="NaN"):
        est.predict(X)
    y = ds.y[tr].copy()
    y[0] = np.nan
    with pytest.raises(BadInputError, match="labels"):
        clone(est).fit(ds.X[tr], y)


@pytest.mark.parametrize("method", list(METHODS))
def test_saved_with_skops_and_reloaded(fitted, method):
    import skops.io as sio

    ds, est, _, _, te = fitted[method]
    blob = sio.dumps(est)
    untrusted = sio.get_untrusted_types(data=blob)
    assert set(untrusted) <= set(SKOPS_TRUSTED_TYPES)
    loaded = sio.loads(blob, trusted=SKOPS_TRUSTED_TYPES)
    np.testing.assert_allclose(loaded.predict(ds.X[te]), est.predict(ds.X[te]))


def test_without_validation_split_the_networks_carve_their_own(fitted):
    ds, est, tr, _, te = fitted["nn"]
    own = clone(est).set_params(max_epochs=100).fit(ds.X[tr], ds.y[tr])
    assert own.n_val_ == 0 and len(own.history_["val_mse_scaled"]) == own.n_epochs_
    assert np.isfinite(own.predict(ds.X[te])).all()


def test_nn_keeps_the_best_validation_weights(fitted):
    _, est, *_ = fitted["nn"]
    val = np.array(est.history_["val_mse_scaled"])
    assert est.best_epoch_ == int(np.argmin(val))


@pytest.mark.parametrize("hidden", [(10, 5), (6, 4, 3), (7,)])
def test_manual_backprop_equals_autograd(hidden):
    """Both engines' explicit back-propagation give autograd's MSE gradient (the training columns only).

    Three depths, so that the compiled kernels' chain over the small layers is checked too.
    """
    import torch

    from tirelake.models.nn import ENGINES, RpropNetRegressor, _backward, _forward, _views

    rng = np.random.default_rng(0)
    X, X_val = rng.random((40, 12), dtype=np.float32), rng.random((9, 12), dtype=np.float32)
    y, y_val = rng.random(40, dtype=np.float32), rng.random(9, dtype=np.float32)
    est = RpropNetRegressor(hidden=hidden)
    init = est._init_weights(12)
    shapes = [w.shape for w in init]
    flat = torch.from_numpy(np.concatenate([w.ravel() for w in init])).requires_grad_(True)
    xt = torch.from_numpy(X.T.copy())
    loss = torch.mean((_forward(_views(flat, shapes), xt)[-1] - torch.from_numpy(y)[None]) ** 2)
    loss.backward()
    expected = flat.grad.numpy()
    assert np.abs(expected).max() > 1e-3  # a gradient worth comparing

    manual = torch.zeros_like(flat)
    with torch.no_grad():
        params = _views(flat.detach(), shapes)
        acts = _forward(params, xt)
        _backward(
            params, _views(manual, shapes), acts, torch.from_numpy(X), acts[-1] - torch.from_numpy(y)[None]
        )
    np.testing.assert_allclose(manual.numpy(), expected, rtol=1e-4, atol=1e-7)

    engine = ENGINES["numpy"](init, X, y, X_val, y_val, est)
    train_mse, val_mse = engine.forward()  # over training and validation columns together
    engine.backward()  # from the training columns only
    np.testing.assert_allclose(engine.grad, expected, rtol=1e-4, atol=1e-7)
    assert train_mse == pytest.approx(loss.item(), rel=1e-5)
    with torch.no_grad():
        out = _forward(_views(flat.detach(), shapes), torch.from_numpy(X_val.T.copy()))[-1]
        expected_val = torch.mean((out - torch.from_numpy(y_val)[None]) ** 2).item()
    assert val_mse == pytest.approx(expected_val, rel=1e-5)


def test_rnn_paper_preset_is_the_papers_configuration():
    est = make_estimator("rnn", {"preset": "paper"})
    assert (est.optimizer, est.learning_rate, est.batch_size, est.max_epochs) == ("sgd", 0.001, 50, 10000)
    assert make_estimator("rnn", {"preset": "paper", "max_epochs": 3}).max_epochs == 3


def test_rnn_restarts_a_fit_stalled_on_the_mean_plateau(fitted):
    """A fit that never beats plateau_fraction × var(y_val) starts again, slower; a good one does not."""
    ds, est, tr, va, _ = fitted["rnn"]
    assert est.restarts_ == 0 and est.learning_rate_ == est.learning_rate
    budget = {"max_epochs": 3, "batch_size": 32, "patience": 10, "plateau_retries": 2}
    # a fraction of 0 cannot be beaten: every attempt counts as stalled, the rate drops by 3 each time
    stalled = make_estimator("rnn", {**budget, "plateau_fraction": 0.0}, dataset=ds)
    stalled.fit(ds.X[tr], ds.y[tr], ds.X[va], ds.y[va])
    assert stalled.restarts_ == 2 and stalled.learning_rate_ == pytest.approx(0.01 / 9)
    assert stalled.n_epochs_ == 3  # the history is the last attempt's
    plain = make_estimator("rnn", {**budget, "plateau_fraction": None}, dataset=ds)
    plain.fit(ds.X[tr], ds.y[tr], ds.X[va], ds.y[va])
    assert plain.restarts_ == 0
    assert make_estimator("rnn", {"preset": "paper"}).plateau_fraction is None


def test_factory_converts_yaml_lists_and_refuses_typos():
    assert make_estimator("nn", {"hidden": [10, 5]}).hidden == (10, 5)
    assert make_estimator("rf", {"n_estimators": 150}).n_estimators == 150
    with pytest.raises(BadInputError, match="n_trees"):
        make_estimator("rf", {"n_trees": 150})
    with pytest.raises(BadInputError, match="unknown method 'svm'"):
        make_estimator("svm")


def test_factory_checks_the_dataset_shape(fitted):
    ds_rows = fitted["nn"][0]
    ds_seq = fitted["rnn"][0]
    assert ds_seq.X.ndim == 3 and ds_rows.X.ndim == 2
    with pytest.raises(BadInputError, match="sequences"):
        make_estimator("rnn", dataset=ds_rows)
    assert make_estimator("physics", dataset=ds_rows).axes == ("ax", "az")


def _rprop_problem() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(2)
    X = rng.random((300, 30), dtype=np.float32)
    return X, np.sin(3 * X[:, 0]) + X[:, 1] * X[:, 2]


@pytest.mark.parametrize("variant", ["irprop+", "irprop-"])
def test_numpy_and_torch_engines_follow_the_same_trajectory(variant):
    """The fast numpy engine applies torch.optim.Rprop's update (iRprop−, and iRprop+ built on it)."""
    from tirelake.models.nn import RpropNetRegressor

    X, y = _rprop_problem()
    fits = {
        engine: RpropNetRegressor(max_epochs=60, patience=10**6, tol=0.0, variant=variant, engine=engine).fit(
            X[:240], y[:240], X[240:], y[240:]
        )
        for engine in ("numpy", "torch")
    }
    np.testing.assert_allclose(
        fits["numpy"].history_["val_mse_scaled"], fits["torch"].history_["val_mse_scaled"], rtol=1e-4
    )
    for a, b in zip(fits["numpy"].weights_, fits["torch"].weights_, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    with pytest.raises(BadInputError, match="engine"):
        RpropNetRegressor(engine="cuda", max_epochs=1).fit(X, y)
    with pytest.raises(BadInputError, match="Rprop variant"):
        RpropNetRegressor(variant="rprop", max_epochs=1).fit(X, y)
    with pytest.raises(BadInputError, match="hidden"):
        RpropNetRegressor(hidden=(), max_epochs=1).fit(X, y)


def test_irprop_plus_matches_the_published_rule_weight_by_weight():
    """iRprop+ (Igel & Hüsken 2000) written out per weight on autograd gradients: same training.

    The rule: g·g_prev > 0 grows the step (×1.2, at most 50) and steps against the sign of g;
    g·g_prev < 0 shrinks it (×0.5, at least 1e-6), takes the last step back only if the error
    rose, and forgets g; g·g_prev = 0 steps with the step size unchanged. The backtracking is
    what separates it from iRprop−, so the two variants must part ways on this problem.
    """
    import torch

    from tirelake.models.nn import RpropNetRegressor

    X, y = _rprop_problem()
    epochs = 40
    fits = {
        variant: RpropNetRegressor(max_epochs=epochs, patience=10**6, tol=0.0, variant=variant).fit(
            X[:240], y[:240], X[240:], y[240:]
        )
        for variant in ("irprop+", "irprop-")
    }
    scaler = fits["irprop+"].scaler_
    xs, ys = (torch.from_numpy(a) for a in (scaler.transform_x(X[:240]), scaler.transform_y(y[:240])))
    xv, yv = (torch.from_numpy(a) for a in (scaler.transform_x(X[240:]), scaler.transform_y(y[240:])))

    def mse(w: list[torch.Tensor], x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        h = x.T
        for k in (0, 2):
            h = torch.sigmoid(w[k] @ h + w[k + 1])
        return torch.mean(((w[4] @ h + w[5])[0] - target) ** 2)

    w = [torch.from_numpy(a.copy()) for a in RpropNetRegressor()._init_weights(X.shape[1])]
    n = sum(p.numel() for p in w)
    step, prev_g, last = [0.05] * n, [0.0] * n, [0.0] * n
    prev_loss, val_curve = float("inf"), []
    for _ in range(epochs):
        params = [p.clone().requires_grad_() for p in w]
        loss = mse(params, xs, ys)
        flat_g = torch.cat([g.ravel() for g in torch.autograd.grad(loss, params)]).tolist()
        flat_w = torch.cat([p.ravel() for p in w]).tolist()
        rose = loss.item() > prev_loss
        for i, g in enumerate(flat_g):
            if g * prev_g[i] < 0:
                step[i] = max(step[i] * 0.5, 1e-6)
                last[i] = -last[i] if rose else 0.0
                prev_g[i] = 0.0
            else:
                if g * prev_g[i] > 0:
                    step[i] = min(step[i] * 1.2, 50.0)
                last[i] = -float(np.sign(g)) * step[i]
                prev_g[i] = g
            flat_w[i] += last[i]
        prev_loss = loss.item()
        ends = np.cumsum([p.numel() for p in w])
        w = [torch.tensor(flat_w[e - p.numel() : e]).reshape(p.shape) for e, p in zip(ends, w, strict=True)]
        val_curve.append(float(mse(w, xv, yv)))

    np.testing.assert_allclose(fits["irprop+"].history_["val_mse_scaled"], val_curve, rtol=1e-3)
    minus_curve = fits["irprop-"].history_["val_mse_scaled"]
    assert np.max(np.abs(minus_curve / np.asarray(val_curve) - 1.0)) > 1e-2


def test_the_fit_clock_starts_after_torch_is_loaded():
    """A process's first torch optimizer imports torch._dynamo (seconds): setup, not training.

    In a fresh interpreter, a one-epoch RNN fit on a tiny set takes milliseconds of learning;
    the import lands in ``setup_seconds_``, so it must dwarf ``fit_seconds_`` there.
    """
    import subprocess
    import sys

    script = """
import sys, numpy as np
from tirelake.models.rnn import RecurrentRegressor
assert "torch._dynamo" not in sys.modules
X = np.random.default_rng(0).random((40, 10, 6), dtype=np.float32)
est = RecurrentRegressor(max_epochs=1, engine="torch").fit(X, X[:, -1, 0])
assert "torch._dynamo" in sys.modules
print(est.setup_seconds_, est.fit_seconds_)
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    setup, fit = map(float, out.stdout.split())
    assert setup > 3 * fit, (setup, fit)
