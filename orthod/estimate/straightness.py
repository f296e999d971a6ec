"""Residuals and straightness of a fitted trajectory line (paper Fig. 8, docs/reference.md §6).

Frame: the measurement frame Q-UVW, mm. For a line with unit direction d
every point has a residual vector ρ, its perpendicular offset from the line.

- σ = |ρ|, the point's distance to the line (mm).
- η, its azimuth about the line (deg, in [0°, 360°)), measured from the
  reference direction e1 towards e2, where e1 is the measurement axis
  (U, V or W) least aligned with d, projected onto the plane ⟂ d and
  normalised, and e2 = d × e1, so that (d, e1, e2) is right-handed. For a
  trajectory near X (d ≈ U) this makes e1 ≈ V and e2 ≈ W; near Y, e1 ≈ U
  and e2 ≈ −W; near Z, e1 ≈ U and e2 ≈ V.

Straightness is evaluated in the two planes that contain the line, (d, e1)
and (d, e2): in each the deviations y = ρ·e are plotted against the
coordinate along the line. The least-squares value is the width of the band
parallel to the fitted (TLS) line that holds every point, max y − min y; the
minimum-zone value is the narrowest band of any direction that holds them,
computed exactly as the minimum width of their convex hull (rotating
calipers). Because the LSQ band is one of the candidates, min zone ≤ LSQ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np


@dataclass(frozen=True)
class PlaneStraightness:
    lsq_mm: float
    min_zone_mm: float


@dataclass(frozen=True)
class Straightness:
    """Residuals of every point and straightness of the points used."""

    e1: np.ndarray  # reference direction of η (unit, ⟂ line), Q-UVW
    e2: np.ndarray  # d × e1
    sigma_mm: np.ndarray  # (N,) distance of each point to the line
    eta_deg: np.ndarray  # (N,) azimuth of each point about the line, [0, 360)
    plane1: PlaneStraightness  # in the plane (d, e1)
    plane2: PlaneStraightness  # in the plane (d, e2)

    @property
    def lsq_mm(self) -> float:
        """The larger of the two planes' least-squares straightness."""
        return max(self.plane1.lsq_mm, self.plane2.lsq_mm)

    @property
    def min_zone_mm(self) -> float:
        """The larger of the two planes' minimum-zone straightness."""
        return max(self.plane1.min_zone_mm, self.plane2.min_zone_mm)


