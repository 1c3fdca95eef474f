"""Training time and NRMS of every (force, method) against the paper's Table 2, on paper-sized data.

Data (``--data``): by default the simulator's ``paper`` campaign (seed 20201013), simulated,
ingested and featurized by the product in a temporary folder (about a minute) — ≈ 6650 usable
revolutions for Fz, 2700 for Fy (cornering), 360 for Fx (driving), the paper's sizes;
``--lake data/lake`` reuses a featurized lake (e.g. the demo's); ``--data synthetic`` uses the
kinematic stand-in table of ``tirelake.models.synthetic`` (exact paper sizes, no simulator).
Protocol: the paper's random 70 / 15 / 15 split (test NRMS; the 15 % validation split
early-stops the networks). Times are wall-clock seconds of ``fit``, the best of ``--repeat``
seeded (identical) fits, with CPU seconds alongside: the 2-core machine is shared, and CPU time
is what other jobs do not inflate.

Targets (issue 5): NN and RF under 1 % of the paper's training time for the same data size, the
RNN under 2 %, with the same or better test NRMS. For the networks the time their validation NRMS
took to first reach the paper's NRMS is reported too (``seconds_to_paper_nrms``): the defaults
train on to a lower error than the paper's. Two comparisons in the same process:

* scikit-learn's ``MLPRegressor`` of the same shape (10, 5, logistic), same scaled inputs, trained
  until it reaches our NN's validation NRMS (adam by epochs, lbfgs by chunks of iterations; only
  the fitting is timed) → time ratio MLP / ours;
* the RNN's ``paper`` configuration (SGD 0.001, batch 50, 10 000 epochs) against our default
  (Adam, early stopping): the paper configuration runs to completion on Fx and for
  ``--paper-rnn-seconds`` on Fz and Fy (10 000 epochs there would take an hour or more; ``--full``
  runs them all the way); reported: the validation NRMS each reached, and when.

    .venv/bin/python -m benchmarks.bench_train [--forces Fz Fy Fx] [--paper-rnn-seconds 120]
                                               [--full] [--quick] [--lake DIR | --data synthetic]
                                               [--split-seeds N] [--report NAME]

``--split-seeds N`` also fits the NN, RF and RNN on the paper's protocol with split seeds 1..N
(one fit each) and reports how many meet the time and NRMS targets: one split's figures move
with the split (Fx has about 53 test revolutions; the networks stop when their validation error
does).

Writes reports/bench/train.json (simulator data) or reports/bench/train-synthetic.json.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import write_report
from tirelake.models import dataset_for, make_estimator, nrms, paper_split
from tirelake.models.rnn import RecurrentRegressor
from tirelake.models.scaling import MinMaxScaling
from tirelake.models.synthetic import synthetic_revolutions

# The paper's Table 2: training seconds, data size, test NRMS (%).
PAPER: dict[str, dict[str, tuple[float, int, float]]] = {
    "Fz": {"nn": (1499.99, 6833, 0.81), "rf": (309.13, 6833, 0.95), "rnn": (6778.75, 6833, 1.42)},
    "Fy": {"nn": (202.87, 2713, 4.23), "rf": (95.87, 2713, 6.07), "rnn": (994.54, 2713, 4.16)},
    "Fx": {"nn": (2.64, 352, 2.89), "rf": (1.94, 352, 3.35), "rnn": (83.85, 352, 3.67)},
}
TARGET_PERCENT = {"nn": 1.0, "rf": 1.0, "rnn": 2.0}
METHODS = ("nn", "rf", "rnn", "gbm", "physics")


def percent_of_paper(seconds: float, force: str, method: str) -> float:
    """A training time as a percentage of the paper's for the same (force, method)."""
    return 100.0 * seconds / PAPER[force][method][0]


def _val_nrms_curve(mse_scaled: np.ndarray, scaler: MinMaxScaling, y_val: np.ndarray) -> np.ndarray:
    """Validation NRMS (%) per epoch from the scaled validation MSE an estimator records."""
    span = scaler.y_max - scaler.y_min
    return np.sqrt(np.asarray(mse_scaled, dtype=np.float64)) * span / np.max(np.abs(y_val)) * 100.0


