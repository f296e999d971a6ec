"""Traceability of a run: what measured, with what, by whom, when (results.json ``meta``).

Built from the resolved campaign (as stored in the run's campaign.yaml, its
bench inlined), the files it came from and the run's start and end, so that
the report can rebuild it for a run that has no results.json. Nothing here
touches a device.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from orthod import __version__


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
