"""Ending the ``tirelake`` process without the interpreter's teardown: a step's last two seconds.

Why: a training step has torch, all of scikit-learn (skops lists every estimator it trusts, so it
imports them), MLflow and matplotlib loaded, and CPython's finalization — freeing every module
and object, then the C++ static destructors — took 1.5–2.4 s after the step's last line of output
(measured on the physics stage: after the last atexit handler, with no Python frame left). A DVC
stage waits for it, once per stage, ten times in ``make demo``.

Nothing is skipped that a step relies on: ``leave`` does what Python's own shutdown does before
finalization, in the same order — waits for the non-daemon threads (``threading._shutdown``, which
also stops idle executor threads), runs the atexit handlers (logging's flush, multiprocessing's,
MLflow's), flushes stdout and stderr — and then ends the process with ``os._exit``. The files a
step writes are closed by their ``with`` blocks, and the lake and the MLflow store have committed
before the step returns. On an interpreter without those hooks it exits the ordinary way.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import sys
import threading
from typing import NoReturn


def exit_code(exc: SystemExit) -> int:
    """The status ``sys.exit(value)`` gives: None → 0, an int as is, anything else printed → 1."""
    if exc.code is None:
        return 0
    if isinstance(exc.code, int):
        return exc.code
    print(exc.code, file=sys.stderr)
    return 1


def leave(code: int) -> NoReturn:
    """Wait for threads, run the atexit handlers, flush, and end the process with ``code``."""
    shutdown = getattr(threading, "_shutdown", None)
    run_exitfuncs = getattr(atexit, "_run_exitfuncs", None)
    if shutdown is None or run_exitfuncs is None or threading.current_thread() is not threading.main_thread():
        sys.exit(code)
    shutdown()
    run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


__all__ = ["exit_code", "leave"]
