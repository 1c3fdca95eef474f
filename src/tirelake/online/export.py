"""Force models to ONNX for an embedded target: raw windows in, newtons out, checked against the original.

Why ONNX: an ECU or a tire-side microcontroller runs a C runtime (onnxruntime, or a code generator
fed by the ONNX file), not Python. Why the min-max scaling is in the graph: the embedded side then
feeds the raw angle windows in g, exactly what the streaming estimator computes, and cannot apply
the wrong scaler. The graph computes in float32 (what such targets have):

    windows [N, F] (g) → (x − x_min) / span → Gemm → Sigmoid → … → Gemm → × y_span + y_min → force_n [N, 1]

``F`` is the concatenation of the model's axes (``metadata_props``: ``axes``, ``n_points``,
``force``, ``units``), 142 values for ax+az over the paper's 71-point windows.

A model that knows how far to trust it (``domain_`` and ``interval_``, the registered ones) gets
four more outputs computed in the graph, so the embedded side needs nothing beside the file:

    lo_n, hi_n [N, 1] float32      force_n ∓ the conformal half-width (Sub, Add)
    domain_score [N, 1] float32    (x − c)ᵀ P (x − c) / F, as |(x − c) · Lᵀ|² / F with P = LᵀL
                                   (Sub, MatMul, Mul, ReduceSum, Div); the RNN: x is the last
                                   revolution's window, x[:, −1, :]
    out_of_domain [N, 1] bool      domain_score > the threshold (Greater)

The RNN's are in its wrapped torch module, exported the same way. The factor L, not P itself,
because float32 keeps a sum of squares to ~1e-6 of the score and (x − c)ᵀ P (x − c) as written to
~3e-5. They are checked against ``predict_with_trust``: the score within a relative
``RELATIVE_SCORE_TOLERANCE`` (1e-4), the flags equal except within that of the threshold, the
interval like the force. ``model.json`` lists the outputs with the half-width, confidence,
threshold and number of inputs. A model without them exports the force alone, as before.

What can be exported:

* the NN (``RpropNetRegressor``): built node by node with ``onnx.helper`` (a handful of nodes);
* the RNN (``RecurrentRegressor``): its torch module wrapped with the scaling, through torch's
  TorchScript exporter (the newer one needs ``onnxscript``, which is not installed); the input is
  [N, history, F];
* random forests and gradient boosting: only with ``skl2onnx``, which is not installed — they are
  reported as not exported, not converted by hand;
* the physics baseline: its features (argmax-based patch widths, ridge on ~25 ratios) are not
  worth a graph; not exported.

Every export is checked: onnxruntime on inputs spread over the training range must give the
original ``predict`` within ``TOLERANCE`` of the force's training range (i.e. 1e-5 on the scaled
output), else the export fails. The shell's ``model_store.log_export`` (``export_models``' callback)
puts the file and its description in the model's MLflow run (``onnx/model.onnx``,
``onnx/model.json``) and tags the model version.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tirelake.errors import BadInputError
from tirelake.models.nn import RpropNetRegressor
from tirelake.models.rnn import RecurrentRegressor
from tirelake.online.models import ForceModel, ForceModels
from tirelake.online.trust import domain_of, interval_of

OPSET = 17
TOLERANCE = 1e-5  # largest |onnx − original| as a fraction of the force's training range
INPUT, OUTPUT = "windows", "force_n"
TRUST_OUTPUTS = ("lo_n", "hi_n", "domain_score", "out_of_domain")  # with domain_ and interval_
RELATIVE_SCORE_TOLERANCE = 1e-4  # largest |onnx − model| / model of the domain score


@dataclass
class ExportResult:
    force: str
    method: str
    path: Path | None
    exported: bool
    reason: str = ""
    max_abs_diff_n: float = float("nan")
    max_scaled_diff: float = float("nan")  # |Δ| / (y_max − y_min)
    input_shape: tuple[int | str, ...] = ()
    axes: tuple[str, ...] = ()
    n_points: int = 0
    logged_run_id: str | None = None
    outputs: tuple[str, ...] = (OUTPUT,)
    trust: dict[str, float] | None = None  # half_width_n, confidence, threshold, n_inputs
    max_score_rel_diff: float = float("nan")  # |Δ domain_score| / domain_score
    flags_differ: int = 0  # out_of_domain different from the model's (within rounding of the threshold)

    def describe(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["path"] = str(self.path) if self.path else None
        doc["input"] = INPUT
        doc["output"] = OUTPUT
        doc["outputs"] = {name: OUTPUT_MEANING[name] for name in self.outputs}
        doc["units"] = {"input": "g", "output": "N (lake signs: SAE axes, Fz > 0 under load)"}
        return doc


OUTPUT_MEANING = {
    OUTPUT: "float32 [N, 1]: the force, N (lake signs: SAE axes, Fz > 0 under load)",
    "lo_n": "float32 [N, 1]: force_n − the conformal half-width (the interval's low end, N)",
    "hi_n": "float32 [N, 1]: force_n + the conformal half-width (the interval's high end, N)",
    "domain_score": "float32 [N, 1]: (x − centre)ᵀ P (x − centre) / n_inputs, ≈ 1 typical "
    "(the RNN: of the last revolution's window)",
    "out_of_domain": "bool [N, 1]: domain_score > the model's threshold (the estimate is still given)",
}


def nn_graph(est: RpropNetRegressor, force: str, axes: tuple[str, ...], n_points: int):
    """The NN with its scaling as an ``onnx.ModelProto`` (float32)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    scaler = est.scaler_
    f32 = np.float32
    inits = [
        numpy_helper.from_array(scaler.x_min.astype(f32)[None, :], "x_min"),
        numpy_helper.from_array(scaler._x_span.astype(f32)[None, :], "x_span"),
        numpy_helper.from_array(np.array([[scaler._y_span]], dtype=f32), "y_span"),
        numpy_helper.from_array(np.array([[scaler.y_min]], dtype=f32), "y_min"),
    ]
    nodes = [
        helper.make_node("Sub", [INPUT, "x_min"], ["centred"]),
        helper.make_node("Div", ["centred", "x_span"], ["h0"]),
    ]
    weights = est.weights_
    layers = len(weights) // 2
    for k in range(layers):
        w, b = weights[2 * k], weights[2 * k + 1]
        inits += [
            numpy_helper.from_array(w.astype(f32), f"w{k}"),
            numpy_helper.from_array(b.astype(f32).reshape(-1), f"b{k}"),
        ]
        out = f"z{k}" if k < layers - 1 else "scaled"
        nodes.append(helper.make_node("Gemm", [f"h{k}", f"w{k}", f"b{k}"], [out], transB=1))
        if k < layers - 1:
            nodes.append(helper.make_node("Sigmoid", [out], [f"h{k + 1}"]))
    nodes += [
        helper.make_node("Mul", ["scaled", "y_span"], ["spread"]),
        helper.make_node("Add", ["spread", "y_min"], [OUTPUT]),
    ]
    outputs = [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["N", 1])]
    trust = trust_arrays(est)
    if trust is not None:
        more_nodes, more_inits = _trust_nodes(trust, INPUT)
        nodes += more_nodes
        inits += more_inits
        outputs += _trust_outputs()
    features = int(est.n_features_in_)
    graph = helper.make_graph(
        nodes,
        f"tirelake-{force.lower()}-nn",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["N", features])],
        outputs,
        initializer=inits,
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="tirelake.online.export"
    )
    model.ir_version = 8  # onnxruntime 1.x reads IR 8 with opset 17
    _metadata(model, force, "nn", axes, n_points)
    onnx.checker.check_model(model)
    return model


