"""``<run_id>.dat``: the MTS Flat-Trac export (tab-separated ASCII, SAE signs, its own clock).

Line 1 holds the channel names, line 2 their units, then one row per sample. The reader checks
both header lines against the contract and reports the first unparsable row by its line number
in the file. Blank lines (an editor's, a copy's; trailing or inside) hold no sample and are
skipped; ``±inf`` is read as NaN, a fault the ingest flags per sample like any NaN.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from tirelake.errors import RawFormatError

# channel -> (unit, decimals written). The order is the rig's export order.
CHANNELS: dict[str, tuple[str, int]] = {
    "ET": ("s", 4),
    "V": ("kph", 2),
    "N": ("rpm", 1),
    "SA": ("deg", 3),
    "IA": ("deg", 2),
    "P": ("kPa", 1),
    "FX": ("N", 1),
    "FY": ("N", 1),
    "FZ": ("N", 1),
    "MX": ("N*m", 1),
    "MZ": ("N*m", 1),
    "TQ": ("N*m", 1),
    "RL": ("mm", 2),
    "SYNC": ("V", 2),
}


@dataclass
class FlatTracRecording:
    """One run as the Flat-Trac recorded it: every channel as float64, ``ET`` on its own clock."""

    channels: dict[str, np.ndarray]

    @property
    def n_samples(self) -> int:
        return int(self.channels["ET"].shape[0])

    @property
    def sample_rate_hz(self) -> float:
        et = self.channels["ET"]
        return float(1.0 / np.median(np.diff(et))) if et.shape[0] > 1 else float("nan")

    def __getitem__(self, name: str) -> np.ndarray:
        return self.channels[name]


def write_flattrac_dat(recording: FlatTracRecording, path: str | Path) -> None:
    names = list(CHANNELS)
    n = recording.n_samples
    columns = []
    for name in names:
        values = np.asarray(recording.channels[name], dtype=np.float64)
        if values.shape != (n,):
            raise ValueError(f"channel '{name}' has shape {values.shape}, expected ({n},)")
        columns.append(values)
    matrix = np.column_stack(columns)
    fmt = "\t".join(f"%.{CHANNELS[name][1]}f" for name in names)
    buffer = io.StringIO()
    buffer.write("\t".join(names) + "\n")
    buffer.write("\t".join(CHANNELS[name][0] for name in names) + "\n")
    np.savetxt(buffer, matrix, fmt=fmt, delimiter="\t")
    Path(path).write_text(buffer.getvalue(), encoding="ascii")


# What the export writes for a number (and what polars parses): no "1_000", no "0x1p3".
_NUMBER = re.compile(r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$|^\s*[-+]?(nan|NaN|inf|Inf)\s*$")


def _first_bad_line(text: str, n_columns: int) -> tuple[int, str]:
    """Only called when the fast parser failed: find the line to name in the message."""
    for line_no, line in enumerate(text.splitlines()[2:], start=3):
        if not line.strip(" \r"):  # blank (skipped); a line of tabs is a row of empty fields
            continue
        fields = line.rstrip("\r\n").split("\t")
        if len(fields) != n_columns:
            return line_no, f"has {len(fields)} fields, expected {n_columns}"
        for name, value in zip(CHANNELS, fields, strict=True):
            if not _NUMBER.match(value):
                return line_no, f"value '{value}' of channel {name} is not a number"
    return 0, ""


_BLANK_LINE = re.compile(rb"(?m)^[ \r]*$")


def _without_blank_lines(body: bytes) -> tuple[bytes, Callable[[int], int]]:
    """The rows without blank (empty or space-only) lines, and each row's line number in the file.

    An editor or a copy can leave blank lines, trailing or inside; they hold no sample. A line of
    tabs is not blank: it is a row with empty fields, and refused as one.
    """
    if _BLANK_LINE.search(body[:-1] if body.endswith(b"\n") else body) is None:  # the usual case
        return body, lambda row: row + 3
    lines = body.split(b"\n")
    kept = [i for i, line in enumerate(lines) if line.strip(b" \r")]
    numbers = np.asarray(kept, dtype=np.int64) + 3
    return b"\n".join(lines[i] for i in kept) + b"\n", lambda row: int(numbers[row])


def read_flattrac_dat(path: str | Path, expected_rate_hz: float | None = None) -> FlatTracRecording:
    """Read and check a Flat-Trac export.

    ``expected_rate_hz`` is the campaign's ``flattrac.sample_rate_hz``: a file whose ``ET`` steps
    say another rate is refused, because the clock fit would silently absorb the difference.
    """
    path = Path(path)
    if not path.is_file():
        raise RawFormatError(path, "does not exist")
    raw = path.read_bytes()
    # Only the two header lines are decoded up front; the body goes straight to the CSV parser.
    head = raw[: raw.find(b"\n", raw.find(b"\n") + 1) + 1] if raw.count(b"\n", 0, 65536) >= 2 else raw[:65536]
    try:
        lines = head.decode("utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise RawFormatError(path, "is not a text file", where="line 1") from exc
    if len(lines) < 2:
        raise RawFormatError(
            path, "has no header: line 1 must name the channels, line 2 give their units", where="line 1"
        )
    names = [h.strip() for h in lines[0].split("\t")]
    expected = list(CHANNELS)
    if names != expected:
        missing = [n for n in expected if n not in names]
        extra = [n for n in names if n not in expected]
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"unknown {', '.join(extra)}"] if extra else []
        )
        detail = "; ".join(parts) or "channels out of order"
        raise RawFormatError(path, f"has a wrong header ({detail}); expected {' '.join(expected)}", "line 1")
    units = [u.strip() for u in lines[1].split("\t")]
    if len(units) != len(expected):
        raise RawFormatError(path, f"names {len(units)} units for {len(expected)} channels", where="line 2")
    for name, unit in zip(expected, units, strict=True):
        if unit != CHANNELS[name][0]:
            raise RawFormatError(
                path,
                f"gives unit '{unit}' for channel {name}, expected '{CHANNELS[name][0]}'",
                where="line 2",
            )
    if len(raw) - len(head) < 4096 and sum(1 for ln in raw[len(head) :].splitlines() if ln.strip()) < 2:
        raise RawFormatError(path, "holds fewer than two samples", where="line 3")
    body, line_of = _without_blank_lines(raw[len(head) :])
    try:
        frame = pl.read_csv(
            io.BytesIO(body),
            separator="\t",
            has_header=False,
            new_columns=expected,
            schema_overrides={name: pl.Float64 for name in expected},
            truncate_ragged_lines=False,
        )
    except Exception:  # locate the bad line for the message; polars' own is not an engineer's
        line_no, problem = _first_bad_line(raw.decode("utf-8", errors="replace"), len(expected))
        if line_no:
            raise RawFormatError(path, problem, where=f"line {line_no}") from None
        raise RawFormatError(path, "cannot be parsed as tab-separated numbers") from None
    if frame.width != len(expected) or frame.null_count().sum_horizontal().item() > 0:
        line_no, problem = _first_bad_line(raw.decode("utf-8", errors="replace"), len(expected))
        raise RawFormatError(path, problem or "has empty fields", where=f"line {line_no or 3}")
    channels = {name: frame[name].to_numpy().astype(np.float64, copy=False) for name in expected}
    et = channels["ET"]
    steps = np.diff(et)
    if np.any(~np.isfinite(et)):
        bad = int(np.flatnonzero(~np.isfinite(et))[0])
        raise RawFormatError(path, "ET is not a finite number", where=f"line {line_of(bad)}")
    if np.any(steps <= 0):
        bad = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise RawFormatError(
            path, "ET does not increase (rows out of order or repeated)", where=f"line {line_of(bad)}"
        )
    for name, values in channels.items():
        if np.isinf(values).any():  # ±inf is not a measurement: a fault, flagged like NaN
            channels[name] = np.where(np.isinf(values), np.nan, values)
    recording = FlatTracRecording(channels)
    rate = recording.sample_rate_hz
    if expected_rate_hz is not None and not math.isclose(rate, expected_rate_hz, rel_tol=1e-3):
        raise RawFormatError(
            path,
            f"is sampled at {rate:g} Hz, "
            f"but campaign.yaml says flattrac.sample_rate_hz = {expected_rate_hz:g}",
        )
    return recording