def load_table(args: argparse.Namespace) -> tuple[Any, str]:
    """The revolutions table to train on, and a sentence saying where it came from."""
    from tirelake.features.table import register_revolutions
    from tirelake.lake.scan import scan_table

    if args.data == "synthetic" and args.lake is None:
        desc = f"synthetic revolutions table, paper sizes (tirelake.models.synthetic, seed {args.seed})"
        return synthetic_revolutions("paper", seed=args.seed), desc
    if args.lake is not None:
        register_revolutions()
        return scan_table(args.lake, "revolutions").collect(), f"revolutions of the lake {args.lake}"
    from tirelake.config import DEFAULTS
    from tirelake.features.params import FeatureParams
    from tirelake.rig.simulator import simulate
    from tirelake.steps.featurize import featurize_campaign
    from tirelake.steps.ingest import ingest_campaign

    with tempfile.TemporaryDirectory(prefix="tirelake-bench-train-") as tmp:
        sim = simulate("paper", seed=args.sim_seed, out=Path(tmp) / "campaign", workers=2)
        lake = Path(tmp) / "lake"
        ingest_campaign(sim.campaign_dir, lake)
        featurize_campaign(lake, sim.campaign.campaign_id, FeatureParams.from_mapping(DEFAULTS["featurize"]))
        register_revolutions()
        table = scan_table(lake, "revolutions").collect()
    return table, f"the simulator's paper campaign (seed {args.sim_seed}), ingested and featurized"


def bench_method(table: Any, force: str, method: str, repeat: int) -> tuple[dict[str, Any], Any, Any]:
    """The paper split, fitted ``repeat`` times (identical results: the fits are seeded); best time.

    Best-of-n because the 2-core machine is shared: another job's burst inflates one wall time,
    not the minimum.
    """
    ds = dataset_for(table, force, method)
    runs = [paper_split(ds, make_estimator(method, dataset=ds)) for _ in range(repeat)]
    result = runs[0]
    fold, model = result.folds[0], result.model
    assert all(r.folds[0].test_nrms == fold.test_nrms for r in runs), "seeded fits must agree"
    walls = [r.folds[0].train_seconds for r in runs]
    cpus = [r.model.fit_cpu_seconds_ for r in runs]
    row: dict[str, Any] = {
        "force": force,
        "method": method,
        "data_size": len(ds),
        "n_train": fold.n_train,
        "n_val": fold.n_val,
        "n_test": fold.n_test,
        "fit_seconds": min(walls),
        "fit_seconds_all": walls,
        "fit_cpu_seconds": min(cpus),
        "test_nrms": fold.test_nrms,
        "val_nrms": fold.val_nrms,
        "test_rmse_n": fold.test_rmse,
        "epochs": getattr(model, "n_epochs_", None),
    }
    if method in PAPER[force]:
        p_seconds, p_size, p_nrms = PAPER[force][method]
        ratio = percent_of_paper(min(walls), force, method)
        row |= {
            "paper_seconds": p_seconds,
            "paper_data_size": p_size,
            "paper_nrms": p_nrms,
            "time_percent_of_paper": ratio,
            "cpu_time_percent_of_paper": percent_of_paper(min(cpus), force, method),
            "target_percent": TARGET_PERCENT[method],
            "meets_time_target": ratio < TARGET_PERCENT[method],
            "meets_nrms": fold.test_nrms <= p_nrms,
        }
        row |= _time_to_paper_nrms(model, ds.y[fold.val_index], p_nrms, min(walls), p_seconds, method)
    return row, ds, result


def _time_to_paper_nrms(
    model: Any, y_val: np.ndarray, paper_nrms: float, fit_seconds: float, paper_seconds: float, method: str
) -> dict[str, Any]:
    """When an iterative estimator's validation NRMS first reached the paper's test NRMS.

    Our defaults train on well past the paper's accuracy (early stopping waits for the validation
    error to stop improving); this is the time the same or better NRMS took. The NN's epochs all
    cost the same (one full-batch step and one validation pass), so its time is the fit's time
    pro rata; the RNN records the seconds of each epoch. Not for RF (not iterative).
    """
    history = getattr(model, "history_", None)
    if not history or "val_mse_scaled" not in history:
        return {}
    curve = _val_nrms_curve(history["val_mse_scaled"], model.scaler_, y_val)
    reached = np.flatnonzero(curve <= paper_nrms)
    if not reached.size:
        return {"epochs_to_paper_nrms": None, "seconds_to_paper_nrms": None}
    epoch = int(reached[0])
    if "seconds" in history:
        seconds = float(history["seconds"][epoch])
    else:
        seconds = fit_seconds * (epoch + 1) / len(curve)
    percent = 100.0 * seconds / paper_seconds
    return {
        "epochs_to_paper_nrms": epoch + 1,
        "seconds_to_paper_nrms": seconds,
        "time_to_paper_nrms_percent_of_paper": percent,
        "meets_time_target_at_paper_nrms": percent < TARGET_PERCENT[method],
    }


