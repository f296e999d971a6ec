"""Total-least-squares 3-D lines and gross-error rejection (docs/reference.md §6).

Points are (N, 3) arrays in mm in the measurement frame. A line is a point
(the centroid of the points used) and a unit direction oriented along the
travel (first point to last).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from orthod.errors import EstimationError
from orthod.estimate import rejection
from orthod.estimate.rejection import MIN_POINTS
from orthod.estimate.settings import RejectionMethod

__all__ = ["MIN_POINTS", "Line", "LineFit", "best_fit", "fit_with_rejection", "robust_rms_distance"]


@dataclass(frozen=True)
class Line:
    point: np.ndarray  # mm, the centroid of the points used
    direction: np.ndarray  # unit, oriented along the travel

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Perpendicular distance of each point to the line, mm."""
        rel = points - self.point
        along = rel @ self.direction
        perp = rel - np.outer(along, self.direction)
        with np.errstate(over="ignore", invalid="ignore"):
            # a reading of 1e300 (a gross error) is at distance inf, not a warning
            return np.asarray(np.linalg.norm(perp, axis=1))

    def along(self, points: np.ndarray) -> np.ndarray:
        """Coordinate of each point's foot along the line, mm from the centroid."""
        return np.asarray((points - self.point) @ self.direction)


@dataclass(frozen=True)
class LineFit:
    """A fitted line with the bookkeeping of the rejection that produced it."""

    line: Line
    used: np.ndarray  # bool mask over the input points
    rejected: list[int] = field(default_factory=list)  # positions (0-based) dropped
    threshold_mm: float | None = None  # last rejection threshold applied
    noise_mm: float | None = None  # robust RMS distance s of the good points

    @property
    def direction(self) -> np.ndarray:
        return self.line.direction

    @property
    def point(self) -> np.ndarray:
        return self.line.point


def best_fit(points: np.ndarray, travel: np.ndarray | None = None, name: str = "") -> Line:
    """TLS line: centroid and first right singular vector.

    ``travel`` (one value per point, e.g. the commanded distance along the
    trajectory) orients the direction; without it the order of the points
    does (first to last).
    """
    pts = np.asarray(points, dtype=float)
    label = f"trajectory {name!r}: " if name else ""
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise EstimationError(f"{label}points must be an (N, 3) array")
    if len(pts) < MIN_POINTS:
        raise EstimationError(f"{label}{len(pts)} usable points; a line needs at least 3")
    if not np.all(np.isfinite(pts)):
        raise EstimationError(f"{label}points contain NaN or infinity")
    centroid = pts.mean(axis=0)
    rel = pts - centroid
    _, sing, vt = np.linalg.svd(rel, full_matrices=False)
    scale = max(float(np.abs(rel).max()), 1e-300)
    if sing[0] <= 1e-9 * scale * math.sqrt(len(pts)) or sing[0] == 0.0:
        raise EstimationError(f"{label}zero travel: all points coincide")
    direction = vt[0]
    along = rel @ direction
    order = np.arange(len(pts), dtype=float) if travel is None else np.asarray(travel, float)
    if float(np.dot(along - along.mean(), order - order.mean())) < 0:
        direction = -direction
    return Line(point=centroid, direction=direction)


def robust_rms_distance(d: np.ndarray) -> float:
    """s = √(median(d²)/ln 2): the RMS point-to-line distance, exact for Gaussian noise."""
    return math.sqrt(float(np.median(d**2)) / math.log(2.0))


def fit_with_rejection(
    points: np.ndarray,
    travel: np.ndarray | None = None,
    *,
    method: RejectionMethod = "robust",
    k: float = 3.0,
    max_fraction: float = 0.2,
    threshold_mm: float = 0.02,
    resolution_mm: float = 0.0,
    name: str = "",
) -> LineFit:
    """Repeated fitting that drops gross errors: the rule of
    :mod:`orthod.estimate.rejection` on one run (a batch of one), each line
    fitted by :func:`best_fit` (SVD) and measured by :meth:`Line.distances`.

    robust: a robust start, then threshold k·s with s the robust RMS distance
    of the kept points, floored at the readings' resolution; the worst point
    goes first and the line is refitted. fixed: the paper's rule, every point
    beyond ``threshold_mm`` dropped at each pass. Both remove at most
    ``max_fraction`` of the points and always keep three.
    """
    pts = np.asarray(points, dtype=float)
    trav = None if travel is None else np.asarray(travel, dtype=float)
    line = best_fit(pts, trav, name)  # refuses what is no line at all, whatever the rule
    if method == "none":
        return LineFit(line=line, used=np.ones(len(pts), dtype=bool))

    def fit(
        p: np.ndarray, w: np.ndarray, t: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        keep = w[0]
        ln = best_fit(pts[keep], None if trav is None else trav[keep], name)
        return ln.point[None], ln.direction[None], np.zeros(1)

    def distances(p: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
        return Line(point=c[0], direction=d[0]).distances(p[0])[None]

    order = trav if trav is not None else np.arange(len(pts), dtype=float)
    r = rejection.reject(
        pts[None],
        order,
        fit,
        distances,
        method=method,
        k=k,
        max_fraction=max_fraction,
        threshold_mm=threshold_mm,
        resolution_mm=resolution_mm,
    )
    used = r.used[0]
    thr, s = float(r.threshold_mm[0]), float(r.noise_mm[0])
    return LineFit(
        line=Line(point=r.centroid[0], direction=r.direction[0]),
        used=used,
        rejected=[int(i) for i in np.flatnonzero(~used)],
        threshold_mm=None if math.isnan(thr) else thr,
        noise_mm=None if math.isnan(s) else s,
    )
