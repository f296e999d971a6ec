"""Bench-file settings of ``modbus-counter`` (:mod:`drivers.counter`): the rulers on a
Modbus RTU counter module. Light: imports no device code."""

from __future__ import annotations

import itertools
from typing import Literal

from pydantic import ConfigDict, Field, field_validator

from drivers.settings import DeviceSettings, Strict, require_all


class CounterChannel(Strict):
    # "register" would shadow ABCMeta.register on a pydantic model: keep the
    # file's key, store it under another name.
    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    first_register: int = Field(alias="register", ge=0, le=65534)


class ModbusCounterConfig(DeviceSettings):
    driver: Literal["modbus-counter"]
    bus: str
    device_id: int = Field(1, ge=1, le=247)
    function: Literal[3, 4] = 3
    word_order: Literal["little", "big"] = Field(
        "little", description="little: first register is the low word (Advantech)"
    )
    counts_per_mm: float = Field(gt=0)
    channels: dict[Literal["x", "y", "z"], CounterChannel]

    @field_validator("channels")
    @classmethod
    def _three(cls, v: dict[str, CounterChannel]) -> dict[str, CounterChannel]:
        require_all(v, "xyz", "encoders x, y and z are all needed")
        # Each count occupies two registers; overlapping pairs would read one
        # ruler's high word as another's low word.
        pairs = sorted((c.first_register, axis) for axis, c in v.items())
        for (r1, a1), (r2, a2) in itertools.pairwise(pairs):
            if r2 < r1 + 2:
                raise ValueError(
                    f"{a1} (registers {r1}-{r1 + 1}) and {a2} (from {r2}) overlap: "
                    "each count takes two registers"
                )
        if pairs[-1][0] + 2 - pairs[0][0] > 125:
            raise ValueError("the registers span more than one request can read (125)")
        return v
