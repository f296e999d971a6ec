"""Open a hardware bench from its bench file: one :class:`Bus` per named bus, then the devices.

Devices that name the same bus share one owner (and so one lock and one
port), as the analog-input and counter modules share one RS-485 line. A
device whose driver has its own transport (``own_transport``, e.g. ``url:``)
and names no bus gets None for its bus and opens its own connection. Each
device is built by its driver's opener in :mod:`drivers.registry`.
Nothing moves and nothing is unlocked here: the stage's ports are opened,
the stage itself connects (banner, unlock or home) on its first move.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from drivers import registry
from drivers.base import Bench, DisplacementSensors, LinearEncoders, Stage
from drivers.bus import DEFAULT_BAUDRATE, Bus, WireLog
from drivers.config import HardwareBenchSettings
from drivers.settings import BusConfig, DeviceSettings


def open_device(section: DeviceSettings, bus: Bus | None) -> object:
    """The device of one bench-file section, from its driver's registered opener.

    ``bus`` is the section's open bus (None: the driver's own transport).
    """
    return registry.opener(section.driver)(section, bus)


def _misregistered(section: DeviceSettings, device: object, what: str) -> TypeError:
    return TypeError(
        f"driver {section.driver!r} opened a {type(device).__name__}, not {what} "
        "(see drivers/registry.py)"
    )


def make_bus(
    name: str,
    cfg: BusConfig,
    *,
    default_baudrate: int | None = None,
    wire_log: WireLog | None = None,
    on_retry: Callable[[dict[str, Any]], object] | None = None,
) -> Bus:
    """A bus owner from its bench-file settings; without a ``baudrate`` there, the
    devices' ``default_baudrate`` (GRBL: 115200), else 9600."""
    baudrate = cfg.baudrate or default_baudrate or DEFAULT_BAUDRATE
    return Bus(
        name,
        cfg.port,
        baudrate=baudrate,
        parity=cfg.parity,
        stopbits=cfg.stopbits,
        timeout_s=cfg.timeout_s,
        retries=cfg.retries,
        wire_log=wire_log,
        on_retry=on_retry,
    )


def open_hardware_bench(
    cfg: HardwareBenchSettings,
    *,
    wire_log: str | None = None,
    on_retry: Callable[[dict[str, Any]], object] | None = None,
) -> Bench:
    """Open the ports of a real bench and build its devices; ``Bench.close`` closes them.

    ``wire_log`` (a file path; else the bench's ``wire_log`` setting) records
    every frame of every bus. ``on_retry`` receives one dict per retried
    request (see :class:`drivers.bus.Bus`). Raises TransportError naming the
    bus and port when a port cannot be opened; ports opened until then are
    closed again.
    """
    log_path = wire_log or cfg.wire_log
    log = WireLog(log_path) if log_path else None
    sections = [s for s in (cfg.sensors, cfg.encoders, cfg.stage) if s is not None]
    defaults: dict[str, int | None] = {}
    for section in sections:
        if section.bus is not None:  # else the driver's own transport
            defaults[section.bus] = defaults.get(section.bus) or section.default_baudrate
    buses: dict[str, Bus] = {}

    def close_all() -> None:
        for bus in buses.values():
            bus.close()
        if log is not None:
            log.close()

    try:
        for name in sorted(defaults):
            bus = make_bus(
                name,
                cfg.buses[name],
                default_baudrate=defaults[name],
                wire_log=log,
                on_retry=on_retry,
            )
            buses[name] = bus
            bus.open()

        def bus_of(section: DeviceSettings) -> Bus | None:
            return buses[section.bus] if section.bus is not None else None

        sensors: DisplacementSensors | None = None
        encoders: LinearEncoders | None = None
        stage: Stage | None = None
        if cfg.sensors is not None:
            device = open_device(cfg.sensors, bus_of(cfg.sensors))
            if not isinstance(device, DisplacementSensors):
                raise _misregistered(cfg.sensors, device, "displacement sensors")
            sensors = device
        if cfg.encoders is not None:
            device = open_device(cfg.encoders, bus_of(cfg.encoders))
            if not isinstance(device, LinearEncoders):
                raise _misregistered(cfg.encoders, device, "linear encoders")
            encoders = device
        if cfg.stage is not None:
            device = open_device(cfg.stage, bus_of(cfg.stage))
            if not isinstance(device, Stage):
                raise _misregistered(cfg.stage, device, "a stage")
            stage = device
    except BaseException:
        close_all()
        raise
    return Bench(
        name=cfg.name,
        sensors=sensors,
        encoders=encoders,
        stage=stage,
        sensor_resolution_mm=sensors.resolution_mm if sensors is not None else 0.0,
        closers=[close_all],
    )
