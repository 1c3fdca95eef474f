"""The progress a person watching a long stage sees: a bar on a terminal, a plain line elsewhere.

On a terminal (``make demo``, a stage run by hand): one rich bar with the count of fits, the time
elapsed and the time left as the pool estimates it (``models.fitting.FitProgress``). When the
output is not a terminal (CI, a DVC log piped to a file) a bar would be thousands of carriage
returns; there, one plain line every ``every_s`` seconds and one at the end.
"""

from __future__ import annotations

import threading

from rich.console import Console

from tirelake.models.fitting import FitProgress, clock, every


class ProgressLine:
    """Call with each ``FitProgress``; ``close()`` when done. Safe to call from several threads."""

    def __init__(self, what: str, console: Console | None = None, every_s: float = 10.0):
        self.what = what
        self.console = console or Console(stderr=True)
        self.every_s = every_s
        self._lock = threading.Lock()
        self._plain = every(every_s, self._print)
        self._bar = None
        if self.console.is_terminal:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self._bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("fits · {task.fields[elapsed]} elapsed · {task.fields[left]}"),
                console=self.console,
                transient=False,
            )
            self._task = self._bar.add_task(what, total=None, elapsed="0:00", left="estimating…")
            self._bar.start()

    def __call__(self, progress: FitProgress) -> None:
        with self._lock:
            if self._bar is not None:
                left = (
                    "estimating…" if progress.remaining_s is None else f"~{clock(progress.remaining_s)} left"
                )
                self._bar.update(
                    self._task,
                    completed=progress.done,
                    total=progress.total,
                    elapsed=clock(progress.elapsed_s),
                    left=left,
                )
                return
        self._plain(progress)

    def _print(self, progress: FitProgress) -> None:
        self.console.print(f"{self.what}: {progress.line()}", highlight=False, soft_wrap=True)

    def close(self) -> None:
        with self._lock:
            if self._bar is not None:
                self._bar.stop()
                self._bar = None


__all__ = ["ProgressLine"]