def trust_arrays(est) -> dict[str, Any] | None:
    """What the graph needs for the interval and the domain check, None for a model without them.

    The precision P enters as its factor: P = LᵀL (eigen-decomposition, in float64), so the graph
    computes |(x − c) Lᵀ|² / p = (x − c)ᵀ P (x − c) / p, a sum of squares: in float32 it keeps
    ~1e-6 of the score where (x − c)ᵀ P (x − c) as written loses ~3e-5 to cancellation.
    """
    domain, interval = domain_of(est), interval_of(est)
    if domain is None or interval is None:
        return None
    if getattr(interval, "adaptive", False):  # a constant half-width in the graph would be wrong
        raise BadInputError(
            "the model's interval grows with the force (train.registered.interval_adaptive: true); "
            "the ONNX graph carries one half-width per force: retrain with interval_adaptive: false "
            "to export it, or use the Python model (predict_with_trust)"
        )
    values, vectors = np.linalg.eigh(np.asarray(domain.precision_, dtype=np.float64))
    factor = np.sqrt(np.clip(values, 0.0, None))[:, None] * vectors.T
    return {
        "center": np.asarray(domain.center_, dtype=np.float64),
        "whiten": factor.T,  # (p, p): (x − c) @ whiten, squared and summed, is (x − c)ᵀ P (x − c)
        "n_inputs": int(domain.center_.size),
        "threshold": float(domain.threshold_),
        "half_width_n": float(interval.half_width_n),
        "confidence": float(interval.confidence),
    }


