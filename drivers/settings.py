"""The settings every driver's bench-file section shares (docs/reference.md §5).

A driver package owns its own settings model (``drivers/grbl/config.py``,
``drivers/hgc_config.py``, ...), derived from :class:`DeviceSettings` (or
:class:`StageSettings` for a stage), and registers it in
:mod:`drivers.registry`. This module holds only what they share: the strict
base, the transport rule, the serial bus, the travel check. It imports no
device module (and nothing of ``orthod``), so loading a bench file stays light.

The transport rule: a device section names either a ``bus`` (a serial URL
under ``buses:``, opened once and shared by every section that names it) or,
when its driver declares ``own_transport = True``, its own transport in its
own keys (e.g. ``url:`` for a network controller). A driver without its own
transport requires ``bus``; a driver with one may still accept a ``bus``
(e.g. a controller that talks over serial or TCP alike): its opener gets
the bus, or None.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Range = tuple[float, float]
Section = Literal["sensors", "encoders", "stage"]

#: bound of any travel limit, mm
MAX_TRAVEL_MM = 10_000.0


class Strict(BaseModel):
    """A settings model: unknown keys are errors, and so are inf and nan
    (``settle_s: .inf`` would wait forever)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def require_all(given: Mapping[str, object], needed: str, what: str) -> None:
    """Refuse a mapping that lacks any of the one-letter keys in ``needed``.

    ``what`` is the message's head (``"travel_mm needs x, y and z"``); the
    missing keys are appended, so every section words the refusal alike.
    """
    missing = set(needed) - set(given)
    if missing:
        raise ValueError(f"{what} (missing {sorted(missing)})")


def check_travel(v: dict[str, Range]) -> dict[str, Range]:
    """A ``travel_mm`` mapping: x, y and z, each [lower, upper] mm with lower < upper."""
    require_all(v, "xyz", "travel_mm needs x, y and z")
    for axis, (lo, hi) in v.items():
        if not lo < hi:
            raise ValueError(f"travel_mm.{axis}: lower limit must be below upper")
        if max(abs(lo), abs(hi)) > MAX_TRAVEL_MM:
            raise ValueError(
                f"travel_mm.{axis}: beyond ±{MAX_TRAVEL_MM:g} mm (no stage is that big)"
            )
    return v


class BusConfig(Strict):
    """One serial bus under ``buses:`` (a port, or a socket:// / rfc2217:// URL)."""

    port: str = Field(description="/dev/ttyUSB0, socket://127.0.0.1:5020, rfc2217://…")
    baudrate: int | None = Field(None, gt=0, description="default 9600; 115200 on a grbl bus")
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    timeout_s: float = Field(0.2, gt=0, le=60.0, description="bound on the wait for one reply")
    retries: int = Field(2, ge=0, le=20, description="retries of a transient failure")


class DeviceSettings(Strict):
    """The settings of one device section (``sensors``, ``encoders``, ``stage``).

    A driver's model adds ``driver: Literal["its-name"]`` (the tag the bench
    file gives, and its key in :mod:`drivers.registry`) and its own keys. A
    driver on a serial bus declares ``bus: str`` (required); one with its own
    transport sets ``own_transport = True`` and declares its transport keys.
    """

    #: the driver's tag (each model narrows it to ``Literal["its-name"]``)
    driver: str
    #: the bus this section talks over (a name under ``buses:``); None: its own transport
    bus: str | None = None
    #: True: the driver reaches its device by its own transport (e.g. ``url:``), so
    #: ``bus`` may be left out; False: ``bus`` is required
    own_transport: ClassVar[bool] = False
    #: the bus's baud rate when the bench file gives none (None: the bus's default)
    default_baudrate: ClassVar[int | None] = None

    def endpoint(self) -> str | None:
        """Where a device with its own transport is reached (e.g. its ``url``), for
        logs and traceability; None for a device on a bus (the bus says)."""
        return None

    @model_validator(mode="after")
    def _transport_named(self) -> DeviceSettings:
        if self.bus is None and not self.own_transport:
            raise ValueError("bus: required (this driver talks over a bus named under buses:)")
        return self


class SensorsSettings(DeviceSettings):
    """What every ``sensors`` section has besides its driver's own keys."""

    sample_period_s: float = Field(
        0.0,
        ge=0,
        le=3600,
        allow_inf_nan=False,
        description="spacing of the reads of a point, s (the sensors' own update period); "
        "0: reads back to back",
    )

    def resolution_mm(self) -> float:
        """mm of one step of a reading (the estimator's floor); 0.0: not known."""
        return 0.0


class StageSettings(DeviceSettings):
    """What every stage section has besides its driver's own keys.

    ``feed_mm_min`` is the feed of every measurement move (mm/min);
    ``travel_mm`` the box (machine coordinates, mm) orthod keeps every target
    in; ``home_on_start`` homes before the first move.

    ``travel_mm`` is required, unless the driver declares
    ``travel_from_controller = True``: its controller states the box it
    accepts moves in (``Stage.limits().box_mm``: Zaber's ``limit.min``/
    ``limit.max``, Klipper's ``axis_minimum``/``axis_maximum``), and a section
    that leaves ``travel_mm`` out takes that box. Such a stage's
    ``Stage.travel_mm`` is the controller's box (read on first use).
    """

    feed_mm_min: float = Field(300.0, gt=0, le=100_000.0)
    travel_mm: dict[Literal["x", "y", "z"], Range] | None = None
    home_on_start: bool = False
    #: True: a section may leave travel_mm out, the controller's own box is the travel
    travel_from_controller: ClassVar[bool] = False

    @field_validator("travel_mm")
    @classmethod
    def _travel(cls, v: dict[str, Range] | None) -> dict[str, Range] | None:
        return None if v is None else check_travel(v)

    @model_validator(mode="after")
    def _travel_given(self) -> StageSettings:
        if self.travel_mm is None and not self.travel_from_controller:
            raise ValueError(
                "travel_mm: required (this controller does not state the box it accepts moves in)"
            )
        return self
