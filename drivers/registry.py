"""The one registry of drivers: a bench file's ``driver:`` tag -> its section, its
settings model and its opener.

Adding a driver is one line in :data:`DRIVERS`::

    "name": Registration("stage", "drivers.name.config:NameConfig", "drivers.name.stage:NameStage.from_config"),

- ``section``: the bench-file section the driver serves (``sensors``, ``encoders``
  or ``stage``); the device it opens implements that section's interface of
  :mod:`drivers.base` (:class:`~drivers.base.DisplacementSensors`,
  :class:`~drivers.base.LinearEncoders`, :class:`~drivers.base.Stage`).
- ``settings``: ``"module:Model"``, the driver's own settings model, a
  :class:`drivers.settings.DeviceSettings` (a stage's: a
  :class:`~drivers.settings.StageSettings`) whose ``driver`` field is
  ``Literal["name"]``. The module must stay light (pydantic and
  :mod:`drivers.settings` only, no device or transport code): every bench file
  that is loaded imports it.
- ``opener``: ``"module:callable"``, called as ``opener(settings, bus)`` when a
  bench is opened, ``bus`` being the section's :class:`drivers.bus.Bus` owner
  (already open, shared with every section on it), or None for a driver with
  its own transport (``own_transport = True``) whose section names no bus.
  It returns the device; it moves nothing and, for a stage, need not talk to
  the controller yet (the stage connects on its first ``connect``/move).

Both are named by string, not imported: loading a bench file imports only
the settings modules, and a device's module (and its transport libraries)
is imported when a bench is opened. Nothing here imports a driver module
at import time, so the registry is in no import circle
(``tests/test_driver_imports.py`` pins that for every module of ``drivers``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.settings import DeviceSettings, Section


@dataclass(frozen=True)
class Registration:
    """One driver: its section, its settings model and its opener (``"module:attr"`` each)."""

    section: Section
    settings: str
    opener: str


# fmt: off
#: driver tag -> Registration: the one place a driver is registered (one line each)
DRIVERS: dict[str, Registration] = {
    "hgc-modbus-ai": Registration("sensors", "drivers.hgc_config:HgcModbusAiConfig", "drivers.hgc:HgcModbusAi.from_config"),
    "modbus-counter": Registration("encoders", "drivers.counter_config:ModbusCounterConfig", "drivers.counter:ModbusCounter.from_config"),
    "dro-ascii": Registration("encoders", "drivers.dro_config:DroAsciiConfig", "drivers.dro:DroAscii.from_config"),
    "grbl": Registration("stage", "drivers.grbl.config:GrblConfig", "drivers.grbl.stage:GrblStage.from_config"),
    "klipper": Registration("stage", "drivers.klipper.config:KlipperConfig", "drivers.klipper.stage:KlipperStage.from_config"),
    "zaber": Registration("stage", "drivers.zaber.config:ZaberConfig", "drivers.zaber.stage:ZaberStage.from_config"),
}
# fmt: on


def resolve(path: str) -> Any:
    """The object ``"package.module:Name.attr"`` names (importing the module)."""
    module_name, _, qualname = path.partition(":")
    obj: Any = importlib.import_module(module_name)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def settings_model(driver: str) -> type[DeviceSettings]:
    """The settings model of ``driver`` (KeyError for an unknown tag)."""
    model = resolve(DRIVERS[driver].settings)
    if not (isinstance(model, type) and issubclass(model, DeviceSettings)):
        raise TypeError(f"driver {driver!r}: {DRIVERS[driver].settings} is no DeviceSettings")
    return model


def section_models(section: Section) -> tuple[type[DeviceSettings], ...]:
    """The settings models of every driver of ``section``, in registry order."""
    return tuple(settings_model(d) for d, r in DRIVERS.items() if r.section == section)


def opener(driver: str) -> Callable[[Any, Any], object]:
    """The opener of ``driver``: ``opener(settings, bus_or_None) -> device``."""
    fn = resolve(DRIVERS[driver].opener)
    if not callable(fn):
        raise TypeError(f"driver {driver!r}: {DRIVERS[driver].opener} is not callable")
    opened: Callable[[Any, Any], object] = fn
    return opened
