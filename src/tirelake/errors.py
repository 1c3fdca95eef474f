"""Errors a lab engineer reads.

Every error the product raises on purpose says, in one sentence, which file (and where in it)
and what is wrong, so the engineer can fix the campaign folder rather than read a traceback.
The CLI maps ``BadInputError`` to exit status 2 and anything else to 1.
"""

from __future__ import annotations

from pathlib import Path


class TirelakeError(Exception):
    """Base class of the product's own errors (exit status 1 in the CLI)."""

    exit_code = 1


class BadInputError(TirelakeError):
    """The user's input (a file, a folder, an option) is wrong: exit status 2."""

    exit_code = 2


class RawFormatError(BadInputError):
    """A raw campaign file breaks the format contract (docs/raw-campaign-format.md).

    ``where`` is a line (``"line 12"``), a channel (``"channel 'ax'"``) or a key
    (``"key 'tire.liner_radius_m'"``); ``problem`` says what is wrong with it.
    """

    def __init__(self, path: str | Path, problem: str, where: str | None = None):
        self.path = Path(path)
        self.where = where
        self.problem = problem
        location = f"{self.path}" + (f", {where}" if where else "")
        super().__init__(f"{location}: {problem}")


def first_line(exc: BaseException) -> str:
    """An exception's first line for a one-sentence message (its type's name if it says nothing)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
