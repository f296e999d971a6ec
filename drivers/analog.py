"""HG-C analog output as seen through a ±5 V, 16-bit analog-input module.

The HG-C has no serial interface: its 0–5 V analog output spans the
measuring range (0 V at the far end −R, 5 V at the near end +R, about 5.2 V
when the sensor is in alarm). The module digitises it to 16 bits over its
input range in one of two encodings. These pure functions are shared by the
Modbus driver and by the simulators so that both sides use one formula.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

#: model → (centre distance mm, half range R mm, repeatability mm)
HGC_MODELS: dict[str, tuple[float, float, float]] = {
    "HG-C1030": (30.0, 5.0, 0.010),
    "HG-C1050": (50.0, 15.0, 0.030),
    "HG-C1100": (100.0, 35.0, 0.070),
    "HG-C1200": (200.0, 80.0, 0.200),
    "HG-C1400": (400.0, 200.0, 0.300),
}

FULL_SCALE_V = 5.0  # the HG-C's analog output span
ALARM_V = 5.2  # what the HG-C drives when it has no valid reading


def check_model(model: str) -> str:
    """A known HG-C model name, or ValueError listing the known ones (config validators)."""
    if model not in HGC_MODELS:
        raise ValueError(f"unknown HG-C model {model!r}; known: {', '.join(HGC_MODELS)}")
    return model


def check_input_range_v(v: tuple[float, float]) -> tuple[float, float]:
    """A module's input range ``[lo, hi]`` in volts, or ValueError (config validators).

    The volts of a count divide by hi − lo (offset-binary) or by hi (two's
    complement): an empty or upside-down range would divide by zero, or
    invert every reading, at the first read.
    """
    lo, hi = v
    if not lo < hi:
        raise ValueError(f"[{lo:g}, {hi:g}]: the low end must be below the high end")
    if not hi > 0 or max(abs(lo), abs(hi)) > 100:
        raise ValueError(
            f"[{lo:g}, {hi:g}]: the module's input range in volts (e.g. [-5, 5] or "
            "[0, 10]) has a positive high end, both ends within ±100 V"
        )
    return v


@dataclass(frozen=True)
class ChannelScale:
    """reading_mm = sign·(offset_mm + mm_per_volt·V)."""

    mm_per_volt: float
    offset_mm: float
    sign: int = 1

    def mm(self, volts: float) -> float:
        return self.sign * (self.offset_mm + self.mm_per_volt * volts)

    def volts(self, mm: float) -> float:
        return (self.sign * mm - self.offset_mm) / self.mm_per_volt


def preset_scale(model: str) -> ChannelScale:
    """A model of range ±R mm: mm_per_volt = 2R/5, offset_mm = −R."""
    _, half_range, _ = HGC_MODELS[model]
    return ChannelScale(mm_per_volt=2 * half_range / FULL_SCALE_V, offset_mm=-half_range)


def raw_to_volts(raw: int, encoding: str, input_range_v: tuple[float, float]) -> float:
    """One 16-bit register → volts.

    offset-binary: V = lo + raw·(hi−lo)/65535; twos-complement: V = int16(raw)·hi/32767.
    """
    lo, hi = input_range_v
    if encoding == "offset-binary":
        return lo + raw * (hi - lo) / 65535.0
    signed = raw - 0x10000 if raw >= 0x8000 else raw
    return signed * hi / 32767.0


def volts_to_raw(volts: float, encoding: str, input_range_v: tuple[float, float]) -> int:
    """Inverse of :func:`raw_to_volts`, saturating at the code range like an ADC."""
    lo, hi = input_range_v
    if encoding == "offset-binary":
        code = round((volts - lo) / (hi - lo) * 65535.0)
        return min(max(code, 0), 65535)
    code = round(volts / hi * 32767.0)
    code = min(max(code, -32768), 32767)
    return code & 0xFFFF


def at_code_limit(raw: int, encoding: str) -> bool:
    """True when the ADC is saturated (the HG-C alarm level does this)."""
    if encoding == "offset-binary":
        return raw in (0, 65535)
    return raw in (0x8000, 0x7FFF)


def volts_step(encoding: str, input_range_v: tuple[float, float]) -> float:
    """Volts per ADC count."""
    lo, hi = input_range_v
    return (hi - lo) / 65535.0 if encoding == "offset-binary" else hi / 32767.0


def reading_resolution_mm(
    encoding: str, input_range_v: tuple[float, float], scales: Iterable[ChannelScale]
) -> float:
    """mm per ADC count of the coarsest channel: the floor of a single reading
    (the estimator's rejection floor and noise floor). The one rule, used by
    the driver, the simulated bench and the bench file alike."""
    step = volts_step(encoding, input_range_v)
    return max(abs(s.mm_per_volt) * step for s in scales)
