"""The force models a stream is estimated with: the registered champions, and a fast way to run them.

``model_store.load_models("models:/tire-{force}@champion")`` (the shell: MLflow's store) loads one
fitted estimator per force (``mlflow.sklearn``, skops) and hands each to ``force_model`` here,
which checks it and gives it the axes it was trained on (the training run's ``axes`` param:
ax+az for Fx and Fz, all three for Fy in the paper's set-up). A missing champion, an unreadable
URI or a model whose input size does not match the windows is a ``BadInputError`` that says which
force, which URI and what to do. No MLflow here: the core takes loaded objects.

``ForceModels.predictor()`` is what the streaming estimator calls once per revolution. Why it does
not just call ``predict``: the estimators' ``predict`` validates and scales a batch, which costs
tens of microseconds for one row; the NN's forward pass is three tiny products. The NNs of all
forces run as one block network with their scaling folded in (``fused_nets``: seven numpy calls
per revolution for the three forces); the other estimators are called through ``predict``. The RNN
needs its last revolutions: the predictor keeps the windows of the consecutive usable revolutions
and answers NaN (flagged ``flag_no_estimate``) until it has enough.

Each force also comes with how far to trust it (``online.trust``): its conformal interval and the
domain score of the windows its model read, all forces' scores in one fused step; a model from
an older registry, without ``domain_`` / ``interval_``, answers NaN there and is never out of domain.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tirelake.errors import BadInputError
from tirelake.models.base import ForceEstimator
from tirelake.models.dataset import AXES, PAPER_AXES
from tirelake.models.nn import RpropNetRegressor
from tirelake.online.trust import DomainScores, ForceTrust, Prediction, domain_of, interval_of

DEFAULT_MODEL_URI = "models:/tire-{force}@champion"
AXIS_ROW = {axis: k for k, axis in enumerate(AXES)}


@dataclass
class ForceModel:
    """One force's fitted estimator, the windows it reads, and where it came from."""

    force: str
    estimator: ForceEstimator
    axes: tuple[str, ...]
    uri: str = ""
    run_id: str | None = None
    version: str | None = None
    name: str | None = None  # registered model name

    @property
    def method(self) -> str:
        return type(self.estimator).method or type(self.estimator).__name__

    def check(self, n_points: int) -> None:
        expected = len(self.axes) * n_points
        got = int(getattr(self.estimator, "n_features_in_", expected))
        if got != expected:
            raise BadInputError(
                f"{self.force} model {self.uri or self.method}: it reads {got} inputs, but "
                f"{len(self.axes)} axes ({', '.join(self.axes)}) of {n_points}-point windows are "
                f"{expected}; use the featurize settings (window_deg, step_deg) it was trained with"
            )


def fused_nets(models: Sequence[ForceModel], n_points: int) -> tuple[tuple[str, ...], Callable]:
    """The NNs of several forces as one block network on the (3, n_points) windows, in float64.

    Why: each NN is three tiny products, and one revolution needs three NNs; a numpy call costs
    about a microsecond whatever its size, so the per-revolution cost is the number of calls. Here
    the first layers of all nets are stacked into one matrix over the concatenated ax, ay, az
    windows (zero weight where a net does not read an axis), with each net's min-max scaling folded
    into it (W / span, b − W · x_min / span: in float64 the fold loses nothing), the later layers
    are block-diagonal, the output scaling is folded into the last one and every bias rides on a
    constant 1 at the end of its layer's input: 7 calls for three forces instead of about 60. It
    equals the nets' own ``predict`` (float32) to float32 rounding (tested: within 1e-5 of each
    force's range).
    """
    from scipy.linalg import block_diag

    layers = len(models[0].estimator.weights_) // 2
    width = 3 * n_points
    first_w, first_b, later = [], [], [[] for _ in range(layers - 1)]
    y_span, y_min = [], []
    for model in models:
        est = model.estimator
        scaler = est.scaler_
        w = [np.asarray(a, dtype=np.float64) for a in est.weights_]
        columns = _columns(model.axes, n_points)
        folded = np.zeros((w[0].shape[0], width))
        folded[:, columns] = w[0] / scaler._x_span
        first_w.append(folded)
        first_b.append(w[1][:, 0] - (w[0] / scaler._x_span) @ scaler.x_min)
        for k in range(1, layers):
            later[k - 1].append((w[2 * k], w[2 * k + 1][:, 0]))
        y_span.append(scaler._y_span)
        y_min.append(scaler.y_min)
    w0, b0 = np.vstack(first_w), np.concatenate(first_b)
    rest = [(block_diag(*[m for m, _ in layer]), np.concatenate([b for _, b in layer])) for layer in later]
    scale, offset = np.asarray(y_span), np.asarray(y_min)
    w_out, b_out = rest[-1]  # the output layer, with the nets' output scaling folded in
    rest[-1] = (w_out * scale[:, None], b_out * scale + offset)
    forces = tuple(m.force for m in models)
    from scipy.special import expit

    # Each layer's input lives in a buffer whose last element is 1, its bias the matrix's last
    # column: a layer is one product and one in-place sigmoid (no additions, no allocations but
    # the product's result).
    x_in = np.ones(width + 1)
    x_view = x_in[:width].reshape(3, n_points)
    first = np.hstack([w0, b0[:, None]])
    hidden = []
    for w, b in rest:
        h_in = np.ones(w.shape[1] + 1)
        hidden.append((np.hstack([w, b[:, None]]), h_in, h_in[:-1]))

    def run(windows: np.ndarray) -> np.ndarray:
        x_view[...] = windows  # float32 windows into float64
        h = first @ x_in
        for w, h_in, h_head in hidden:
            expit(h, out=h_head)
            h = w @ h_in
        return h

    return forces, run


