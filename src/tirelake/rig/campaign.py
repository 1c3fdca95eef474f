"""``campaign.yaml``: the campaign's own metadata, read and written exactly as the rig hands it over.

Every number a later step needs about the tire, the sensor or the two acquisition systems (radii,
pressure, friction, the DAQ and Flat-Trac rates, the encoder's counts per revolution) comes from
this file, never from a constant in the code: the next campaign has another tire and another rig
set-up. Unknown keys are kept as metadata and written back unchanged.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tirelake.errors import RawFormatError

FORMAT_ID = "intelligent-tire-campaign/1"

# (dotted key, type, check, what the check means) for every key the product relies on.
_POSITIVE = (lambda v: math.isfinite(v) and v > 0, "must be a positive, finite number")  # .inf is no rate
_REQUIRED: list[tuple[str, type | tuple[type, ...], Any]] = [
    ("format", str, (lambda v: v == FORMAT_ID, f"must be '{FORMAT_ID}'")),
    ("campaign_id", str, (lambda v: bool(v.strip()), "must not be empty")),
    ("tire.size", str, None),
    ("tire.unloaded_radius_m", (int, float), _POSITIVE),
    ("tire.liner_radius_m", (int, float), _POSITIVE),
    ("tire.nominal_pressure_kpa", (int, float), _POSITIVE),
    ("rig.machine", str, None),
    ("rig.surface", str, None),
    ("rig.friction_coefficient", (int, float), _POSITIVE),
    ("rig.force_sign_convention", str, (lambda v: v in ("SAE", "ISO"), "must be 'SAE' or 'ISO'")),
    ("sensor.kind", str, None),
    ("sensor.range_g", (int, float), _POSITIVE),
    ("sensor.axes", dict, None),
    ("daq.sample_rate_hz", (int, float), _POSITIVE),
    ("daq.encoder_counts_per_rev", int, _POSITIVE),
    ("flattrac.sample_rate_hz", (int, float), _POSITIVE),
]


@dataclass(frozen=True)
class TireSpec:
    size: str
    unloaded_radius_m: float
    liner_radius_m: float
    nominal_pressure_kpa: float


@dataclass(frozen=True)
class CampaignSpec:
    """The parsed ``campaign.yaml``. ``raw`` holds the whole document, unknown keys included."""

    campaign_id: str
    tire: TireSpec
    friction_coefficient: float
    force_sign_convention: str
    sensor_range_g: float
    sensor_axes: dict[str, str]
    daq_rate_hz: float
    encoder_counts_per_rev: int
    flattrac_rate_hz: float
    raw: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def daq_period_s(self) -> float:
        return 1.0 / self.daq_rate_hz

    @property
    def flattrac_period_s(self) -> float:
        return 1.0 / self.flattrac_rate_hz

    def to_document(self) -> dict[str, Any]:
        """The YAML document, with the typed fields written over the raw ones."""
        doc = copy.deepcopy(self.raw) if self.raw else {}
        doc["format"] = FORMAT_ID
        doc["campaign_id"] = self.campaign_id
        doc.setdefault("tire", {}).update(
            size=self.tire.size,
            unloaded_radius_m=self.tire.unloaded_radius_m,
            liner_radius_m=self.tire.liner_radius_m,
            nominal_pressure_kpa=self.tire.nominal_pressure_kpa,
        )
        doc.setdefault("rig", {}).update(
            friction_coefficient=self.friction_coefficient,
            force_sign_convention=self.force_sign_convention,
        )
        doc["rig"].setdefault("machine", "MTS Flat-Trac")
        doc["rig"].setdefault("surface", "120-grit sandpaper")
        doc.setdefault("sensor", {}).update(range_g=self.sensor_range_g, axes=dict(self.sensor_axes))
        doc["sensor"].setdefault("kind", "tri-axial MEMS accelerometer")
        doc.setdefault("daq", {}).update(
            sample_rate_hz=_plain_number(self.daq_rate_hz), encoder_counts_per_rev=self.encoder_counts_per_rev
        )
        doc.setdefault("flattrac", {}).update(sample_rate_hz=_plain_number(self.flattrac_rate_hz))
        return doc


def _plain_number(value: float) -> int | float:
    return int(value) if float(value).is_integer() else float(value)


def _lookup(doc: dict[str, Any], dotted: str) -> tuple[bool, Any]:
    node: Any = doc
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def parse_campaign_document(doc: Any, path: str | Path) -> CampaignSpec:
    """Check a loaded ``campaign.yaml`` document against the contract and type it."""
    if not isinstance(doc, dict):
        raise RawFormatError(path, "is not a YAML mapping of campaign metadata")
    for key, kind, check in _REQUIRED:
        found, value = _lookup(doc, key)
        if not found:
            raise RawFormatError(path, "required key is missing", where=f"key '{key}'")
        # bool is an int in Python; a flag is never a valid number here.
        if isinstance(value, bool) or not isinstance(value, kind):
            raise RawFormatError(path, f"has the wrong type {type(value).__name__}", where=f"key '{key}'")
        if check is not None:
            ok, meaning = check
            if not ok(value):
                raise RawFormatError(path, f"{meaning} (found {value!r})", where=f"key '{key}'")
    tire = doc["tire"]
    if tire["liner_radius_m"] >= tire["unloaded_radius_m"]:
        raise RawFormatError(
            path,
            "must be smaller than tire.unloaded_radius_m (the sensor sits inside the tire)",
            where="key 'tire.liner_radius_m'",
        )
    axes = {str(k): str(v) for k, v in doc["sensor"]["axes"].items()}
    return CampaignSpec(
        campaign_id=doc["campaign_id"],
        tire=TireSpec(
            size=tire["size"],
            unloaded_radius_m=float(tire["unloaded_radius_m"]),
            liner_radius_m=float(tire["liner_radius_m"]),
            nominal_pressure_kpa=float(tire["nominal_pressure_kpa"]),
        ),
        friction_coefficient=float(doc["rig"]["friction_coefficient"]),
        force_sign_convention=doc["rig"]["force_sign_convention"],
        sensor_range_g=float(doc["sensor"]["range_g"]),
        sensor_axes=axes,
        daq_rate_hz=float(doc["daq"]["sample_rate_hz"]),
        encoder_counts_per_rev=int(doc["daq"]["encoder_counts_per_rev"]),
        flattrac_rate_hz=float(doc["flattrac"]["sample_rate_hz"]),
        raw=copy.deepcopy(doc),
    )


def read_campaign_yaml(path: str | Path) -> CampaignSpec:
    """Read and check ``campaign.yaml``; a missing or malformed key names the key."""
    path = Path(path)
    if not path.is_file():
        raise RawFormatError(path, "does not exist: a campaign folder starts with its campaign.yaml")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        raise RawFormatError(
            path, f"is not valid YAML ({getattr(exc, 'problem', exc)})", where=where
        ) from exc
    except UnicodeDecodeError as exc:
        raise RawFormatError(path, "is not UTF-8 text") from exc
    return parse_campaign_document(doc, path)


def named_campaign(choice: str, root: Path | None = None) -> str:
    """The campaign id that ``choice`` names: a campaign id as it is, or a campaign folder (absolute,
    or relative to the working directory or ``root``, by default the project root that params.yaml
    paths are relative to), whose id is its own ``campaign.yaml``'s.

    Why a folder too: the DVC pipeline names its campaign by the folder it ingests
    (params.yaml ``ingest.campaign``), so every stage trains exactly the campaign it ingested, read
    from the campaign's metadata, however many others the lake holds. A folder without a
    campaign.yaml is an error that names it, not an id nobody has.
    """
    if root is None:
        from tirelake.config import project_root

        root = project_root()
    for folder in (Path(choice), root / choice):
        if folder.is_dir():
            return read_campaign_yaml(folder / "campaign.yaml").campaign_id
    return choice


def write_campaign_yaml(spec: CampaignSpec, path: str | Path) -> None:
    """Write ``campaign.yaml`` in the key order of the contract's example."""
    order = ["format", "campaign_id", "tire", "rig", "sensor", "daq", "flattrac"]
    doc = spec.to_document()
    ordered = {k: doc[k] for k in order if k in doc} | {k: v for k, v in doc.items() if k not in order}
    Path(path).write_text(yaml.safe_dump(ordered, sort_keys=False, allow_unicode=True), encoding="utf-8")
