"""What the out-of-domain check says about a model that has never seen free rolling, on a campaign.

The paper's Fy model is trained on cornering revolutions only. Applied to the campaign's free-rolling
revolutions (what the streaming estimator does on every revolution a tire makes) it extrapolates
where free rolling lies outside the cornering runs' conditions (a speed they never reach). This
measures, per speed: the share of free-rolling revolutions its domain check (``InputDomain``, the
registered role's settings) flags, and the RMSE of its estimates on the flagged and on the
unflagged ones — a flag worth having marks the wrong estimates, not every estimate. Beside it, the
registered (whole-range) model of the same method on the same revolutions, held out by run.

    .venv/bin/python -m benchmarks.bench_trust --lake data/lake      # → reports/bench/trust.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import polars as pl

from tirelake.config import load_params, project_root
from tirelake.features.params import window_points
from tirelake.models import build_dataset, make_estimator
from tirelake.models.domain import InputDomain
from tirelake.models.registered import train_registered
from tirelake.steps.train import revolutions_for
from tirelake.steps.train_params import TrainParams


def _rmse(residual: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(residual)))) if residual.size else float("nan")


def measure(lake: Path, methods: list[str]) -> dict:
    params = load_params()
    train = TrainParams.from_params(params)
    options = train.registered.options()
    table, campaign, _ = revolutions_for(lake, None, window_points(params))
    cornering = build_dataset(table, "Fy")  # the paper's maneuvers: cornering
    free = build_dataset(table, "Fy", maneuvers=["free_rolling"])
    whole = build_dataset(table, "Fy", maneuvers=None)
    speed = 30.0 * np.round(free.keys["speed_kph"].to_numpy() / 30.0)
    domain = InputDomain(**options["domain"]).fit(cornering.X, cornering.groups)
    flagged = domain.out_of_domain(free.X)
    out: dict = {
        "benchmark": "trust",
        "campaign": campaign,
        "domain": domain.describe(),
        "cornering_revolutions": len(cornering),
        "free_rolling_revolutions": len(free),
        "flagged_share": float(flagged.mean()),
        "flagged_share_by_speed_kph": {
            f"{v:.0f}": float(flagged[speed == v].mean()) for v in np.unique(speed)
        },
        "methods": {},
    }
    for method in methods:
        started = time.perf_counter()
        settings = train.estimator(method)
        paper = make_estimator(method, settings, dataset=cornering).fit(cornering.X, cornering.y)
        residual = paper.predict(free.X) - free.y
        role = train_registered(
            whole, make_estimator(method, settings, dataset=whole), n_splits=options["n_splits"],
            confidence=options["confidence"], domain=options["domain"],
        )  # fmt: skip
        held = role.frames["grouped"].filter(pl.col("maneuver") == "free_rolling")
        out["methods"][method] = {
            "paper_model_rmse_n": {
                "all": _rmse(residual),
                "flagged": _rmse(residual[flagged]),
                "not_flagged": _rmse(residual[~flagged]),
                "by_speed_kph": {f"{v:.0f}": _rmse(residual[speed == v]) for v in np.unique(speed)},
            },
            "registered_model_rmse_n_runs_held_out": _rmse(held["residual_n"].to_numpy()),
            "registered_out_of_domain_share_runs_held_out": float(held["out_of_domain"].mean()),
            "seconds": time.perf_counter() - started,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lake", type=Path, default=project_root() / "data" / "lake")
    parser.add_argument("--methods", nargs="+", default=["physics", "nn"])
    parser.add_argument("--out", type=Path, default=project_root() / "reports" / "bench" / "trust.json")
    args = parser.parse_args()
    result = measure(args.lake, args.methods)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "domain"}, indent=2))


if __name__ == "__main__":
    main()
