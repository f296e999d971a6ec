"""Traceability of a run: what measured, with what, by whom, when (results.json ``meta``).

Built from the resolved campaign (as stored in the run's campaign.yaml, its
bench inlined), the files it came from and the run's start and end, so that
the report can rebuild it for a run that has no results.json. Nothing here
touches a device.

:func:`traceability` writes the record as a mapping (results.json keeps the
campaign's own order of its ``meta`` keys); readers take it as
:class:`RunMeta` (:func:`parse_meta`), every field optional, since a file
written by an older orthod may lack what was added since.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from orthod import __version__

#: a number as written: an int stays an int (``20 °C``, not ``20.0 °C``)
Number = int | float


class _MetaRecord(BaseModel):
    """Base of the meta records: attributes by their JSON key; keys not named
    here are kept (a newer orthod's file read by an older one)."""

    model_config = ConfigDict(extra="allow")


class FileRef(_MetaRecord):
    """A settings file: its document's name, the file's name and SHA-256 (hex)."""

    name: str | None = None
    file: str | None = None
    sha256: str | None = None


class BenchRef(FileRef):
    """The bench file, and the SHA-256 of the bench settings as the run used them."""

    settings_sha256: str | None = None


class SensorChannel(_MetaRecord):
    """One sensor's analog channel: its effective scale and identity."""

    channel: int | None = None
    model: str | None = None
    mm_per_volt: float | None = None
    offset_mm: float | None = None
    sign: int | None = None
    make: str | None = None
    serial: str | None = None
    certificate: str | None = None
    calibrated_on: str | None = None


class DeviceSensors(_MetaRecord):
    """The sensors: a simulated bench's model and noise (mm per read), or a
    hardware bench's driver, port, device and channels."""

    model: str | None = None
    noise_sd_mm: float | None = None
    driver: str | None = None
    port: str | None = None
    device_id: int | str | None = None
    channels: dict[str, SensorChannel] = Field(default_factory=dict)
    module: dict[str, str] | None = None


class DeviceEncoders(_MetaRecord):
    """The encoders: a simulated bench's resolution (mm), or driver, port and axes."""

    resolution_mm: float | None = None
    driver: str | None = None
    port: str | None = None
    device_id: int | str | None = None
    counts_per_mm: Number | None = None
    axes: dict[str, dict[str, str]] = Field(default_factory=dict)


class DeviceStage(_MetaRecord):
    driver: str | None = None
    port: str | None = None
    make: str | None = None
    model: str | None = None
    serial: str | None = None


class Devices(_MetaRecord):
    """:func:`devices_record`: ``kind`` simulated (with its seed) or hardware."""

    kind: str | None = None
    seed: int | None = None
    sensors: DeviceSensors | None = None
    encoders: DeviceEncoders | None = None
    stage: DeviceStage | None = None
    identity: dict[str, Any] | None = None


class Conditions(_MetaRecord):
    """The campaign's ``meta`` (orthod.config.CampaignMeta): who, where, what conditions."""

    operator: str | None = None
    stage: str | None = None
    artifact: str | None = None
    location: str | None = None
    temperature_c: Number | None = None
    humidity_pct: Number | None = None
    notes: str | None = None
    labels: dict[str, str] = Field(default_factory=dict)


class RunTimes(_MetaRecord):
    started_utc: str | None = None  # ISO 8601, UTC
    ended_utc: str | None = None


class RunMeta(_MetaRecord):
    """results.json ``meta`` as read (see :func:`traceability`)."""

    orthod_version: str | None = None
    campaign: FileRef = Field(default_factory=FileRef)
    bench: BenchRef = Field(default_factory=BenchRef)
    devices: Devices = Field(default_factory=Devices)
    conditions: Conditions = Field(default_factory=Conditions)
    run: RunTimes = Field(default_factory=RunTimes)


def parse_meta(data: dict[str, Any], source: str = "meta") -> RunMeta:
    """A ``meta`` mapping as :class:`RunMeta`; ValueError naming ``source`` and the
    first field of the wrong type."""
    try:
        return RunMeta.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        raise ValueError(f"{source}: {loc}: {err['msg']}") from None


def sha256_file(path: Path | None) -> str | None:
    """SHA-256 (hex) of a file's bytes; None when there is no readable file."""
    if path is None:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def sha256_data(data: Any) -> str:
    """SHA-256 of a mapping's canonical JSON (sorted keys): the same settings, the same hash."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def file_record(path: Path | None) -> dict[str, Any] | None:
    """``{"file": name, "sha256": hex}`` of a file, or None."""
    digest = sha256_file(path)
    if path is None or digest is None:
        return None
    return {"file": Path(path).name, "sha256": digest}


def _identity(node: Any) -> dict[str, Any]:
    return {k: v for k, v in (node or {}).items() if v is not None}


def devices_record(bench: dict[str, Any]) -> dict[str, Any]:
    """The bench's devices: drivers, addresses, calibration data and identities.

    Hardware: each sensor's channel, model and effective scale (mm per volt,
    offset, sign: the analog chain's calibration), the encoders' counts per
    mm, the stage's driver and port; a simulated bench: its seed and models.
    Identities (serial, certificate, date) where ``bench.identity`` gives them.
    """
    from orthod.config import BenchConfig

    try:
        cfg = BenchConfig.model_validate(bench)
    except Exception:
        return {"kind": "unknown (the bench in campaign.yaml does not validate)"}
    ident = cfg.identity.model_dump(exclude_none=True) if cfg.identity is not None else {}
    if cfg.sim is not None:
        sim = cfg.sim
        return {
            "kind": "simulated",
            "seed": sim.seed,
            "sensors": {
                "model": sim.sensors.model,
                "noise_sd_mm": sim.sensors.noise_sd_mm,
            },
            "encoders": {"resolution_mm": sim.encoders.resolution_mm},
            "identity": ident,
        }
    out: dict[str, Any] = {"kind": "hardware"}
    ports = {name: bus.port for name, bus in cfg.buses.items()}
    if cfg.sensors is not None:
        s = cfg.sensors
        channels = {}
        for name, ch in s.channels.items():
            scale = ch.scale()
            channels[name] = {
                "channel": ch.channel,
                "model": ch.model,
                "mm_per_volt": scale.mm_per_volt,
                "offset_mm": scale.offset_mm,
                "sign": scale.sign,
                **_identity(ident.get("sensors", {}).get(name)),
            }
        out["sensors"] = {
            "driver": s.driver,
            "port": ports.get(s.bus) if s.bus is not None else s.endpoint(),
            "device_id": getattr(s, "device_id", None),
            "channels": channels,
            **({"module": ident["module"]} if ident.get("module") else {}),
        }
    if cfg.encoders is not None:
        e = cfg.encoders
        out["encoders"] = {
            "driver": e.driver,
            "port": ports.get(e.bus) if e.bus is not None else e.endpoint(),
            "device_id": getattr(e, "device_id", None),
            "counts_per_mm": getattr(e, "counts_per_mm", None),
            "axes": {ax: _identity(v) for ax, v in ident.get("encoders", {}).items()},
        }
    if cfg.stage is not None:
        out["stage"] = {
            "driver": cfg.stage.driver,
            "port": (
                ports.get(cfg.stage.bus) if cfg.stage.bus is not None else cfg.stage.endpoint()
            ),
            **_identity(ident.get("stage")),
        }
    return out


def traceability(
    campaign: dict[str, Any],
    *,
    campaign_file: dict[str, Any] | None,
    bench_file: dict[str, Any] | None,
    started_utc: str | None,
    ended_utc: str | None,
) -> dict[str, Any]:
    """results.json ``meta`` (see module); ``*_file`` as :func:`file_record` gives them."""
    raw = campaign.get("bench")
    bench: dict[str, Any] = raw if isinstance(raw, dict) else {}
    return {
        "orthod_version": __version__,
        "campaign": {"name": campaign.get("name"), **(campaign_file or {})},
        "bench": {
            "name": bench.get("name"),
            **(bench_file or {}),
            "settings_sha256": sha256_data(bench),
        },
        "devices": devices_record(bench),
        "conditions": dict(campaign.get("meta") or {}),
        "run": {"started_utc": started_utc, "ended_utc": ended_utc},
    }


def start_event_fields(campaign_path: Path | None, bench_path: Path | None) -> dict[str, Any]:
    """What the run's start event records, so a run without results keeps it too."""
    return {
        "orthod_version": __version__,
        "campaign_file": file_record(campaign_path),
        "bench_file": file_record(bench_path),
    }