def _trust_nodes(trust: dict[str, Any], window: str) -> tuple[list, list]:
    """Nodes from ``window`` [N, p] and ``force_n`` [N, 1] to lo_n, hi_n, domain_score, out_of_domain."""
    from onnx import helper, numpy_helper

    f32 = np.float32
    inits = [
        numpy_helper.from_array(np.array([[trust["half_width_n"]]], dtype=f32), "half_width_n"),
        numpy_helper.from_array(trust["center"].astype(f32)[None, :], "domain_center"),
        numpy_helper.from_array(trust["whiten"].astype(f32), "domain_whiten"),
        numpy_helper.from_array(np.array([1], dtype=np.int64), "sum_axes"),
        numpy_helper.from_array(np.array([[trust["n_inputs"]]], dtype=f32), "domain_inputs"),
        numpy_helper.from_array(np.array([[trust["threshold"]]], dtype=f32), "domain_threshold"),
    ]
    nodes = [
        helper.make_node("Sub", [OUTPUT, "half_width_n"], ["lo_n"]),
        helper.make_node("Add", [OUTPUT, "half_width_n"], ["hi_n"]),
        helper.make_node("Sub", [window, "domain_center"], ["domain_d"]),
        helper.make_node("MatMul", ["domain_d", "domain_whiten"], ["domain_z"]),
        helper.make_node("Mul", ["domain_z", "domain_z"], ["domain_z2"]),
        helper.make_node("ReduceSum", ["domain_z2", "sum_axes"], ["domain_sum"], keepdims=1),
        helper.make_node("Div", ["domain_sum", "domain_inputs"], ["domain_score"]),
        helper.make_node("Greater", ["domain_score", "domain_threshold"], ["out_of_domain"]),
    ]
    return nodes, inits


def _trust_outputs() -> list:
    from onnx import TensorProto, helper

    return [
        helper.make_tensor_value_info("lo_n", TensorProto.FLOAT, ["N", 1]),
        helper.make_tensor_value_info("hi_n", TensorProto.FLOAT, ["N", 1]),
        helper.make_tensor_value_info("domain_score", TensorProto.FLOAT, ["N", 1]),
        helper.make_tensor_value_info("out_of_domain", TensorProto.BOOL, ["N", 1]),
    ]


