"""``hgc-modbus-ai``: three HG-C sensors on a Modbus RTU analog-input module.

The HG-C's 0–5 V output is wired to an ADAM-4017+-style module: channel n's
16-bit value is register n (holding registers, FC03; some firmware serves
them as input registers, FC04). One request reads the span from the lowest
to the highest configured channel, so a sample costs one transaction.

raw → volts by the module's encoding (:func:`drivers.analog.raw_to_volts`),
volts → mm by each channel's scale. A channel at or above 5.0 V, or at
either end of the code range (the HG-C drives ~5.2 V in alarm, which
saturates a ±5 V input), is out of range: it raises
:class:`SensorOutOfRange` naming the sensor, never a number.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from drivers.analog import (
    FULL_SCALE_V,
    ChannelScale,
    at_code_limit,
    raw_to_volts,
    reading_resolution_mm,
)
from drivers.base import DisplacementSensors
from drivers.bus import Bus
from drivers.errors import SensorOutOfRange
from drivers.hgc_config import HgcModbusAiConfig
from drivers.modbus import ModbusRtuMaster


@dataclass(frozen=True)
class AiChannel:
    """One sensor on the module: its channel (= register) and its volts → mm scale."""

    channel: int
    scale: ChannelScale


class HgcModbusAi(DisplacementSensors):
    """Sensors A, B, C read in one register request; readings in mm (each sensor's own axis)."""

    def __init__(
        self,
        bus: Bus,
        channels: Mapping[str, AiChannel],
        *,
        device_id: int = 1,
        function: int = 3,
        encoding: str = "offset-binary",
        input_range_v: tuple[float, float] = (-5.0, 5.0),
        name: str = "sensors",
    ) -> None:
        self.name = name
        self.modbus = ModbusRtuMaster(bus, device_id, name=name)
        self.function = function
        self.encoding = encoding
        self.input_range_v = (float(input_range_v[0]), float(input_range_v[1]))
        self.channels = dict(channels)
        self.names = tuple(self.channels)
        chans = [c.channel for c in self.channels.values()]
        self.first_channel = min(chans)
        self.count = max(chans) - self.first_channel + 1

    @classmethod
    def from_config(cls, cfg: HgcModbusAiConfig, bus: Bus, *, name: str = "sensors") -> HgcModbusAi:
        channels: dict[str, AiChannel] = {
            k: AiChannel(c.channel, c.scale()) for k, c in sorted(cfg.channels.items())
        }
        return cls(
            bus,
            channels,
            device_id=cfg.device_id,
            function=cfg.function,
            encoding=cfg.encoding,
            input_range_v=cfg.input_range_v,
            name=name,
        )

    @property
    def resolution_mm(self) -> float:
        """mm per ADC count, coarsest channel: the floor of a single reading."""
        scales = [c.scale for c in self.channels.values()]
        return reading_resolution_mm(self.encoding, self.input_range_v, scales)

    def read_raw(self) -> dict[str, int]:
        """The module's 16-bit codes per sensor (one request)."""
        regs = self.modbus.read_registers(self.function, self.first_channel, self.count)
        return {k: regs[c.channel - self.first_channel] for k, c in self.channels.items()}

    def convert(self, raw: Mapping[str, int]) -> dict[str, float | None]:
        """mm per sensor, None where the channel is out of range."""
        out: dict[str, float | None] = {}
        for key, code in raw.items():
            volts = raw_to_volts(code, self.encoding, self.input_range_v)
            if volts >= FULL_SCALE_V or at_code_limit(code, self.encoding):
                out[key] = None
            else:
                out[key] = self.channels[key].scale.mm(volts)
        return out

    def read(self) -> dict[str, float]:
        """One reading per sensor in mm; SensorOutOfRange naming every sensor out of range.

        The raised error carries ``readings`` (mm or None per sensor) so a
        caller can still show the sensors that read.
        """
        raw = self.read_raw()
        mm = self.convert(raw)
        bad = [k for k, v in mm.items() if v is None]
        if bad:
            detail = ", ".join(
                f"sensor {k} (channel {self.channels[k].channel}: raw {raw[k]}, "
                f"{raw_to_volts(raw[k], self.encoding, self.input_range_v):.3f} V)"
                for k in bad
            )
            err = SensorOutOfRange(
                f"{detail} out of range (≥ {FULL_SCALE_V:g} V or ADC saturated: "
                "check the target is within the sensor's range and the sensor is not in alarm)",
                sensor=bad[0],
                readings=mm,
                device=self.name,
            )
            raise err
        return {k: v for k, v in mm.items() if v is not None}  # none is None here
