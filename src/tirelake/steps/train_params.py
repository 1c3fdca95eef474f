"""params.yaml's ``train`` section as one typed object, its defaults applied once.

Every front door of the training step (``tirelake train``, the ``train-models`` flow, the
pipeline, ``calibration-effect``) reads the section through ``TrainParams.from_params``: the
embedded defaults are ``config.DEFAULTS``'s, merged by ``config.load_params``, and nothing here
or in a caller decides a default of its own. A misspelt key of ``train.registered`` is an error
that names the keys it takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from tirelake.config import load_params
from tirelake.errors import BadInputError

REGISTERED_KEYS = (
    "maneuvers", "n_splits", "confidence", "interval_adaptive", "domain_components", "domain_quantile",
)  # fmt: skip


@dataclass(frozen=True)
class RegisteredParams:
    """``train.registered``: what the registered models learn from, and their trust."""

    maneuvers: list[str] | None  # None: every labelled revolution
    n_splits: int  # folds of whole runs (by maneuver)
    confidence: float  # the conformal interval's
    adaptive: bool  # an interval that widens with |F|
    domain: dict[str, Any]  # InputDomain(n_components=…, quantile=…)

    @classmethod
    def from_section(cls, section: dict[str, Any] | None, n_splits: int) -> RegisteredParams:
        rest = dict(section or {})
        maneuvers = rest.pop("maneuvers", "all")
        if maneuvers in (None, "all"):
            maneuvers = None
        elif isinstance(maneuvers, str):
            maneuvers = [maneuvers]
        out = cls(
            maneuvers=None if maneuvers is None else list(maneuvers),
            n_splits=int(rest.pop("n_splits", n_splits)),
            confidence=float(rest.pop("confidence", 0.9)),
            adaptive=bool(rest.pop("interval_adaptive", False)),
            domain={
                "n_components": rest.pop("domain_components", 0.999),
                "quantile": float(rest.pop("domain_quantile", 0.99)),
            },
        )
        if rest:
            raise BadInputError(
                f"params.yaml train.registered: unknown key(s) {', '.join(sorted(rest))}; it takes "
                + ", ".join(REGISTERED_KEYS)
            )
        return out

    def options(self) -> dict[str, Any]:
        """The keyword form (``maneuvers``, ``n_splits``, ``confidence``, ``adaptive``, ``domain``)."""
        return {
            "maneuvers": self.maneuvers,
            "n_splits": self.n_splits,
            "confidence": self.confidence,
            "adaptive": self.adaptive,
            "domain": dict(self.domain),
        }


@dataclass(frozen=True)
class TrainParams:
    """The training step's parameters (params.yaml ``train``; paths relative to the project)."""

    lake: str
    out: str
    mlflow_uri: str | None
    forces: tuple[str, ...]
    methods: tuple[str, ...]
    protocols: tuple[str, ...]
    champion_protocol: str
    n_splits: int
    random_state: int
    workers: int
    axes: dict[str, tuple[str, ...]]
    registered: RegisteredParams
    section: dict[str, Any] = field(repr=False)  # the section as read, for the core's functions

    @classmethod
    def from_params(cls, params: dict[str, Any] | None = None) -> TrainParams:
        train = dict((params if params is not None else load_params())["train"])
        n_splits = int(train["n_splits"])
        return cls(
            lake=str(train["lake"]),
            out=str(train["out"]),
            mlflow_uri=train.get("mlflow_uri"),
            forces=tuple(train["forces"]),
            methods=tuple(train["methods"]),
            protocols=tuple(train["protocols"]),
            champion_protocol=str(train["champion_protocol"]),
            n_splits=n_splits,
            random_state=int(train["random_state"]),
            workers=int(train.get("workers") or 0),
            axes={force: tuple(names) for force, names in (train.get("axes") or {}).items()},
            registered=RegisteredParams.from_section(train.get("registered"), n_splits),
            section=train,
        )

    def estimator(self, method: str) -> dict[str, Any]:
        """``train.<method>``: the estimator's parameters (``{}``: its defaults)."""
        return dict(self.section.get(method) or {})

    def layout(self, force: str) -> dict[str, Any]:
        """The dataset's axes for ``force`` (``{}``: the paper's)."""
        axes = self.axes.get(force)
        return {"axes": axes} if axes else {}

    def protocol_options(self) -> dict[str, dict[str, Any]]:
        """Each protocol's folds and seed."""
        seed, k = self.random_state, self.n_splits
        return {
            "paper": {"random_state": seed},
            "kfold": {"n_splits": k, "random_state": seed},
            "grouped": {"n_splits": k, "random_state": seed},
            "lodo": {"random_state": seed},
        }

    @property
    def champion(self) -> str:
        """The protocol the champion is chosen on: ``champion_protocol`` if it ran, else the first."""
        return self.champion_protocol if self.champion_protocol in self.protocols else self.protocols[0]


__all__ = ["RegisteredParams", "TrainParams"]
