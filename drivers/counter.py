"""``modbus-counter``: the grating rulers' counts from a Modbus RTU counter module.

Each axis is a signed 32-bit count in two consecutive registers. The word
order is the device's: ``little`` (Advantech) puts the low word in the first
register, ``big`` (Leadshine) the high word. Counters wrap at 2³²; reading the
pair as two's complement makes a ruler that crosses zero backwards read
−1, not 4 294 967 295. All axes come from one request spanning the lowest
to the highest configured register pair.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

from pymodbus.client.mixin import ModbusClientMixin

from drivers.base import LinearEncoders
from drivers.bus import Bus
from drivers.counter_config import ModbusCounterConfig
from drivers.modbus import ModbusRtuMaster

_INT32 = ModbusClientMixin.DATATYPE.INT32


def counts_from_registers(pair: list[int], word_order: Literal["little", "big"]) -> int:
    """Signed 32-bit count from two uint16 registers in the device's word order."""
    value = ModbusClientMixin.convert_from_registers(pair, _INT32, word_order=word_order)
    if not isinstance(value, int):  # INT32 always decodes to an int
        raise TypeError(f"INT32 decoded to {type(value).__name__}")
    return value


class ModbusCounter(LinearEncoders):
    """Rulers X, Y, Z read in one request; positions in mm (stage machine frame)."""

    def __init__(
        self,
        bus: Bus,
        registers: Mapping[str, int],
        *,
        counts_per_mm: float,
        device_id: int = 1,
        function: int = 3,
        word_order: Literal["little", "big"] = "little",
        name: str = "encoders",
    ) -> None:
        if counts_per_mm <= 0:
            raise ValueError("counts_per_mm must be positive")
        self.name = name
        self.modbus = ModbusRtuMaster(bus, device_id, name=name)
        self.registers = dict(registers)
        self.axes = tuple(self.registers)
        self.counts_per_mm = float(counts_per_mm)
        self.function = function
        self.word_order = word_order
        self.first_register = min(self.registers.values())
        self.count = max(self.registers.values()) + 2 - self.first_register

    @classmethod
    def from_config(
        cls, cfg: ModbusCounterConfig, bus: Bus, *, name: str = "encoders"
    ) -> ModbusCounter:
        return cls(
            bus,
            {k: c.first_register for k, c in sorted(cfg.channels.items())},
            counts_per_mm=cfg.counts_per_mm,
            device_id=cfg.device_id,
            function=cfg.function,
            word_order=cfg.word_order,
            name=name,
        )

    def read_counts(self) -> dict[str, int]:
        """Signed counts per axis (one request)."""
        regs = self.modbus.read_registers(self.function, self.first_register, self.count)
        out = {}
        for axis, reg in self.registers.items():
            i = reg - self.first_register
            out[axis] = counts_from_registers(regs[i : i + 2], self.word_order)
        return out

    def read(self) -> dict[str, float]:
        """Position in mm per axis: counts / counts_per_mm."""
        return {k: c / self.counts_per_mm for k, c in self.read_counts().items()}