@dataclass
class ForceModels:
    """The models of the forces to estimate (a subset of Fx, Fy, Fz)."""

    models: Sequence[ForceModel]
    n_points: int
    _history: dict[str, deque] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        for model in self.models:
            model.check(self.n_points)

    @property
    def forces(self) -> tuple[str, ...]:
        return tuple(m.force for m in self.models)

    def predictor(self, trust: bool = True) -> Callable[[int, np.ndarray, bool], dict[str, float]]:
        """A fresh per-stream predictor: ``(revolution, windows (3, n_points), usable) -> {force: N}``.

        With ``trust`` (the default) the forces come as a ``Prediction`` (a dict) whose ``trust``
        gives per force a ``ForceTrust``: the interval ``lo_n``, ``hi_n`` (estimate ∓ the model's
        conformal half-width; NaN where the estimate is NaN or the model has no ``interval_``), the
        ``domain_score`` of the windows it reads (for the RNN: this revolution's) and
        ``out_of_domain``. ``trust=False`` gives the plain forces (the benchmark's reference).
        """
        nets = [m for m in self.models if type(m.estimator) is RpropNetRegressor]
        depths = {len(m.estimator.weights_) for m in nets}
        fused: tuple[tuple[str, ...], Callable] | None = None
        if nets and len(depths) == 1:
            fused = fused_nets(nets, self.n_points)
        others = [m for m in self.models if fused is None or m.force not in fused[0]]
        runners: list[tuple[str, np.ndarray, Callable[[np.ndarray], float], int | None]] = []
        for model in others:
            rows = np.array([AXIS_ROW[a] for a in model.axes])
            est = model.estimator
            history = int(est.input_shape_[0]) if est.needs_sequences else None
            run = _sequence_runner(est) if history is not None else _row_runner(est)
            runners.append((model.force, rows, run, history))
        sequences: dict[str, deque] = {force: deque(maxlen=h) for force, _, _, h in runners if h}
        last: dict[str, int] = {}

        def forces_of(revolution: int, windows: np.ndarray, usable: bool) -> dict[str, float]:
            out: dict[str, float] = {}
            if fused is not None:
                values = fused[1](windows)
                out = dict(zip(fused[0], values.tolist(), strict=True))
            for force, rows, run, history in runners:
                x = windows[rows].reshape(-1)
                if not np.isfinite(x).all():
                    out[force] = math.nan
                    continue
                try:
                    if history is None:
                        out[force] = run(x)
                        continue
                    seq = sequences[force]
                    if not usable or last.get(force) != revolution - 1:
                        seq.clear()
                    if usable:
                        seq.append(x)
                        last[force] = revolution
                    out[force] = run(np.stack(seq)) if len(seq) == history else math.nan
                except (BadInputError, ValueError, FloatingPointError):
                    out[force] = math.nan  # never an exception that ends the stream
            return out

        return _with_trust(forces_of, self.models, self.n_points) if trust else forces_of

    def predict_windows(self, windows: np.ndarray) -> dict[str, np.ndarray]:
        """Batch predictions for (n, 3, n_points) windows with each estimator's own ``predict`` (tests)."""
        out = {}
        for model in self.models:
            rows = [AXIS_ROW[a] for a in model.axes]
            X = windows[:, rows, :].reshape(windows.shape[0], -1)
            out[model.force] = model.estimator.predict(X)
        return out


