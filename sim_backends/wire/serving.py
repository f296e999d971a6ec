"""What a stage controller's wire emulator and the simulated bench share.

The bench (:mod:`sim_backends.wire.bench`) picks each controller's emulator
from a table of :class:`WireController` rows; every emulator package (GRBL,
Zaber, Klipper) builds its server from a :class:`WireContext`: the parts of
the bench it is driven by. Both sides import this module and neither imports
the other, so adding a controller adds a row, not an import circle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from drivers.base import Clock
from sim_backends.bench import BenchModel
from sim_backends.config import SimConfig
from sim_backends.wire.faults import WireFaults


class StageServer(Protocol):
    """A wire emulator of a stage controller, serving the bench's physical model."""

    @property
    def url(self) -> str:
        """Where its clients reach it (``socket://127.0.0.1:PORT``, ``http://…``)."""
        ...

    def start(self) -> object: ...
    def stop(self) -> None: ...


@dataclass(frozen=True)
class WireOptions:
    """How the simulated hardware is wired and addressed (the bench file says the same)."""

    encoders: Literal["modbus-counter", "dro-ascii"] = "modbus-counter"
    sensors_device_id: int = 1
    sensors_function: Literal[3, 4] = 3
    encoders_device_id: int = 2
    encoders_function: Literal[3, 4] = 4
    word_order: Literal["little", "big"] = "little"
    counts_per_mm: float | None = None  # default: 1 / sim.encoders.resolution_mm
    dro_decimals: int | None = None  # default: from the encoder resolution
    baudrate: int = 115200  # written into the bench file for the RS-485 line
    timeout_s: float = 0.2
    retries: int = 2
    homing_enabled: bool = True  # GRBL powers up locked ([MSG:'$H'|'$X' to unlock])
    grbl_resets_on_open: bool = False  # an Arduino with DTR auto-reset: banner on every open
    port_base: int | None = None  # rs485, motion, dro at base, base+1, base+2; else free ports
    zaber_layout: Literal["chain", "controller"] = "chain"  # Zaber: 3 devices, or 3 axes of one


class WireContext(Protocol):
    """The parts of a simulated bench an emulator is built from (a ``WireBench`` has them)."""

    @property
    def sim(self) -> SimConfig: ...
    @property
    def model(self) -> BenchModel: ...
    @property
    def clock(self) -> Clock: ...
    @property
    def host(self) -> str: ...
    @property
    def options(self) -> WireOptions: ...
    @property
    def faults(self) -> WireFaults: ...
    @property
    def seed(self) -> int: ...


@dataclass(frozen=True)
class WireController:
    """How a simulated bench serves one stage controller (``sim.stage.controller``).

    - ``build(wire, port)``: the emulator on ``port`` (0: a free one), driven by
      ``wire.model`` and ``wire.clock``, with ``wire.faults``, ``wire.options``;
    - ``bench_section(wire, server)``: (buses, stage): the ``buses:`` entries the
      real driver needs (empty for a driver with its own transport) and its
      ``stage:`` section, pointed at ``server`` (validated with the driver's
      own settings model by :meth:`WireContext.bench_dict`);
    - ``set_faults(server, faults)``: give it its part of new WireFaults.
    """

    build: Callable[[WireContext, int], StageServer]
    bench_section: Callable[
        [WireContext, StageServer], tuple[dict[str, dict[str, Any]], dict[str, Any]]
    ]
    set_faults: Callable[[StageServer, WireFaults], None]
