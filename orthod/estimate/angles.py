"""Included angles between fitted lines and the orthogonality verdict.

Angles in degrees; deviation = angle − 90° (positive: obtuse). The verdict
follows the paper's Table 1 with the uncertainty folded in (ISO 14253-1):
orthogonal when |dev| + U ≤ T, non-orthogonal when |dev| − U > T, else
undecided.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

#: a pair's (and a stage's) verdict (ISO 14253-1, three-way)
Verdict = Literal["orthogonal", "non-orthogonal", "undecided"]

URAD_PER_DEG = math.pi / 180 * 1e6
ARCSEC_PER_DEG = 3600.0


def included_angle_rad(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between oriented directions (…, 3), in (0, π): atan2(|a×b|, a·b).

    atan2 rather than acos of the dot product: exact near 0 and π as near π/2.
    Any leading batch axes broadcast; the directions need not be unit.
    """
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.asarray(np.arctan2(cross, np.sum(np.asarray(a) * np.asarray(b), axis=-1)))


def included_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two oriented directions, in (0°, 180°)."""
    return math.degrees(float(included_angle_rad(a, b)))


def pair_name(a: str, b: str) -> str:
    """A pair's name in results.json: the two trajectory names joined (x, y → xy)."""
    return a + b


def pair_indices(n: int) -> list[tuple[int, int]]:
    """(i, j), i < j, of every pair of n trajectories in campaign order."""
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def pairs(names: list[str]) -> list[tuple[int, int, str]]:
    """Every pair in campaign order with its name: x, y, z → xy, xz, yz."""
    return [(i, j, pair_name(names[i], names[j])) for i, j in pair_indices(len(names))]


def verdict(deviation_deg: float, expanded_u_deg: float, threshold_deg: float) -> Verdict:
    dev = abs(deviation_deg)
    if dev + expanded_u_deg <= threshold_deg:
        return "orthogonal"
    if dev - expanded_u_deg > threshold_deg:
        return "non-orthogonal"
    return "undecided"


def overall_verdict(verdicts: Sequence[str]) -> Verdict:
    """Orthogonal when every pair is; non-orthogonal when any pair is."""
    if any(v == "non-orthogonal" for v in verdicts):
        return "non-orthogonal"
    if all(v == "orthogonal" for v in verdicts):
        return "orthogonal"
    return "undecided"


def angle_record(angle_deg: float, u_deg: float, k: float, threshold_deg: float) -> dict[str, Any]:
    dev = angle_deg - 90.0
    big_u = k * u_deg
    return {
        "angle_deg": angle_deg,
        "deviation_deg": dev,
        "deviation_urad": dev * URAD_PER_DEG,
        "deviation_arcsec": dev * ARCSEC_PER_DEG,
        # ISO 230-1 squareness: the out-of-square per metre of travel
        "deviation_um_per_m": math.tan(math.radians(dev)) * 1e6,
        "u_deg": u_deg,
        "U_deg": big_u,
        "U_um_per_m": math.radians(big_u) * 1e6,
        "k": int(k) if float(k).is_integer() else k,
        "verdict": verdict(dev, big_u, threshold_deg),
    }
