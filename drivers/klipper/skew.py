"""Klipper's skew correction in the driver's terms: the SET_SKEW line, and the factors in force.

Klipper's ``SET_SKEW XY=ac,bd,ad XZ=… YZ=…`` (G-Codes, ``[skew_correction]``)
takes each plane's factor as three lengths of a printed square ABCD — the
diagonals AC and BD and the side AD — and computes the factor as cot(A),
A the square's angle at its corner A (Skew Correction guide). To set a
factor f the driver describes the rhombus of side s whose angle has
cot(A) = f: cos A = f/√(1 + f²), AC = s·√(2(1 + cos A)), BD = s·√(2(1 − cos A)),
AD = s (AC and BD are the diagonals of a rhombus, AC² = 2s²(1 + cos A)). The
lengths are written at full precision (Klipper parses them as floats), so
the factor comes back to the last bits.

The factors in force are host state with no status field of their own:
``GET_CURRENT_SKEW`` prints them (6 decimals) and a saved profile
(``SKEW_PROFILE SAVE=name``) holds them in full in
``configfile.save_config_pending_items["skew_correction name"]`` until
``SAVE_CONFIG``, in ``configfile.settings`` after. :func:`parse_current_skew`
reads the console text; the stage takes a profile's full values where they
agree with it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

PLANES = ("xy", "xz", "yz")
#: GET_CURRENT_SKEW prints each factor with 6 decimals
PRINTED_RESOLUTION = 1e-6
_LINE = re.compile(r"^(XY|XZ|YZ) Skew:\s*([-+]?\d+(?:\.\d+)?)\s+radians", re.MULTILINE)


def square_lengths(factor: float, side_mm: float = 100.0) -> tuple[float, float, float]:
    """(AC, BD, AD) in mm of the rhombus of side ``side_mm`` whose angle A has cot(A) = factor."""
    cos_a = factor / math.sqrt(1.0 + factor * factor)
    return (
        side_mm * math.sqrt(2.0 * (1.0 + cos_a)),
        side_mm * math.sqrt(2.0 * (1.0 - cos_a)),
        side_mm,
    )


def set_skew_line(factors: Mapping[str, float], side_mm: float = 100.0) -> str:
    """``SET_SKEW XY=… XZ=… YZ=…`` that puts ``factors`` (xy, xz, yz) in force."""
    words = []
    for plane in PLANES:
        lengths = square_lengths(float(factors[plane]), side_mm)
        words.append(f"{plane.upper()}=" + ",".join(repr(v) for v in lengths))
    return "SET_SKEW " + " ".join(words)


def parse_current_skew(text: str) -> dict[str, float] | None:
    """The factors of a ``GET_CURRENT_SKEW`` answer ("XY Skew: 0.001234 radians, …"),
    None when ``text`` is not one."""
    found = {m.group(1).lower(): float(m.group(2)) for m in _LINE.finditer(text)}
    return found if set(found) == set(PLANES) else None


def profile_factors(section: Mapping[str, object] | None) -> dict[str, float] | None:
    """xy, xz, yz of a ``[skew_correction name]`` section (``xy_skew`` …), None if incomplete."""
    if not isinstance(section, Mapping):
        return None
    out: dict[str, float] = {}
    for p in PLANES:
        value = section.get(f"{p}_skew")
        if not isinstance(value, int | float | str):
            return None  # absent, or not a number's text
        try:
            out[p] = float(value)
        except ValueError:
            return None
    return out


def is_zero(factors: Mapping[str, float]) -> bool:
    return all(factors[p] == 0.0 for p in PLANES)
