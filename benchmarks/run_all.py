"""Run every benchmark, one after another, each in its own process: ``make bench``.

Each writes its JSON under reports/bench/ (see the module docstrings for what it measures and
how). They run one at a time because each one measures the machine: two in parallel would
measure each other. The calibration of the simulator (``benchmarks.calibrate_simulator``, about
an hour) is not part of this run; start it on its own.

    .venv/bin/python benchmarks/run_all.py [--only simulate ingest ...] [--quick]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# name → extra arguments for a quick run (the full run takes none)
BENCHMARKS: dict[str, list[str]] = {
    "simulate": [],
    "ingest": [],
    "features": [],
    "train": ["--quick"],
    "online": ["--skip-filters"],
    "trust": ["--methods", "physics"],  # needs the demo's lake (make demo)
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), help="run only these")
    parser.add_argument(
        "--quick", action="store_true", help="skip the slow comparisons (train, online filters)"
    )
    args = parser.parse_args()
    env = {
        **os.environ,
        "DO_NOT_TRACK": "true",
        "MLFLOW_DISABLE_TELEMETRY": "true",
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
        "DVC_NO_ANALYTICS": "1",
    }
    failed = []
    for name in args.only or BENCHMARKS:
        cmd = [sys.executable, "-m", f"benchmarks.bench_{name}", *(BENCHMARKS[name] if args.quick else [])]
        print(f"== {' '.join(cmd[1:])}", flush=True)
        t0 = time.perf_counter()
        done = subprocess.run(cmd, cwd=ROOT, env=env, check=False)
        print(f"== {name}: exit {done.returncode} after {time.perf_counter() - t0:.0f} s", flush=True)
        if done.returncode:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