def reference_axes(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(e1, e2) of the module docstring for a unit line direction."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    axis = np.eye(3)[int(np.argmin(np.abs(d)))]
    e1 = axis - (axis @ d) * d
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    return e1, e2


def _convex_hull(xy: np.ndarray) -> np.ndarray:
    """Vertices of the 2-D convex hull, counter-clockwise; points inside an edge
    are not vertices.

    Qhull's (through scipy.spatial, which orthod depends on: a hull is not
    something to write again). Points all on one line have no 2-D hull: their
    two ends stand for it (a band of width 0).
    """
    from scipy.spatial import ConvexHull, QhullError  # at analysis time, not at start-up

    pts = np.unique(xy, axis=0)  # sorted by x then y, each point once
    if len(pts) <= 2:
        return pts
    try:
        return np.asarray(pts[ConvexHull(pts).vertices])
    except QhullError:
        return np.asarray(pts[[0, -1]])


def min_zone_width(t: np.ndarray, y: np.ndarray) -> float:
    """Minimum width of a band of parallel lines holding every point (t, y), same unit.

    The narrowest band is flush with one edge of the convex hull, so the
    exact answer is the minimum over hull edges of the farthest vertex from
    that edge.
    """
    xy = np.column_stack([np.asarray(t, float), np.asarray(y, float)])
    # centre and scale for a well-conditioned hull, widths scale back linearly
    xy = xy - xy.mean(axis=0)
    hull = _convex_hull(xy)
    if len(hull) < 3:
        return 0.0
    edges = np.roll(hull, -1, axis=0) - hull
    lengths = np.linalg.norm(edges, axis=1)
    keep = lengths > 0
    edges, starts, lengths = edges[keep], hull[keep], lengths[keep]
    rel = hull[None, :, :] - starts[:, None, :]
    dist = np.abs(edges[:, None, 0] * rel[:, :, 1] - edges[:, None, 1] * rel[:, :, 0])
    widths = dist.max(axis=1) / lengths
    return float(widths.min())


def plane_straightness(t: np.ndarray, y: np.ndarray) -> PlaneStraightness:
    """Straightness of deviations y (⟂ the fitted line, mm) against along-line t (mm)."""
    y = np.asarray(y, dtype=float)
    lsq = float(y.max() - y.min()) if len(y) else 0.0
    mz = min(min_zone_width(t, y), lsq)  # equal up to rounding when the LSQ band is minimal
    return PlaneStraightness(lsq_mm=lsq, min_zone_mm=mz)


@dataclass(frozen=True)
class LineDeviations:
    """Every point's offset from a line, in the line's own frame (d, e1, e2), mm.

    ``along_mm`` is the coordinate of the point's foot along d from the
    line's ``point``; ``y1_mm``/``y2_mm`` its deviations in the planes (d, e1)
    and (d, e2); σ = √(y1² + y2²), η = atan2(y2, y1) in [0°, 360°).
    """

    direction: np.ndarray  # (3,) unit
    e1: np.ndarray
    e2: np.ndarray
    along_mm: np.ndarray
    y1_mm: np.ndarray
    y2_mm: np.ndarray

    @property
    def sigma_mm(self) -> np.ndarray:
        return np.asarray(np.hypot(self.y1_mm, self.y2_mm))

    @property
    def eta_deg(self) -> np.ndarray:
        return np.asarray(np.degrees(np.arctan2(self.y2_mm, self.y1_mm)) % 360.0)


def line_deviations(
    points: np.ndarray,
    point: np.ndarray,
    direction: np.ndarray,
    axes: tuple[np.ndarray, np.ndarray] | None = None,
) -> LineDeviations:
    """Offsets of ``points`` (N, 3) mm from the line (``point``, ``direction``), Q-UVW.

    ``axes`` (e1, e2) as recorded with a result; default :func:`reference_axes`.
    """
    pts = np.asarray(points, dtype=float)
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    rel = pts - np.asarray(point, dtype=float)
    along = rel @ d
    perp = rel - np.outer(along, d)
    e1, e2 = reference_axes(d) if axes is None else (np.asarray(a, dtype=float) for a in axes)
    return LineDeviations(
        direction=d, e1=e1, e2=e2, along_mm=along, y1_mm=perp @ e1, y2_mm=perp @ e2
    )


def straightness(
    points: np.ndarray, point: np.ndarray, direction: np.ndarray, used: np.ndarray | None = None
) -> Straightness:
    """Residuals (σ, η) of every point and straightness of the ``used`` ones.

    ``points`` (N, 3) mm and the line (``point``, unit ``direction``) in
    Q-UVW; ``used`` masks the points the gross-error rejection kept.
    """
    dev = line_deviations(points, point, direction)
    mask = np.ones(len(dev.along_mm), dtype=bool) if used is None else np.asarray(used, dtype=bool)
    return Straightness(
        e1=dev.e1,
        e2=dev.e2,
        sigma_mm=dev.sigma_mm,
        eta_deg=dev.eta_deg,
        plane1=plane_straightness(dev.along_mm[mask], dev.y1_mm[mask]),
        plane2=plane_straightness(dev.along_mm[mask], dev.y2_mm[mask]),
    )


# Coverage factor of the noise-limited test: a straightness no larger than
# the noise floor's mean + NOISE_K·sd is what a perfectly straight line gives.
NOISE_K = 2.0
_FLOOR_DRAWS = 256


@dataclass(frozen=True)
class NoiseFloor:
    """Straightness that reading noise alone gives a perfectly straight line.

    Per unit noise (multiply by the plane's noise sd, mm): mean and standard
    deviation of the LSQ band and of the minimum zone over simulated draws.
    """

    lsq_mean: float
    lsq_sd: float
    mz_mean: float
    mz_sd: float


def _small_angle_min_zone(t: np.ndarray, y: np.ndarray, iterations: int = 50) -> np.ndarray:
    """Minimum zone (B,) of deviations y (B, N) at positions t (N,), small-angle limit.

    Deviations of microns over millimetres of travel: the narrowest band is
    min over slopes b of range(y − b·t), a convex function of b, found by
    golden-section search for every draw at once. Its minimum lies within
    |b| ≤ 2·range(y)/span (beyond that the band is wider than at b = 0).
    """
    tc = t - t.mean()
    span = float(tc.max() - tc.min())

    def width(b: np.ndarray) -> np.ndarray:
        z = y - b[:, None] * tc
        return np.asarray(z.max(axis=1) - z.min(axis=1))

    bound = 2.0 * (y.max(axis=1) - y.min(axis=1)) / span
    lo, hi = -bound, bound
    g = (math.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = width(x1), width(x2)
    for _ in range(iterations):
        left = f1 <= f2  # the minimum is in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x2n = np.where(left, x1, lo + g * (hi - lo))
        x1n = np.where(left, hi - g * (hi - lo), x2)
        x1, x2 = x1n, x2n
        f1, f2 = width(x1), width(x2)
    return np.asarray(np.minimum(np.minimum(f1, f2), width(np.zeros(len(y)))))


@lru_cache(maxsize=256)
def _unit_floor(along_key: tuple[float, ...]) -> NoiseFloor:
    t = np.asarray(along_key, dtype=float)
    rng = np.random.default_rng(0)  # fixed: the same data always give the same floor
    y = rng.normal(size=(_FLOOR_DRAWS, len(t)))
    # the line is fitted to the same points: remove each draw's own LSQ line
    a = np.column_stack([np.ones_like(t), t - t.mean()])
    coef, *_ = np.linalg.lstsq(a, y.T, rcond=None)
    r = y - (a @ coef).T
    lsq = r.max(axis=1) - r.min(axis=1)
    mz = _small_angle_min_zone(t, r)
    return NoiseFloor(
        lsq_mean=float(lsq.mean()),
        lsq_sd=float(lsq.std(ddof=1)),
        mz_mean=float(mz.mean()),
        mz_sd=float(mz.std(ddof=1)),
    )


def unit_noise_floor(along_mm: np.ndarray) -> NoiseFloor:
    """:class:`NoiseFloor` of points at ``along_mm`` (their positions along the line).

    By simulation (256 draws, fixed seed); the shape of the positions matters,
    not their scale, so lines with the same spacing share one computation.
    """
    t = np.sort(np.asarray(along_mm, dtype=float))
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    if len(t) < 3 or span <= 0:
        return NoiseFloor(0.0, 0.0, 0.0, 0.0)
    key = tuple(np.round((t - t[0]) / span, 2).tolist())
    return _unit_floor(key)


def straightness_noise_record(
    st: Straightness,
    along_mm: np.ndarray,
    noise_var_mm2: np.ndarray,
    source: str,
    k: float = NOISE_K,
) -> dict[str, Any]:
    """``straightness_u`` of a results.json line record.

    ``noise_var_mm2`` (3,) the variance of one point's reading of each sensor
    (u, v, w); a plane's noise is its deviation direction's share of it.
    ``u_*`` is the spread of the straightness that noise causes, ``U = k·u``;
    ``noise_floor_*`` the straightness a perfect line would show; a plane is
    ``noise_limited`` when its LSQ straightness is within the floor + k·sd.
    """
    unit = unit_noise_floor(along_mm)
    planes = {}
    for label, e, ps in (("e1", st.e1, st.plane1), ("e2", st.e2, st.plane2)):
        sd = float(np.sqrt(np.sum(np.asarray(e) ** 2 * np.asarray(noise_var_mm2))))
        floor_lsq, floor_mz = unit.lsq_mean * sd, unit.mz_mean * sd
        planes[label] = {
            "noise_sd_mm": sd,
            "noise_floor_lsq_mm": floor_lsq,
            "noise_floor_min_zone_mm": floor_mz,
            "u_lsq_mm": unit.lsq_sd * sd,
            "U_lsq_mm": k * unit.lsq_sd * sd,
            "u_min_zone_mm": unit.mz_sd * sd,
            "U_min_zone_mm": k * unit.mz_sd * sd,
            "noise_limited": bool(ps.lsq_mm <= floor_lsq + k * unit.lsq_sd * sd),
        }
    worst = max(planes.values(), key=lambda p: p["noise_floor_lsq_mm"])
    return {
        "noise_source": source,
        "k": k,
        "noise_floor_lsq_mm": worst["noise_floor_lsq_mm"],
        "noise_floor_min_zone_mm": max(p["noise_floor_min_zone_mm"] for p in planes.values()),
        "U_lsq_mm": max(p["U_lsq_mm"] for p in planes.values()),
        "U_min_zone_mm": max(p["U_min_zone_mm"] for p in planes.values()),
        "noise_limited": all(p["noise_limited"] for p in planes.values()),
        "planes": planes,
    }


def straightness_record(
    st: Straightness, index: np.ndarray
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(straightness_mm, residuals) blocks of a results.json line record."""
    straight = {
        "lsq": st.lsq_mm,
        "min_zone": st.min_zone_mm,
        "planes": {
            "e1": {
                "lsq": st.plane1.lsq_mm,
                "min_zone": st.plane1.min_zone_mm,
                "deviation_direction": st.e1.tolist(),
            },
            "e2": {
                "lsq": st.plane2.lsq_mm,
                "min_zone": st.plane2.min_zone_mm,
                "deviation_direction": st.e2.tolist(),
            },
        },
    }
    residuals = {
        "index": [int(i) for i in index],
        "sigma_mm": st.sigma_mm.tolist(),
        "eta_deg": st.eta_deg.tolist(),
        "eta_reference": "η from e1 (the U/V/W axis least aligned with the line, ⟂ it) "
        "towards e2 = direction × e1",
    }
    return straight, residuals


__all__ = [
    "NOISE_K",
    "LineDeviations",
    "NoiseFloor",
    "PlaneStraightness",
    "Straightness",
    "line_deviations",
    "min_zone_width",
    "plane_straightness",
    "reference_axes",
    "straightness",
    "straightness_noise_record",
    "straightness_record",
    "unit_noise_floor",
]