def rnn_graph(est: RecurrentRegressor, force: str, axes: tuple[str, ...], n_points: int):
    """The RNN with its scaling, exported from torch (TorchScript exporter)."""
    import io

    import onnx
    import torch

    scaler = est.scaler_
    net = est._module()
    trust = trust_arrays(est)

    class _Scaled(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net
            self.register_buffer("x_min", torch.tensor(scaler.x_min, dtype=torch.float32))
            self.register_buffer("x_span", torch.tensor(scaler._x_span, dtype=torch.float32))
            self.y_span, self.y_min = float(scaler._y_span), float(scaler.y_min)

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            out = self.net((x - self.x_min) / self.x_span)
            return (out * self.y_span + self.y_min)[:, None]

    class _Trusted(_Scaled):
        """The force, its interval and the domain check of the last revolution's window."""

        def __init__(self) -> None:
            super().__init__()
            assert trust is not None
            self.register_buffer("center", torch.tensor(trust["center"], dtype=torch.float32))
            self.register_buffer("whiten", torch.tensor(trust["whiten"], dtype=torch.float32))
            self.half, self.threshold = trust["half_width_n"], trust["threshold"]
            self.n_inputs = float(trust["n_inputs"])

        def forward(self, x: torch.Tensor):  # type: ignore[override]
            force = super().forward(x)
            z = (x[:, -1, :] - self.center) @ self.whiten
            score = (z * z).sum(dim=1, keepdim=True) / self.n_inputs
            return force, force - self.half, force + self.half, score, score > self.threshold

    history = int(est.input_shape_[0])
    example = torch.from_numpy(
        (scaler.x_min + 0.5 * scaler._x_span).astype(np.float32)[None, None, :].repeat(history, axis=1)
    )
    buffer = io.BytesIO()
    names = [OUTPUT, *TRUST_OUTPUTS] if trust is not None else [OUTPUT]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            (_Trusted() if trust is not None else _Scaled()).eval(),
            (example,),
            buffer,
            dynamo=False,
            input_names=[INPUT],
            output_names=names,
            dynamic_axes={INPUT: {0: "N"}, **{name: {0: "N"} for name in names}},
            opset_version=OPSET,
        )
    model = onnx.load_from_string(buffer.getvalue())
    _metadata(model, force, "rnn", axes, n_points, history=history)
    onnx.checker.check_model(model)
    return model


def _metadata(model, force: str, method: str, axes: tuple[str, ...], n_points: int, **extra: object) -> None:
    from onnx import helper

    props = {
        "force": force,
        "method": method,
        "axes": ",".join(axes),
        "n_points": str(n_points),
        "input_units": "g (raw 400 Hz low-passed windows, axes concatenated in this order)",
        "output_units": "N (lake signs: SAE axes, Fz > 0 under load)",
        **{k: str(v) for k, v in extra.items()},
    }
    helper.set_model_props(model, props)


def probe_inputs(est, n: int = 256, seed: int = 0) -> np.ndarray:
    """Inputs spread over (and a little beyond) the training range: what the check runs on."""
    rng = np.random.default_rng(seed)
    shape = (n, *est.input_shape_)
    u = rng.uniform(-0.1, 1.1, shape)
    return (est.scaler_.x_min + u * est.scaler_._x_span).astype(np.float32)


def run_onnx(model_or_path, X: np.ndarray) -> np.ndarray:
    """The ONNX model's force for inputs ``X`` with onnxruntime (one thread: an embedded core)."""
    return run_onnx_outputs(model_or_path, X)[OUTPUT]