def bench_split_seeds(ds: Any, force: str, method: str, seeds: range) -> dict[str, Any]:
    """The paper's protocol on other random splits: how far one split's time and NRMS carry.

    The headline row uses split seed 0, as the product does. The paper reports one split too, but
    its Fx test set is about 53 revolutions and the networks stop when their validation error
    does, so both the NRMS and the time move with the split. One fit per seed.
    """
    p_nrms = PAPER[force][method][2]
    fits = []
    for seed in seeds:
        result = paper_split(ds, make_estimator(method, dataset=ds), random_state=seed)
        fold, model = result.folds[0], result.model
        fits.append(
            {
                "split_seed": seed,
                "fit_seconds": fold.train_seconds,
                "time_percent_of_paper": percent_of_paper(fold.train_seconds, force, method),
                "test_nrms": fold.test_nrms,
                "epochs": getattr(model, "n_epochs_", None),
                "restarts": getattr(model, "restarts_", None),
            }
        )
    percent = np.array([f["time_percent_of_paper"] for f in fits])
    test = np.array([f["test_nrms"] for f in fits])
    return {
        "fits": fits,
        "median_time_percent_of_paper": float(np.median(percent)),
        "max_time_percent_of_paper": float(np.max(percent)),
        "seeds_meeting_time_target": int(np.sum(percent < TARGET_PERCENT[method])),
        "median_test_nrms": float(np.median(test)),
        "test_nrms_range": [float(test.min()), float(test.max())],
        "seeds_meeting_nrms": int(np.sum(test <= p_nrms)),
    }


