"""The main job, timed: ``dvc repro`` with what it will do first and each stage's time at the end.

``make demo`` runs the pipeline through this script. Before: the stages ``dvc status`` says will
run, each with the time it took the last time the whole pipeline ran here (from
``reports/bench/demo.json``), and their sum. Then ``dvc repro``, its output passed through as it
comes (under a pseudo-terminal when this is a terminal, so each stage still draws its progress
bar); each ``Running stage '…'`` line starts that stage's clock. After: the time of every stage
that ran, and the total.

When every stage ran (a fresh clone, or a change that reaches the simulator), the times are the
benchmark of the main job: written to ``reports/bench/demo.json`` with the machine, the load
average before and after (another job on the machine shows there), and DVC's exit status. A run
that reruns only some stages writes ``reports/bench/demo-partial.json`` instead (git-ignored),
so the committed figure is always that of a whole run.

    .venv/bin/python -m benchmarks.bench_demo [--dry-run]   # --dry-run: the plan only
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "reports" / "bench" / "demo.json"
PARTIAL = ROOT / "reports" / "bench" / "demo-partial.json"
RUNNING = re.compile(r"Running stage '([^']+)'")
# Before any run has been measured here: the order of magnitude of each stage on 2 cores.
FIRST_GUESS_S = {"simulate": 20, "ingest": 15, "featurize": 20, "calibration-effect": 60, "report": 30}
FIRST_GUESS_TRAIN_S = 90


def _dvc() -> list[str]:
    here = Path(sys.executable).parent / "dvc"
    return [str(here) if here.exists() else "dvc"]


def stages() -> list[str]:
    """Every stage of the pipeline (foreach expanded), in dvc.yaml's order, which is the run order."""
    out = subprocess.run(
        [*_dvc(), "stage", "list", "--name-only"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout
    return [line.strip() for line in out.splitlines() if line.strip()]


def changed() -> list[str] | None:
    """The stages ``dvc status`` reports changed (what ``dvc repro`` will run), or None if unknown."""
    proc = subprocess.run(
        [*_dvc(), "status", "--json"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    try:
        status = json.loads(proc.stdout or "{}")
    except json.JSONDecodeError:
        return None
    return [name for name in status if not name.endswith(".dvc")]


def previous() -> dict[str, float]:
    """Each stage's seconds in the last whole run measured here (empty before the first)."""
    try:
        return {k: float(v) for k, v in json.loads(BENCH.read_text())["stages"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def guess(stage: str, times: dict[str, float]) -> float:
    if stage in times:
        return times[stage]
    return FIRST_GUESS_S.get(stage, FIRST_GUESS_TRAIN_S)


def clock(seconds: float) -> str:
    m, s = divmod(max(0, round(seconds)), 60)
    return f"{m}:{s:02d}"


def plan(to_run: list[str], times: dict[str, float]) -> str:
    lines = []
    if not to_run:
        return "make demo: every stage is up to date; nothing to run (dvc status)."
    total = sum(guess(s, times) for s in to_run)
    source = "the last whole run here (reports/bench/demo.json)" if times else "a first guess"
    lines.append(f"make demo will run {len(to_run)} stage(s), about {clock(total)} in all ({source}):")
    for name in to_run:
        lines.append(f"  {name:<22} ~{clock(guess(name, times))}")
    return "\n".join(lines)


def _pass_through(cmd: list[str]) -> tuple[int, list[tuple[str, float]]]:
    """Run ``cmd``, copy its output to ours as it comes; return its status and (stage, start) marks."""
    marks: list[tuple[str, float]] = []
    tail = ""

    def scan(text: str) -> None:
        nonlocal tail
        tail += text
        *lines, tail = re.split(r"[\r\n]", tail)
        for line in lines:
            found = RUNNING.search(line)
            if found:
                marks.append((found.group(1), time.perf_counter()))

    if sys.stdout.isatty():
        import pty

        leader, follower = pty.openpty()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=follower, stderr=follower)
        os.close(follower)
        while True:
            try:
                chunk = os.read(leader, 4096)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            sys.stdout.buffer.write(chunk)
            sys.stdout.flush()
            scan(chunk.decode("utf-8", "replace"))
        os.close(leader)
        return proc.wait(), marks
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    assert proc.stdout is not None
    for raw in iter(proc.stdout.readline, b""):
        sys.stdout.buffer.write(raw)
        sys.stdout.flush()
        scan(raw.decode("utf-8", "replace"))
    return proc.wait(), marks


def machine_ticks() -> dict[str, int] | None:
    """The whole machine's CPU time so far (``/proc/stat``, clock ticks): busy, idle and stolen.

    Stolen time is what the hypervisor gave another guest while this one wanted to run: on a
    shared host the same code took 1.9x as long an hour apart, and the steal share says whether
    a slow run was the host's. None off Linux.
    """
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (fields + [0] * 8)[:8]
    return {"busy": user + nice + system + irq + softirq, "idle": idle + iowait, "steal": steal}


def cpu_use(before: dict[str, int] | None, after: dict[str, int] | None, work_s: float, wall_s: float):
    """The run's CPU: its own (the stages' processes), the machine's busy and stolen shares."""
    out: dict[str, float] = {"cpu_seconds": round(work_s, 1), "cores_used": round(work_s / wall_s, 2)}
    if before and after:
        delta = {k: after[k] - before[k] for k in before}
        total = sum(delta.values()) or 1
        out |= {
            "machine_busy_share": round(delta["busy"] / total, 3),
            "steal_share": round(delta["steal"] / total, 3),
        }
    return out


def stage_times(marks: list[tuple[str, float]], end: float) -> dict[str, float]:
    """Each stage's seconds: from its ``Running stage`` line to the next one (or the end)."""
    out = {}
    for (name, start), nxt in zip(marks, [*marks[1:], ("", end)], strict=True):
        out[name] = round(nxt[1] - start, 1)
    return out


def _children_cpu() -> float:
    """CPU seconds of the finished child processes (and theirs): dvc and every stage it ran."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    args = parser.parse_args()
    all_stages = stages()
    to_run = changed()
    if to_run is None:
        to_run = all_stages
    order = {name: i for i, name in enumerate(all_stages)}
    to_run = sorted(to_run, key=lambda name: order.get(name, len(order)))
    print(plan(to_run, previous()), flush=True)
    if args.dry_run or not to_run:
        return 0
    load_before = os.getloadavg()
    started_at = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    ticks_before, children_before = machine_ticks(), _children_cpu()
    start = time.perf_counter()
    status, marks = _pass_through([*_dvc(), "repro"])
    end = time.perf_counter()
    cpu = cpu_use(ticks_before, machine_ticks(), _children_cpu() - children_before, end - start)
    times = stage_times(marks, end)
    total = end - start
    print("\nmake demo: the stages' times", flush=True)
    for name, seconds in times.items():
        print(f"  {name:<22} {clock(seconds)}")
    print(f"  {'total':<22} {clock(total)}  (dvc repro, from its start; exit status {status})")
    steal = f", {cpu['steal_share']:.0%} of the machine's CPU stolen" if "steal_share" in cpu else ""
    print(f"  cpu: {cpu['cpu_seconds']:.0f} s, {cpu['cores_used']:.2f} cores on average{steal}")
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.strip()
    document = {
        "what": "make demo: dvc repro of the whole pipeline, each stage's wall time",
        "started_at": started_at,
        "git_commit": commit,
        "machine": {
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "system": platform.platform(),
        },
        "load_average_before": [round(v, 2) for v in load_before],
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
        "stages": times,
        "total_seconds": round(total, 1),
        "cpu": cpu,
        "dvc_exit_status": status,
    }
    whole = status == 0 and set(all_stages) <= set(times)
    target = BENCH if whole else PARTIAL
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(document, indent=2) + "\n")
    print(f"  written: {target.relative_to(ROOT)}")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