def run_onnx_outputs(model_or_path, X: np.ndarray) -> dict[str, np.ndarray]:
    """Every output of the ONNX model for inputs ``X``, by name, one value per input row."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    source = (
        model_or_path.SerializeToString()
        if hasattr(model_or_path, "SerializeToString")
        else str(model_or_path)
    )
    session = ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    values = session.run(names, {INPUT: np.ascontiguousarray(X, dtype=np.float32)})
    return {name: value[:, 0] for name, value in zip(names, values, strict=True)}


def export_model(
    model: ForceModel, out_dir: Path, n_points: int, check_inputs: np.ndarray | None = None
) -> ExportResult:
    """Export one force model to ``out_dir/<force>/model.onnx`` (+ ``model.json``), checked."""
    est = model.estimator
    result = ExportResult(model.force, model.method, None, False, axes=model.axes, n_points=n_points)
    if type(est) is RpropNetRegressor:
        onnx_model = nn_graph(est, model.force, model.axes, n_points)
        result.input_shape = ("N", int(est.n_features_in_))
    elif type(est) is RecurrentRegressor:
        onnx_model = rnn_graph(est, model.force, model.axes, n_points)
        result.input_shape = ("N", *(int(s) for s in est.input_shape_))
    else:
        result.reason = _not_exported(model.method)
        return result
    import onnx

    X = probe_inputs(est) if check_inputs is None else check_inputs
    got = run_onnx_outputs(onnx_model, X)
    want = est.predict_with_trust(X)
    span = float(est.scaler_._y_span)
    result.max_abs_diff_n = float(np.max(np.abs(got[OUTPUT] - want["estimate_n"])))
    result.max_scaled_diff = result.max_abs_diff_n / span
    if not result.max_scaled_diff <= TOLERANCE:
        raise BadInputError(
            f"{model.force} {model.method}: the ONNX export differs from the model by "
            f"{result.max_abs_diff_n:.3g} N ({result.max_scaled_diff:.2g} of its range, "
            f"more than {TOLERANCE:g})"
        )
    trust = trust_arrays(est)
    if trust is not None:
        _check_trust(model, result, got, want, trust)
    folder = Path(out_dir) / model.force.lower()
    folder.mkdir(parents=True, exist_ok=True)
    result.path = folder / "model.onnx"
    onnx.save(onnx_model, str(result.path))
    result.exported = True
    (folder / "model.json").write_text(json.dumps(result.describe(), indent=2) + "\n", encoding="utf-8")
    return result


def _check_trust(
    model: ForceModel, result: ExportResult, got: dict[str, np.ndarray], want: dict[str, np.ndarray], trust
) -> None:
    """The graph's interval and domain check against ``predict_with_trust``, or a BadInputError.

    The score within ``RELATIVE_SCORE_TOLERANCE``; the flags equal except where the model's score
    lies within that tolerance of the threshold (float32 may round either way there).
    """
    score, reference = got["domain_score"].astype(np.float64), want["domain_score"]
    result.max_score_rel_diff = float(np.max(np.abs(score - reference) / np.maximum(reference, 1e-12)))
    near = np.abs(reference - trust["threshold"]) <= RELATIVE_SCORE_TOLERANCE * trust["threshold"]
    differ = got["out_of_domain"].astype(bool) != want["out_of_domain"]
    result.flags_differ = int(differ.sum())
    span = float(model.estimator.scaler_._y_span)
    interval = max(float(np.max(np.abs(got[n] - want[n]))) for n in ("lo_n", "hi_n")) / span
    problems = []
    if not result.max_score_rel_diff <= RELATIVE_SCORE_TOLERANCE:
        problems.append(f"domain score off by {result.max_score_rel_diff:.2g} (relative)")
    if (differ & ~near).any():
        problems.append(f"{int((differ & ~near).sum())} out-of-domain flags differ away from the threshold")
    if not interval <= TOLERANCE:
        problems.append(f"interval off by {interval:.2g} of the force's range")
    if problems:
        raise BadInputError(f"{model.force} {model.method}: the ONNX export's {'; '.join(problems)}")
    result.outputs = (OUTPUT, *TRUST_OUTPUTS)
    result.trust = {k: trust[k] for k in ("half_width_n", "confidence", "threshold", "n_inputs")}


def _not_exported(method: str) -> str:
    if method in ("rf", "gbm"):
        try:
            import skl2onnx  # noqa: F401
        except ImportError:
            return f"{method}: tree ensembles need skl2onnx, which is not installed; not exported"
        return f"{method}: skl2onnx is installed but its converter is not wired in yet; not exported"
    return f"{method}: no ONNX export for this estimator (its features are not a graph worth keeping)"


def export_models(
    models: ForceModels,
    out_dir: Path,
    on_exported: Callable[[ExportResult, ForceModel], object] | None = None,
) -> list[ExportResult]:
    """Export every model that can be and check each against its original.

    ``on_exported(result, model)`` runs after each export, before the next: the shell logs it next
    to the model there (``model_store.log_export``); the core never knows MLflow's store.
    """
    results = []
    for model in models.models:
        result = export_model(model, out_dir, models.n_points)
        if on_exported is not None:
            on_exported(result, model)
        results.append(result)
    return results


__all__ = [
    "INPUT",
    "OPSET",
    "OUTPUT",
    "TOLERANCE",
    "TRUST_OUTPUTS",
    "ExportResult",
    "export_model",
    "export_models",
    "nn_graph",
    "probe_inputs",
    "rnn_graph",
    "run_onnx",
    "run_onnx_outputs",
    "trust_arrays",
]
