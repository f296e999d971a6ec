"""Bench-file settings of the real drivers (docs/reference.md §5): buses and device sections.

What the sections share is :mod:`drivers.settings`; each driver's own model
lives in its package and is registered in :mod:`drivers.registry`. This
module assembles, from the registry, the tagged union each section of a
bench file accepts (``driver`` picks the model; an unknown driver is a
validation error naming the field) and :data:`KNOWN_DRIVERS`, and states
what :func:`drivers.hardware_bench.open_hardware_bench` needs of a bench
(:class:`HardwareBenchSettings`). Adding a driver touches none of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, Protocol, Union

from pydantic import Field

from drivers.registry import DRIVERS, section_models
from drivers.settings import BusConfig as BusConfig
from drivers.settings import DeviceSettings, Section, SensorsSettings, StageSettings
from drivers.settings import check_travel as check_travel


def _section_type(section: Section) -> Any:
    """The pydantic type of one section: its single model, or the union of its
    drivers' models tagged by ``driver``."""
    models = section_models(section)
    if len(models) == 1:
        return models[0]
    return Annotated[Union[models], Field(discriminator="driver")]  # noqa: UP007 - built at run time


if TYPE_CHECKING:
    # what every member of each union is, for the type checker. The sensors
    # section has one driver, whose channel scales orthod reads (pre-flight,
    # traceability); a second one would move those into SensorsSettings.
    from drivers.hgc_config import HgcModbusAiConfig

    SensorsConfig = HgcModbusAiConfig
    EncodersConfig = DeviceSettings
    StageConfig = StageSettings
else:
    SensorsConfig = _section_type("sensors")
    EncodersConfig = _section_type("encoders")
    StageConfig = _section_type("stage")


#: driver tags each device section of a bench file accepts, from the registry
KNOWN_DRIVERS: dict[str, tuple[str, ...]] = {
    section: tuple(d for d, r in DRIVERS.items() if r.section == section)
    for section in ("sensors", "encoders", "stage")
}


class HardwareBenchSettings(Protocol):
    """What opening a hardware bench needs of its bench file (``orthod.config.BenchConfig``
    is one): its name, its buses, its device sections and the wire log."""

    @property
    def name(self) -> str: ...
    @property
    def buses(self) -> Mapping[str, BusConfig]: ...
    @property
    def sensors(self) -> SensorsSettings | None: ...
    @property
    def encoders(self) -> DeviceSettings | None: ...
    @property
    def stage(self) -> StageSettings | None: ...
    @property
    def wire_log(self) -> str | None: ...
