"""What live readings are judged against: each sensor's range and where it stands in it.

Shared by the operator's page (``GET /v1/bench`` hands these numbers to the
page, which colours its gauges with them) and ``orthod devices watch``.
A sensor's range is what its 0–5 V analog output spans, in mm of its own
reading; the target is the middle of it, where commissioning centres each
sensor on the gauge block (paper §4: every sensor near mid-range).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from orthod.config import BenchConfig

#: |reading − target| below this fraction of the half range: centred
CENTRED_FRACTION = 0.2
#: above this fraction (and within range): near the limit
NEAR_LIMIT_FRACTION = 0.8

SensorState = Literal["centred", "in-range", "near-limit", "out-of-range"]


@dataclass(frozen=True)
class SensorRange:
    """One sensor's reading range and mid-range target, mm."""

    min_mm: float
    max_mm: float

    @property
    def target_mm(self) -> float:
        return (self.min_mm + self.max_mm) / 2

    def state(self, value: float | None) -> SensorState:
        """Where a reading stands (None: the device said out of range)."""
        if value is None:
            return "out-of-range"
        off = abs(value - self.target_mm) / ((self.max_mm - self.min_mm) / 2)
        if off > 1:
            return "out-of-range"
        if off > NEAR_LIMIT_FRACTION:
            return "near-limit"
        return "centred" if off < CENTRED_FRACTION else "in-range"

    def to_json(self) -> dict[str, float]:
        return {"min_mm": self.min_mm, "max_mm": self.max_mm, "target_mm": self.target_mm}


def sensor_ranges(cfg: BenchConfig) -> dict[str, SensorRange]:
    """Each sensor's range from the bench file (its model's preset on a simulated bench)."""
    from drivers.analog import FULL_SCALE_V, ChannelScale, preset_scale

    scales: dict[str, ChannelScale]
    if cfg.sim is not None:
        scales = dict.fromkeys("abc", preset_scale(cfg.sim.sensors.model))
    elif cfg.sensors is not None:
        scales = {name: ch.scale() for name, ch in cfg.sensors.channels.items()}
    else:
        return {}
    out = {}
    for name, scale in scales.items():
        lo, hi = sorted((scale.mm(0.0), scale.mm(FULL_SCALE_V)))
        out[name] = SensorRange(lo, hi)
    return out
