"""Bench-file settings of ``hgc-modbus-ai`` (:mod:`drivers.hgc`): three HG-C sensors
on a Modbus RTU analog-input module. Light: imports no device code."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from drivers.analog import (
    ChannelScale,
    check_input_range_v,
    check_model,
    preset_scale,
    reading_resolution_mm,
)
from drivers.settings import Range, SensorsSettings, Strict, require_all


class HgcChannel(Strict):
    channel: int = Field(ge=0, le=15)
    model: str | None = None
    mm_per_volt: float | None = None
    offset_mm: float | None = None
    sign: Literal[1, -1] = 1

    _model = field_validator("model")(
        classmethod(lambda cls, v: None if v is None else check_model(v))
    )

    @model_validator(mode="after")
    def _scale_given(self) -> HgcChannel:
        if self.model is None and (self.mm_per_volt is None or self.offset_mm is None):
            raise ValueError("give a model preset, or both mm_per_volt and offset_mm")
        if self.mm_per_volt is not None and self.mm_per_volt == 0:
            raise ValueError("mm_per_volt must not be 0")
        return self

    def scale(self) -> ChannelScale:
        base = preset_scale(self.model) if self.model else ChannelScale(1.0, 0.0)
        return ChannelScale(
            mm_per_volt=self.mm_per_volt if self.mm_per_volt is not None else base.mm_per_volt,
            offset_mm=self.offset_mm if self.offset_mm is not None else base.offset_mm,
            sign=self.sign,
        )


class HgcModbusAiConfig(SensorsSettings):
    driver: Literal["hgc-modbus-ai"]
    bus: str
    device_id: int = Field(1, ge=1, le=247)
    function: Literal[3, 4] = 3
    encoding: Literal["offset-binary", "twos-complement"] = "offset-binary"
    input_range_v: Range = (-5.0, 5.0)
    sample_period_s: float = Field(
        0.0,
        ge=0,
        le=3600,
        allow_inf_nan=False,
        description="the module's conversion period over all channels, s (ADAM-4017+ "
        "class: 0.1); a read sooner returns the previous conversion, so the reads of a "
        "point are spaced by it. 0: every read is taken as new (reads back to back)",
    )
    channels: dict[Literal["a", "b", "c"], HgcChannel]

    _input_range = field_validator("input_range_v")(
        classmethod(lambda cls, v: check_input_range_v(v))
    )

    @field_validator("channels")
    @classmethod
    def _three(cls, v: dict[str, HgcChannel]) -> dict[str, HgcChannel]:
        require_all(v, "abc", "sensors a, b and c are all needed")
        chans = [c.channel for c in v.values()]
        if len(set(chans)) != len(chans):
            raise ValueError("two sensors on the same channel")
        return v

    def resolution_mm(self) -> float:
        """mm per ADC count of the coarsest channel (see :func:`reading_resolution_mm`)."""
        scales = [c.scale() for c in self.channels.values()]
        return reading_resolution_mm(self.encoding, self.input_range_v, scales)
