"""Bench-file settings of ``grbl`` (:class:`drivers.grbl.stage.GrblStage`).

A three-axis stepper stage under a GRBL 1.1 controller on a serial bus
(115200 8N1 unless the bus says otherwise). Every key but ``driver`` and
``bus`` is the shared stage section (:class:`drivers.settings.StageSettings`).
"""

from __future__ import annotations

from typing import ClassVar, Literal

from drivers.settings import StageSettings


class GrblConfig(StageSettings):
    driver: Literal["grbl"]
    bus: str

    #: GRBL 1.1 talks at 115200 baud; the bus uses it when the bench file gives none
    default_baudrate: ClassVar[int | None] = 115200
