"""The ``tirelake`` process ends without the interpreter's teardown (``cli.exit``), and loses nothing.

Each test runs the console script's ``main()`` in a child process, as the console script does,
with something planted that Python's ordinary shutdown would take care of: an atexit handler, a
non-daemon thread still writing, a large buffered output, a failing command's status.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _run(body: str, *args: str) -> subprocess.CompletedProcess[str]:
    """``main()`` as the console script calls it (no argv), after ``body`` ran in the same process."""
    script = textwrap.dedent(body) + "\nfrom tirelake.cli import main\nsys.argv = ['tirelake', *ARGS]\nmain()"
    return subprocess.run(
        [sys.executable, "-c", f"import sys\nARGS = {list(args)!r}\n{script}"],
        capture_output=True,
        check=False,
        text=True,
        timeout=120,
        cwd=REPO,
    )


def test_atexit_handlers_and_non_daemon_threads_still_finish(tmp_path: Path) -> None:
    done = tmp_path / "thread.txt"
    handler = tmp_path / "atexit.txt"
    proc = _run(
        f"""
        import atexit, threading, time
        from pathlib import Path
        atexit.register(lambda: Path({str(handler)!r}).write_text("ran"))
        def late():
            time.sleep(0.5)
            Path({str(done)!r}).write_text("finished")
        threading.Thread(target=late).start()
        """,
        "--help",
    )
    assert proc.returncode == 0, proc.stderr
    assert "Usage" in proc.stdout
    assert done.read_text() == "finished"  # the process waited for the thread
    assert handler.read_text() == "ran"


def test_buffered_output_is_flushed_whole() -> None:
    """Output still in the buffer when the step returns reaches the pipe: every line, the last too."""
    proc = _run(
        """
        import atexit
        atexit.register(lambda: print("\\n".join(f"line {i}" for i in range(20000)), end="\\nlast\\n"))
        """,
        "--help",
    )
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0
    assert lines[-1] == "last" and "line 19999" in lines and "line 0" in lines


def test_exit_status_of_bad_input_and_usage_errors_is_kept(tmp_path: Path) -> None:
    missing = tmp_path / "no-lake"
    bad = _run("", "query", "SELECT 1", "--lake", str(missing))
    assert bad.returncode == 2
    assert str(missing) in bad.stderr and "does not exist" in bad.stderr
    usage = _run("", "no-such-command")
    assert usage.returncode == 2
    assert "no-such-command" in usage.stderr


def test_an_internal_failure_still_prints_its_traceback_and_exits_1() -> None:
    proc = _run(
        """
        import tirelake.cli.query as q
        def broken(app):
            @app.command("query")
            def query() -> None:
                raise RuntimeError("planted failure")
        q.register = broken
        """,
        "query",
    )
    assert proc.returncode == 1
    assert "RuntimeError: planted failure" in proc.stderr


def test_main_given_argv_exits_the_ordinary_way() -> None:
    """In a process that goes on (argv given), ``main`` raises SystemExit instead of ending it."""
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "from tirelake.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit as exc:\n    print('still here', exc.code)\n",
        ],
        capture_output=True,
        check=False,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("still here 0")
