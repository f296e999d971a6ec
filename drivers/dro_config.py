"""Bench-file settings of ``dro-ascii`` (:mod:`drivers.dro`): the rulers read through a
DRO box's ASCII line. Light: imports no device code."""

from __future__ import annotations

from typing import Literal

from drivers.settings import DeviceSettings


class DroAsciiConfig(DeviceSettings):
    driver: Literal["dro-ascii"]
    bus: str
