"""``<run_id>.tdms``: the intelligent-tire DAQ recording (NI TDMS, through ``nptdms``).

One group ``tire`` with the channels ``ax ay az`` (g), ``encoder`` (counts), ``index`` and
``sync`` (V), all of one length and one rate. The reader checks the contract and names the file
and the channel that break it; the ingest turns that message into a quarantine reason. ``±inf``
in a float channel is read as NaN: not a reading but a fault, which the ingest flags per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from nptdms import ChannelObject, GroupObject, RootObject, TdmsFile, TdmsWriter

from tirelake.errors import RawFormatError

GROUP = "tire"
# channel -> (dtype written, numpy kinds accepted on read, unit_string)
CHANNELS: dict[str, tuple[type, str, str]] = {
    "ax": (np.float32, "f", "g"),
    "ay": (np.float32, "f", "g"),
    "az": (np.float32, "f", "g"),
    "encoder": (np.int32, "iu", "counts"),
    "index": (np.uint8, "iub", ""),
    "sync": (np.float32, "f", "V"),
}
FILE_PROPERTIES = ("run_id", "campaign_id", "start_time", "sensor_serial")
# Units a lab may legitimately write for the dimensionless index channel.
_INDEX_UNITS = {"", "-", "—", "1"}


@dataclass
class DaqRecording:
    """One run as the DAQ recorded it, on the DAQ's own clock (sample n at n / rate)."""

    run_id: str
    campaign_id: str
    start_time: str
    sensor_serial: str
    sample_rate_hz: float
    ax: np.ndarray
    ay: np.ndarray
    az: np.ndarray
    encoder: np.ndarray
    index: np.ndarray
    sync: np.ndarray
    properties: dict[str, Any] = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return int(self.ax.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    def channel(self, name: str) -> np.ndarray:
        return getattr(self, name)


def write_daq_tdms(recording: DaqRecording, path: str | Path) -> None:
    """Write a recording exactly as the contract describes it (one segment, one group)."""
    increment = 1.0 / recording.sample_rate_hz
    root_props = {
        "run_id": recording.run_id,
        "campaign_id": recording.campaign_id,
        "start_time": recording.start_time,
        "sensor_serial": recording.sensor_serial,
        **{k: v for k, v in recording.properties.items() if k not in FILE_PROPERTIES},
    }
    objects: list[Any] = [RootObject(properties=root_props), GroupObject(GROUP)]
    n = recording.n_samples
    for name, (dtype, _, unit) in CHANNELS.items():
        data = np.ascontiguousarray(recording.channel(name), dtype=dtype)
        if data.shape != (n,):
            raise ValueError(f"channel '{name}' has shape {data.shape}, expected ({n},)")
        props = {"wf_increment": increment, "wf_start_offset": 0.0, "wf_samples": n, "unit_string": unit}
        objects.append(ChannelObject(GROUP, name, data, properties=props))
    with TdmsWriter(str(path)) as writer:
        writer.write_segment(objects)


def read_daq_tdms(path: str | Path, expected_rate_hz: float | None = None) -> DaqRecording:
    """Read and check a DAQ recording.

    ``expected_rate_hz`` is the campaign's ``daq.sample_rate_hz``; a channel sampled at another
    rate is an error (the ingest would otherwise mislabel every revolution's angle).
    """
    path = Path(path)
    if not path.is_file():
        raise RawFormatError(path, "does not exist")
    try:
        tdms = TdmsFile.read(str(path))
    except Exception as exc:  # nptdms raises many types for damaged files
        raise RawFormatError(
            path, f"is not a readable TDMS file: it is truncated or corrupt ({exc})"
        ) from exc
    props = dict(tdms.properties)
    groups = {g.name: g for g in tdms.groups()}
    if not props and not groups:
        raise RawFormatError(path, "holds no readable metadata: the file is truncated or corrupt")
    for key in FILE_PROPERTIES:
        if key not in props or not str(props[key]).strip():
            raise RawFormatError(path, "file property is missing", where=f"property '{key}'")
    if GROUP not in groups:
        found = ", ".join(sorted(groups)) or "none"
        raise RawFormatError(path, f"has no group '{GROUP}' (groups found: {found})")
    group = groups[GROUP]
    present = {c.name: c for c in group.channels()}
    missing = [name for name in CHANNELS if name not in present]
    if missing:
        raise RawFormatError(path, "is missing from group 'tire'", where=f"channel '{missing[0]}'")
    data: dict[str, np.ndarray] = {}
    rate: float | None = None
    for name, (dtype, kinds, unit) in CHANNELS.items():
        channel = present[name]
        try:
            values = channel[:]
        except Exception as exc:
            raise RawFormatError(
                path, f"cannot be read: the file is truncated or corrupt ({exc})", where=f"channel '{name}'"
            ) from exc
        values = np.asarray(values)
        if values.dtype.kind not in kinds:
            raise RawFormatError(
                path, f"has type {values.dtype}, expected {np.dtype(dtype).name}", where=f"channel '{name}'"
            )
        cprops = channel.properties
        increment = cprops.get("wf_increment")
        if increment is None or not float(increment) > 0:
            raise RawFormatError(
                path, "has no positive wf_increment (its sample period)", where=f"channel '{name}'"
            )
        channel_rate = 1.0 / float(increment)
        if rate is None:
            rate = channel_rate
        elif not math.isclose(channel_rate, rate, rel_tol=1e-6):
            raise RawFormatError(
                path,
                f"is sampled at {channel_rate:g} Hz, the other channels at {rate:g} Hz",
                where=f"channel '{name}'",
            )
        found_unit = str(cprops.get("unit_string", "")).strip()
        if name == "index":
            if found_unit not in _INDEX_UNITS:
                raise RawFormatError(
                    path, f"has unit '{found_unit}', expected none", where=f"channel '{name}'"
                )
        elif found_unit != unit:
            raise RawFormatError(
                path, f"has unit '{found_unit}', expected '{unit}'", where=f"channel '{name}'"
            )
        declared = cprops.get("wf_samples")
        if declared is not None and int(declared) > values.shape[0]:
            # A file cut at a segment boundary still parses; its declared length gives it away.
            raise RawFormatError(
                path,
                f"holds {values.shape[0]} samples but declares wf_samples = {int(declared)}: "
                "the file is truncated",
                where=f"channel '{name}'",
            )
        values = values.astype(dtype, copy=False)
        if values.dtype.kind == "f" and np.isinf(values).any():
            values = np.where(np.isinf(values), np.nan, values).astype(dtype)  # not a reading: a fault
        data[name] = values
    lengths = {name: values.shape[0] for name, values in data.items()}
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{name} {n}" for name, n in lengths.items())
        raise RawFormatError(
            path, f"channels have different lengths ({detail}): the file is truncated or damaged"
        )
    if lengths["ax"] == 0:
        raise RawFormatError(path, "holds no samples")
    assert rate is not None
    if expected_rate_hz is not None and not math.isclose(rate, expected_rate_hz, rel_tol=1e-6):
        raise RawFormatError(
            path,
            f"is sampled at {rate:g} Hz, but campaign.yaml says daq.sample_rate_hz = {expected_rate_hz:g}",
        )
    extra = {k: v for k, v in props.items() if k not in FILE_PROPERTIES and k != "name"}
    return DaqRecording(
        run_id=str(props["run_id"]),
        campaign_id=str(props["campaign_id"]),
        start_time=str(props["start_time"]),
        sensor_serial=str(props["sensor_serial"]),
        sample_rate_hz=rate,
        properties=extra,
        **data,
    )
