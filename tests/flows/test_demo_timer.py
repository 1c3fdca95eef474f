"""The demo's timer (benchmarks/bench_demo.py): the plan it prints and the stage times it takes."""

from __future__ import annotations

import sys

from benchmarks import bench_demo

STAGES = "print(\"Running stage 'simulate':\", flush=True); import time; time.sleep(0.3); " \
    "print(\"Running stage 'train@nn':\", flush=True); time.sleep(0.1); print('done')"  # fmt: skip


def test_each_stage_is_timed_from_its_running_line_to_the_next(capsys) -> None:
    status, marks = bench_demo._pass_through([sys.executable, "-c", STAGES])
    assert status == 0 and [name for name, _ in marks] == ["simulate", "train@nn"]
    times = bench_demo.stage_times(marks, marks[-1][1] + 0.1)
    assert 0.3 <= times["simulate"] < 2.0 and times["train@nn"] == 0.1
    assert "Running stage 'train@nn'" in capsys.readouterr().out  # the output is passed through


def test_a_failing_pipeline_passes_its_status_on() -> None:
    status, marks = bench_demo._pass_through([sys.executable, "-c", "raise SystemExit(3)"])
    assert status == 3 and marks == []


def test_the_plan_names_each_stage_with_the_last_whole_run_s_time() -> None:
    text = bench_demo.plan(["train@nn", "report"], {"train@nn": 75.0, "report": 20.0})
    assert "2 stage(s), about 1:35 in all (the last whole run here" in text
    assert "train@nn" in text and "~1:15" in text and "~0:20" in text
    first = bench_demo.plan(["simulate", "train@rnn"], {})
    assert "a first guess" in first
    assert bench_demo.plan([], {}).endswith("nothing to run (dvc status).")


def test_the_cpu_of_a_run_counts_its_child_processes_and_the_host_s_steal() -> None:
    """A child that spins for 0.6 s of CPU shows as ≥ 0.5 CPU seconds of the run; the machine's
    shares come from /proc/stat (busy + idle + stolen = the whole) and are fractions."""
    ticks, children = bench_demo.machine_ticks(), bench_demo._children_cpu()
    start = __import__("time").perf_counter()
    spin = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass"
    status, _ = bench_demo._pass_through([sys.executable, "-c", spin])
    wall = __import__("time").perf_counter() - start
    cpu = bench_demo.cpu_use(ticks, bench_demo.machine_ticks(), bench_demo._children_cpu() - children, wall)
    assert status == 0 and cpu["cpu_seconds"] >= 0.5 and 0 < cpu["cores_used"] <= 2.5
    if ticks is not None:  # Linux
        assert 0 < cpu["machine_busy_share"] <= 1 and 0 <= cpu["steal_share"] < 1
    fixed = bench_demo.cpu_use(
        {"busy": 0, "idle": 0, "steal": 0}, {"busy": 60, "idle": 30, "steal": 10}, 120.0, 60.0
    )
    assert fixed == {"cpu_seconds": 120.0, "cores_used": 2.0, "machine_busy_share": 0.6, "steal_share": 0.1}
