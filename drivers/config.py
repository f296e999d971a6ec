"""Bench-file settings of the real drivers (docs/reference.md §5): buses and devices.

Each device model is tagged by ``driver``; an unknown driver is a
validation error naming the field.

This file is the one place to add a driver: write its settings model here
(a ``driver`` Literal tag, ``bus``, and an ``open(bus)`` that builds the
device), and add the model to its section's union at the bottom. The tags
the bench file accepts (:data:`KNOWN_DRIVERS`) and the dispatch that opens a
bench (:mod:`drivers.hardware_bench`) follow from those unions. Device modules are
imported only when a bench is opened, so loading a bench file stays light.
"""

from __future__ import annotations

import itertools
import types
from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.analog import (
    ChannelScale,
    check_input_range_v,
    check_model,
    preset_scale,
    reading_resolution_mm,
)

if TYPE_CHECKING:
    from drivers.bus import Bus
    from drivers.counter import ModbusCounter
    from drivers.dro import DroAscii
    from drivers.grbl import GrblStage
    from drivers.hgc import HgcModbusAi


class _Strict(BaseModel):
    # inf and nan are not settings: `settle_s: .inf` would wait forever
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


Range = tuple[float, float]


def _require_all(given: Mapping[str, object], needed: str, what: str) -> None:
    """Refuse a mapping that lacks any of the one-letter keys in ``needed``.

    ``what`` is the message's head (``"travel_mm needs x, y and z"``); the
    missing keys are appended, so every section words the refusal alike.
    """
    missing = set(needed) - set(given)
    if missing:
        raise ValueError(f"{what} (missing {sorted(missing)})")


class _Device(_Strict):
    """The settings of one device section (``sensors``, ``encoders``, ``stage``)."""

    #: the bus's baud rate when the bench file gives none (None: the bus's default)
    default_baudrate: ClassVar[int | None] = None


class BusConfig(_Strict):
    port: str = Field(description="/dev/ttyUSB0, socket://127.0.0.1:5020, rfc2217://…")
    baudrate: int | None = Field(None, gt=0, description="default 9600; 115200 on a grbl bus")
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    timeout_s: float = Field(0.2, gt=0, le=60.0, description="bound on the wait for one reply")
    retries: int = Field(2, ge=0, le=20, description="retries of a transient failure")


class HgcChannel(_Strict):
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


class HgcModbusAiConfig(_Device):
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
        _require_all(v, "abc", "sensors a, b and c are all needed")
        chans = [c.channel for c in v.values()]
        if len(set(chans)) != len(chans):
            raise ValueError("two sensors on the same channel")
        return v

    def resolution_mm(self) -> float:
        """mm per ADC count of the coarsest channel (see :func:`reading_resolution_mm`)."""
        scales = [c.scale() for c in self.channels.values()]
        return reading_resolution_mm(self.encoding, self.input_range_v, scales)

    def open(self, bus: Bus) -> HgcModbusAi:
        from drivers.hgc import HgcModbusAi

        return HgcModbusAi.from_config(self, bus)


class CounterChannel(_Strict):
    # "register" would shadow ABCMeta.register on a pydantic model: keep the
    # file's key, store it under another name.
    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    first_register: int = Field(alias="register", ge=0, le=65534)


class ModbusCounterConfig(_Device):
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
        _require_all(v, "xyz", "encoders x, y and z are all needed")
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

    def open(self, bus: Bus) -> ModbusCounter:
        from drivers.counter import ModbusCounter

        return ModbusCounter.from_config(self, bus)


class DroAsciiConfig(_Device):
    driver: Literal["dro-ascii"]
    bus: str

    def open(self, bus: Bus) -> DroAscii:
        from drivers.dro import DroAscii

        return DroAscii.from_config(self, bus)


#: bound of any travel limit, mm
MAX_TRAVEL_MM = 10_000.0


def check_travel(v: dict[str, Range]) -> dict[str, Range]:
    _require_all(v, "xyz", "travel_mm needs x, y and z")
    for axis, (lo, hi) in v.items():
        if not lo < hi:
            raise ValueError(f"travel_mm.{axis}: lower limit must be below upper")
        if max(abs(lo), abs(hi)) > MAX_TRAVEL_MM:
            raise ValueError(
                f"travel_mm.{axis}: beyond ±{MAX_TRAVEL_MM:g} mm (no stage is that big)"
            )
    return v


class GrblConfig(_Device):
    driver: Literal["grbl"]
    bus: str
    feed_mm_min: float = Field(300.0, gt=0, le=100_000.0)
    travel_mm: dict[Literal["x", "y", "z"], Range]
    home_on_start: bool = False

    #: GRBL 1.1 talks at 115200 baud; the bus uses it when the bench file gives none
    default_baudrate: ClassVar[int | None] = 115200

    _travel = field_validator("travel_mm")(classmethod(lambda cls, v: check_travel(v)))

    def open(self, bus: Bus) -> GrblStage:
        from drivers.grbl import GrblStage

        return GrblStage.from_config(self, bus)


SensorsConfig = HgcModbusAiConfig
EncodersConfig = Annotated[ModbusCounterConfig | DroAsciiConfig, Field(discriminator="driver")]
StageConfig = GrblConfig


def _members(section: Any) -> tuple[type[BaseModel], ...]:
    """The settings models a section's type admits (one model, or a tagged union)."""
    if get_origin(section) is Annotated:
        section = get_args(section)[0]
    if get_origin(section) in (Union, types.UnionType):
        return get_args(section)
    return (section,)


#: driver tags each device section of a bench file accepts, from the unions above
KNOWN_DRIVERS: dict[str, tuple[str, ...]] = {
    name: tuple(get_args(m.model_fields["driver"].annotation)[0] for m in _members(section))
    for name, section in (
        ("sensors", SensorsConfig),
        ("encoders", EncodersConfig),
        ("stage", StageConfig),
    )
}
