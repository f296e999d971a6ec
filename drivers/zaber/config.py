"""Bench-file settings of ``zaber`` (:class:`drivers.zaber.stage.ZaberStage`, docs/reference.md §12).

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
      travel_mm: {x: [0, 50], y: [0, 50], z: [0, 50]}   # inside limit.min..limit.max
      home_on_start: false
      checksums: false

Three devices on one daisy chain (devices 1, 2, 3, axis 1 each) or three
axes of one controller (device 1, axes 1, 2, 3): the ``axes`` mapping says
which. Zaber's ASCII settings state positions in microsteps but not the
length of one (it is the peripheral's: lead screw and step angle over the
microstep resolution, on its datasheet), so ``microstep_mm`` is required.
Every other key is the shared stage section (:class:`drivers.settings.StageSettings`).
This module stays light (pydantic and :mod:`drivers.settings` only).
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field, field_validator

from drivers.settings import StageSettings, Strict, require_all

#: Zaber ASCII's default baud rate (firmware 7: 115200 8N1)
ZABER_BAUDRATE = 115200


class ZaberAxisConfig(Strict):
    device: int = Field(ge=1, le=99, description="device address on the chain (1-99)")
    axis: int = Field(
        1, ge=1, le=9, description="axis number on the device (1 on a one-axis device)"
    )
    microstep_mm: float = Field(
        gt=0, le=1.0, description="length of one microstep, mm (the stage's datasheet)"
    )


class ZaberConfig(StageSettings):
    driver: Literal["zaber"]
    bus: str
    axes: dict[Literal["x", "y", "z"], ZaberAxisConfig]
    checksums: bool = Field(False, description="append the protocol's LRC to every command")

    #: Zaber ASCII talks at 115200 baud; the bus uses it when the bench file gives none
    default_baudrate: ClassVar[int | None] = ZABER_BAUDRATE
    #: SPEC §12: travel_mm is optional; the devices' limit.min..limit.max is the box
    travel_from_controller: ClassVar[bool] = True

    @field_validator("axes")
    @classmethod
    def _three(cls, v: dict[str, ZaberAxisConfig]) -> dict[str, ZaberAxisConfig]:
        require_all(v, "xyz", "axes x, y and z are all needed")
        seen: dict[tuple[int, int], str] = {}
        for name, ax in sorted(v.items()):
            key = (ax.device, ax.axis)
            if key in seen:
                raise ValueError(
                    f"{seen[key]} and {name} are both device {ax.device} axis {ax.axis}"
                )
            seen[key] = name
        return v