def bench_mlp(ds: Any, fold: Any, target_val_nrms: float, our_seconds: float, cap_s: float) -> dict[str, Any]:
    """scikit-learn's MLPRegressor (10, 5, logistic) until it reaches ``target_val_nrms``."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPRegressor

    tr, va = fold.train_index, fold.val_index
    scaler = MinMaxScaling.fit(ds.X[tr], ds.y[tr])
    Xt, yt = scaler.transform_x(ds.X[tr]), scaler.transform_y(ds.y[tr])
    Xv, yv = scaler.transform_x(ds.X[va]), ds.y[va]
    out: dict[str, Any] = {"target_val_nrms": target_val_nrms, "cap_seconds": cap_s}
    for solver, chunk in (("adam", 1), ("lbfgs", 25)):
        mlp = MLPRegressor(
            hidden_layer_sizes=(10, 5), activation="logistic", solver=solver, random_state=0,
            max_iter=chunk, warm_start=True, tol=0.0, n_iter_no_change=10**9,
        )  # fmt: skip
        seconds, steps, val, best = 0.0, 0, float("inf"), float("inf")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            while seconds < cap_s:
                start = time.perf_counter()
                if solver == "adam":
                    mlp.partial_fit(Xt, yt)
                else:
                    mlp.fit(Xt, yt)
                seconds += time.perf_counter() - start
                steps += chunk
                val = nrms(yv, scaler.inverse_y(mlp.predict(Xv)))
                best = min(best, val)
                if best <= target_val_nrms:
                    break
        out[solver] = {
            "reached_target": best <= target_val_nrms,
            "seconds": seconds,
            "epochs_or_iterations": steps,
            "best_val_nrms": best,
            "time_ratio_mlp_over_ours": seconds / our_seconds,
        }
    return out


def bench_rnn_configs(
    table: Any, force: str, default_row: dict[str, Any], default_result: Any, cap_s: float | None
) -> dict[str, Any]:
    """The paper's RNN configuration vs our default, on the same split: validation NRMS over time."""
    ds = dataset_for(table, force, "rnn")
    fold = default_result.folds[0]
    va = fold.val_index
    paper_est = RecurrentRegressor.from_preset("paper", max_seconds=cap_s)
    paper_est.fit(ds.X[fold.train_index], ds.y[fold.train_index], ds.X[va], ds.y[va])
    default_est = default_result.model
    pc = np.minimum.accumulate(
        _val_nrms_curve(paper_est.history_["val_mse_scaled"], paper_est.scaler_, ds.y[va])
    )
    dc = np.minimum.accumulate(
        _val_nrms_curve(default_est.history_["val_mse_scaled"], default_est.scaler_, ds.y[va])
    )
    p_sec, d_sec = paper_est.history_["seconds"], default_est.history_["seconds"]
    reach = np.flatnonzero(dc <= pc[-1])
    paper_reach = np.flatnonzero(pc <= dc[-1])
    per_epoch = float(p_sec[-1] / len(p_sec))
    return {
        "paper_config": {
            "epochs_run": int(paper_est.n_epochs_),
            "completed_10000_epochs": int(paper_est.n_epochs_) >= 10000,
            "seconds": float(p_sec[-1]),
            "seconds_per_epoch": per_epoch,
            "extrapolated_seconds_for_10000_epochs": per_epoch * 10000,
            "best_val_nrms": float(pc[-1]),
            "test_nrms": nrms(ds.y[fold.test_index], paper_est.predict(ds.X[fold.test_index])),
            "val_nrms_at_epochs": {
                str(e): float(pc[min(e, len(pc)) - 1]) for e in (10, 100, 1000, 5000, 10000) if e <= len(pc)
            },
        },
        "default": {
            "epochs_run": int(default_est.n_epochs_),
            "seconds": float(d_sec[-1]),
            "best_val_nrms": float(dc[-1]),
            "test_nrms": default_row["test_nrms"],
            "seconds_to_reach_paper_config_best_val": float(d_sec[reach[0]]) if reach.size else None,
        },
        "paper_config_seconds_to_reach_default_val": float(p_sec[paper_reach[0]])
        if paper_reach.size
        else None,
        "default_reaches_paper_config_val": bool(reach.size),
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--forces", nargs="+", default=["Fz", "Fy", "Fx"])
    parser.add_argument(
        "--paper-rnn-seconds", type=float, default=120.0, help="cap of the paper RNN config on Fz/Fy"
    )
    parser.add_argument(
        "--full", action="store_true", help="run the paper RNN config to 10000 epochs on every force"
    )
    parser.add_argument(
        "--quick", action="store_true", help="skip the MLPRegressor and paper-RNN comparisons"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic table")
    parser.add_argument("--data", choices=("simulator", "synthetic"), default="simulator")
    parser.add_argument("--lake", type=Path, help="a featurized lake to read the revolutions from")
    parser.add_argument("--sim-seed", type=int, default=20201013, help="seed of the simulated campaign")
    parser.add_argument("--repeat", type=int, default=3, help="fits per method (best wall time)")
    parser.add_argument("--rnn-repeat", type=int, default=1, help="fits of the RNN (45 s each on Fz)")
    parser.add_argument(
        "--split-seeds", type=int, default=0, help="also fit NN, RF and RNN on split seeds 1..N"
    )
    parser.add_argument(
        "--report", help="name of the JSON under reports/bench (default: train, or train-synthetic)"
    )
    args = parser.parse_args()

    load_before = os.getloadavg()
    table, data = load_table(args)
    rows: list[dict[str, Any]] = []
    mlp: dict[str, Any] = {}
    rnn: dict[str, Any] = {}
    spread: dict[str, Any] = {}
    for force in args.forces:
        results = {}
        for method in METHODS:
            row, ds, result = bench_method(
                table, force, method, args.rnn_repeat if method == "rnn" else args.repeat
            )
            rows.append(row)
            results[method] = (row, ds, result)
            line = f"{force} {method:8s} n={row['data_size']:5d} fit {row['fit_seconds']:7.2f}s"
            print(
                f"{line} (cpu {row['fit_cpu_seconds']:7.2f}s) test NRMS {row['test_nrms']:.2f} %", flush=True
            )
        for method in PAPER[force] if args.split_seeds else ():
            spread[f"{force}-{method}"] = summary = bench_split_seeds(
                results[method][1], force, method, range(1, args.split_seeds + 1)
            )
            print(
                f"{force} {method:8s} split seeds 1..{args.split_seeds}: "
                f"{summary['seeds_meeting_time_target']} meet the time target "
                f"(median {summary['median_time_percent_of_paper']:.2f} % of the paper's time), "
                f"{summary['seeds_meeting_nrms']} the NRMS (median {summary['median_test_nrms']:.2f} %)",
                flush=True,
            )
        if args.quick:
            continue
        nn_row, nn_ds, nn_result = results["nn"]
        mlp[force] = bench_mlp(
            nn_ds,
            nn_result.folds[0],
            nn_row["val_nrms"],
            nn_row["fit_seconds"],
            cap_s=max(60.0, 20 * nn_row["fit_seconds"]),
        )
        print(f"{force} MLPRegressor: {mlp[force]}", flush=True)
        cap = None if (args.full or force == "Fx") else args.paper_rnn_seconds
        rnn_row, _, rnn_result = results["rnn"]
        rnn[force] = bench_rnn_configs(table, force, rnn_row, rnn_result, cap)
        print(f"{force} RNN paper vs default: {rnn[force]}", flush=True)
    targets = [r for r in rows if "meets_time_target" in r]
    write_report(
        args.report or ("train" if args.data == "simulator" or args.lake is not None else "train-synthetic"),
        {
            "data": data,
            "protocol": "paper: random 70/15/15 split; NRMS = sqrt(mean((F-F^)^2))/max|F| x 100",
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
            "results": rows,
            "all_time_targets_met": all(r["meets_time_target"] for r in targets),
            "all_nrms_same_or_better": all(r["meets_nrms"] for r in targets),
            "time_to_paper_nrms": {
                f"{r['force']}-{r['method']}": r.get("time_to_paper_nrms_percent_of_paper")
                for r in targets
                if "epochs_to_paper_nrms" in r
            },
            "mlp_regressor": mlp,
            "rnn_paper_vs_default": rnn,
            "other_split_seeds": spread,
        },
    )


if __name__ == "__main__":
    main()