def _with_trust(
    forces_of: Callable[[int, np.ndarray, bool], dict[str, float]],
    models: Sequence[ForceModel],
    n_points: int,
) -> Callable[[int, np.ndarray, bool], Prediction]:
    """``forces_of`` with each force's interval and domain check (``online.trust``) added.

    The domain scores of all models with a ``domain_`` run as one fused step on the windows the
    models read; a model without ``domain_`` / ``interval_`` gets NaN there, never out of domain.
    """
    scored = [m for m in models if domain_of(m.estimator) is not None]
    scores = DomainScores([_columns(m.axes, n_points) for m in scored], [m.estimator.domain_ for m in scored])
    slot = {m.force: k for k, m in enumerate(scored)}
    # (force, half-width or None, the adaptive half-width's function or None, threshold, slot of
    # its score; -1: the NaN appended). One width per force (the default) is a constant here.
    checks = []
    for model in models:
        interval, domain = interval_of(model.estimator), domain_of(model.estimator)
        half = float(interval.half_width_n) if interval is not None else None
        grows = (
            interval.half_width_one if interval is not None and getattr(interval, "adaptive", False) else None
        )
        threshold = float(domain.threshold_) if domain is not None else math.inf
        checks.append((model.force, half, grows, threshold, slot.get(model.force, -1)))

    new, isfinite, nan = tuple.__new__, math.isfinite, math.nan  # a NamedTuple without its __new__: 0.2 µs

    def predict(revolution: int, windows: np.ndarray, usable: bool) -> Prediction:
        forces = forces_of(revolution, windows, usable)
        values = scores(windows) if scores.n else []
        values.append(nan)
        trust = {}
        for force, half, grows, threshold, k in checks:
            estimate, score = forces[force], values[k]
            if half is None or not isfinite(estimate):  # no interval: NaN (math.nan, as the forces')
                trust[force] = new(ForceTrust, (nan, nan, score, score > threshold))
            else:
                width = half if grows is None else grows(estimate)
                trust[force] = new(ForceTrust, (estimate - width, estimate + width, score, score > threshold))
        return Prediction(forces, trust)

    return predict


def _columns(axes: Sequence[str], n_points: int) -> np.ndarray:
    """Flat indices into the (3, n_points) windows of the axes a model reads, in its order."""
    return np.concatenate([np.arange(n_points) + AXIS_ROW[a] * n_points for a in axes])


def _row_runner(est: ForceEstimator) -> Callable[[np.ndarray], float]:
    def run(x: np.ndarray) -> float:
        return float(est.predict(x[None, :])[0])

    return run


def _sequence_runner(est: ForceEstimator) -> Callable[[np.ndarray], float]:
    def run(seq: np.ndarray) -> float:
        return float(est.predict(seq[None, :, :])[0])

    return run


def axes_of(
    force: str, estimator: ForceEstimator, params: Mapping[str, Any], n_points: int
) -> tuple[str, ...]:
    """The windows a model reads: the training run's ``axes`` param, else the paper's for its size."""
    logged = params.get("axes")
    if logged:
        axes = tuple(a.strip() for a in str(logged).split(",") if a.strip())
        unknown = [a for a in axes if a not in AXIS_ROW]
        if unknown:
            raise BadInputError(f"{force} model: its training run names unknown axes {unknown}")
        return axes
    n = int(getattr(estimator, "n_features_in_", 0))
    for axes in (PAPER_AXES[force], AXES):
        if n == len(axes) * n_points:
            return tuple(axes)
    raise BadInputError(
        f"{force} model: it reads {n} inputs and names no axes; expected {n_points}-point windows of "
        f"{', '.join(PAPER_AXES[force])}"
    )


def model_uri(template: str, force: str) -> str:
    """``models:/tire-{force}@champion`` → ``models:/tire-fz@champion`` (``{FORCE}`` gives ``Fz``)."""
    return template.replace("{force}", force.lower()).replace("{FORCE}", force)


def force_model(
    force: str,
    estimator: Any,
    params: Mapping[str, Any],
    n_points: int,
    uri: str = "",
    run_id: str | None = None,
    version: str | None = None,
    name: str | None = None,
) -> ForceModel:
    """An estimator someone loaded, as the force model a stream runs: checked, with its axes.

    ``params`` are its training run's (the ``axes`` it names); ``uri``, ``run_id``, ``version`` and
    ``name`` say where it came from. Loading is the shell's (``model_store.load_models``, from MLflow's
    store): the core takes the loaded object and only checks it is a tirelake force estimator.
    """
    if not isinstance(estimator, ForceEstimator):
        raise BadInputError(
            f"{force} model {uri} is a {type(estimator).__name__}, not a tirelake force estimator"
        )
    axes = axes_of(force, estimator, params, n_points)
    return ForceModel(force, estimator, axes, uri, run_id, version, name)


__all__ = [
    "DEFAULT_MODEL_URI",
    "ForceModel",
    "ForceModels",
    "axes_of",
    "force_model",
    "fused_nets",
    "model_uri",
]
