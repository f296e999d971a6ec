"""The bench-file settings of a Zaber stage (docs/reference.md §12, ``driver: zaber``).

::

    buses: {zaber: {port: /dev/ttyUSB1, baudrate: 115200}}
    stage:
      driver: zaber
      bus: zaber
      axes:            # device and axis number of each stage axis, and its microstep
        x: {device: 1, axis: 1, microstep_mm: 0.000047625}
        y: {device: 2, axis: 1, microstep_mm: 0.000047625}
        z: {device: 3, axis: 1, microstep_mm: 0.000047625}
      feed_mm_min: 300
      travel_mm: {x: [0, 50], y: [0, 50], z: [0, 50]}   # optional: limit.min/max
      home_on_start: false
      checksums: false

Three devices on one daisy chain (devices 1, 2, 3, axis 1 each) or three
axes of one controller (device 1, axes 1, 2, 3): the ``axes`` mapping says
which. Zaber's ASCII settings state positions in microsteps but not the
length of one (it is the peripheral's: lead screw and step angle over the
microstep resolution, on its datasheet), so ``microstep_mm`` is required.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from drivers.zaber.protocol import ZABER_BAUDRATE

if TYPE_CHECKING:
    from drivers.bus import Bus
    from drivers.zaber.stage import ZaberStage


Range = tuple[float, float]
#: bound of any travel limit, mm (as every stage section's)
MAX_TRAVEL_MM = 10_000.0


class _Strict(BaseModel):
    # unknown keys are errors, and so are inf and nan
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def _check_travel(v: dict[str, Range]) -> dict[str, Range]:
    missing = set("xyz") - set(v)
    if missing:
        raise ValueError(f"travel_mm needs x, y and z (missing {sorted(missing)})")
    for axis, (lo, hi) in v.items():
        if not lo < hi:
            raise ValueError(f"travel_mm.{axis}: lower limit must be below upper")
        if max(abs(lo), abs(hi)) > MAX_TRAVEL_MM:
            raise ValueError(
                f"travel_mm.{axis}: beyond ±{MAX_TRAVEL_MM:g} mm (no stage is that big)"
            )
    return v


class ZaberAxisConfig(_Strict):
    device: int = Field(ge=1, le=99, description="device address on the chain (1-99)")
    axis: int = Field(
        1, ge=1, le=9, description="axis number on the device (1 on a one-axis device)"
    )
    microstep_mm: float = Field(
        gt=0, le=1.0, description="length of one microstep, mm (the stage's datasheet)"
    )


class ZaberConfig(_Strict):
    driver: Literal["zaber"]
    bus: str
    axes: dict[Literal["x", "y", "z"], ZaberAxisConfig]
    feed_mm_min: float = Field(
        300.0,
        gt=0,
        le=100_000.0,
        description="the bench's intended feed; Zaber devices move at their own maxspeed "
        "(the driver never writes device settings): a feed above it gets a warning",
    )
    travel_mm: dict[Literal["x", "y", "z"], Range] | None = Field(
        None, description="accepted box, mm; default: each axis's limit.min..limit.max"
    )
    home_on_start: bool = Field(False, description="home every axis when the stage connects")
    checksums: bool = Field(False, description="append the protocol's LRC to every command")

    #: Zaber ASCII talks at 115200 baud (firmware 7 default)
    default_baudrate: ClassVar[int | None] = ZABER_BAUDRATE

    @field_validator("travel_mm")
    @classmethod
    def _travel(cls, v: dict[str, Range] | None) -> dict[str, Range] | None:
        return None if v is None else _check_travel(v)

    @field_validator("axes")
    @classmethod
    def _three(cls, v: dict[str, ZaberAxisConfig]) -> dict[str, ZaberAxisConfig]:
        missing = set("xyz") - set(v)
        if missing:
            raise ValueError(f"axes x, y and z are all needed (missing {sorted(missing)})")
        seen: dict[tuple[int, int], str] = {}
        for name, ax in sorted(v.items()):
            key = (ax.device, ax.axis)
            if key in seen:
                raise ValueError(
                    f"{seen[key]} and {name} are both device {ax.device} axis {ax.axis}"
                )
            seen[key] = name
        return v

    def open(self, bus: Bus) -> ZaberStage:
        from drivers.zaber.stage import ZaberStage

        return ZaberStage.from_config(self, bus)
