"""Total-least-squares 3-D lines: the one implementation of the line fit (docs/reference.md §6).

Points are in mm in the measurement frame Q-UVW, travel in mm along the
trajectory. A line is a point (the centroid of the points used) and a unit
direction, the principal axis of their scatter, oriented along the travel.

Every function here takes a leading trial axis B and a mask of the points
kept, so the single-run analysis (B = 1) and the vectorised one (Monte
Carlo, studies: B trials) fit their lines with the same code:

- :func:`tls` — centroid, direction, scatter matrix;
- :func:`distances` — each point's distance to its line;
- :func:`line_stats` — what the closed-form uncertainty needs of a line
  (regression slope on the travel, Σ(t − t̄)², the residual scatter Σρρᵀ).

Each has two numerical paths for the same quantities, chosen by ``exact``:

- ``exact=True`` (the single-run analysis): per trial, on the kept points
  selected by index; the direction is the first right singular vector of
  their centred coordinates (an SVD) and the sums are numpy's over those
  points. This is the arithmetic results.json has always been computed with,
  so a run's document stays byte-identical.
- ``exact=False`` (B trials): the kept points weighted by the 0/1 mask so
  that no loop runs over trials; the direction is found by power iteration
  on the scatter matrix from the regression slope (four iterations reach
  double precision, see :func:`tls`), the residual scatter as the scatter
  minus its along-line part. Orders of magnitude faster than B SVDs.

The two agree to rounding (the last one or two ulps: zeros added in another
order, a power iteration instead of an SVD); ``tests/test_estimate_batch.py``
holds them together on the whole pipeline. Switching the single run to the
masked path would move those ulps in every run's results.json, so the
single run keeps the exact path: one rule, one function, two arithmetics.

:func:`best_fit`, :class:`Line`, :class:`LineFit` and
:func:`fit_with_rejection` are the one-line forms (B = 1) the rest of the
analysis and the tests use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from orthod.errors import EstimationError
from orthod.estimate import rejection
from orthod.estimate.rejection import MIN_POINTS
from orthod.estimate.settings import RejectionMethod

__all__ = [
    "MIN_POINTS",
    "Line",
    "LineFit",
    "LineStats",
    "best_fit",
    "check_points",
    "distances",
    "fit_with_rejection",
    "line_stats",
    "robust_rms_distance",
    "tls",
]

#: the largest singular value of a line's centred points below this × their
#: extent × √N: the points coincide (no travel), there is no direction
ZERO_TRAVEL_REL = 1e-9


def _label(name: str) -> str:
    return f"trajectory {name!r}: " if name else ""


def check_points(points: np.ndarray, name: str = "") -> np.ndarray:
    """The points (N, 3) mm of one line as floats, or EstimationError naming
    the trajectory: not (N, 3), fewer than three, NaN or infinity."""
    pts = np.asarray(points, dtype=float)
    label = _label(name)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise EstimationError(f"{label}points must be an (N, 3) array")
    if len(pts) < MIN_POINTS:
        raise EstimationError(f"{label}{len(pts)} usable points; a line needs at least 3")
    if not np.all(np.isfinite(pts)):
        raise EstimationError(f"{label}points contain NaN or infinity")
    return pts


def _tls_one(pts: np.ndarray, order: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """One line through the points (n, 3) mm: centroid and SVD direction,
    oriented so that the coordinate along it grows with ``order`` (n,)."""
    centroid = pts.mean(axis=0)
    rel = pts - centroid
    _, sing, vt = np.linalg.svd(rel, full_matrices=False)
    scale = max(float(np.abs(rel).max()), 1e-300)
    if sing[0] <= ZERO_TRAVEL_REL * scale * math.sqrt(len(pts)) or sing[0] == 0.0:
        raise EstimationError(f"{_label(name)}zero travel: all points coincide")
    direction = vt[0]
    along = rel @ direction
    if float(np.dot(along - along.mean(), order - order.mean())) < 0:
        direction = -direction
    return centroid, direction


def tls(
    p: np.ndarray, w: np.ndarray, t: np.ndarray, *, exact: bool = False, name: str = ""
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TLS lines of B trials through their kept points.

    p (B, N, 3) mm, w (B, N) bool (the points kept), t (N,) or (B, N) mm of
    travel. Returns (centroid (B, 3) mm, unit direction (B, 3) oriented
    along t, scatter Σ (x − c)(x − c)ᵀ over the kept points (B, 3, 3) mm²).

    The direction is the principal eigenvector of the scatter matrix. With
    ``exact`` (one run) it is the first right singular vector of the centred
    kept points, and points that coincide are an EstimationError naming the
    trajectory ``name``. Otherwise it is found by power iteration started
    from the regression slope on t: for a line the eigenvalue gap is the
    travel² over the noise² (≳ 10⁴), so each iteration shrinks the error by
    that factor and four reach double precision (orders of magnitude faster
    than a batched eigh).
    """
    tt = np.broadcast_to(np.asarray(t, dtype=float), w.shape)
    if exact:
        cs, ds, covs = [], [], []
        for b in range(p.shape[0]):
            keep = w[b]
            pts = p[b][keep]
            c, d = _tls_one(pts, tt[b][keep], name)
            rel = pts - c
            cs.append(c)
            ds.append(d)
            covs.append(rel.T @ rel)
        return np.array(cs), np.array(ds), np.array(covs)
    wf = w.astype(float)
    n = wf.sum(axis=-1)
    c = np.matmul(wf[:, None, :], p)[:, 0, :] / n[:, None]
    rel = (p - c[:, None, :]) * wf[..., None]
    cov = np.matmul(np.swapaxes(rel, 1, 2), rel)
    tbar = (wf * tt).sum(axis=-1) / n
    tc = (tt - tbar[:, None]) * wf
    v = np.matmul(tc[:, None, :], rel)[:, 0, :]  # slope direction, oriented along t
    for _ in range(4):
        v = np.matmul(cov, v[..., None])[..., 0]
        v = v / np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    return c, v, cov


def distances(p: np.ndarray, c: np.ndarray, d: np.ndarray, *, exact: bool = False) -> np.ndarray:
    """Perpendicular distances (B, N) mm of points (B, N, 3) to lines (c (B, 3), d (B, 3)).

    A reading too large to square (a gross error of 1e300, never kept) is at
    distance inf (``exact``: the norm of the perpendicular part) or nan (the
    batch: from |x − c|² − along²), never a warning; the rejection treats
    both as the farthest.
    """
    if exact:
        out = []
        for b in range(p.shape[0]):
            rel = p[b] - c[b]
            along = rel @ d[b]
            perp = rel - np.outer(along, d[b])
            with np.errstate(over="ignore", invalid="ignore"):
                out.append(np.linalg.norm(perp, axis=1))
        return np.array(out)
    rel = p - c[:, None, :]
    along = np.matmul(rel, d[..., None])[..., 0]
    with np.errstate(over="ignore", invalid="ignore"):
        d2 = np.sum(rel * rel, axis=-1) - along * along
    return np.asarray(np.sqrt(np.maximum(d2, 0.0)))


@dataclass(frozen=True)
class LineStats:
    """Per trial, what the closed-form uncertainty needs of a line (its kept points)."""

    slope: np.ndarray  # (B, 3) readings per mm of travel: regression slope on t
    sxx: np.ndarray  # (B,) Σ (t − t̄)², mm²
    scatter: np.ndarray  # (B, 3, 3) Σ ρρᵀ of the residuals ρ about the line, mm²
    n_used: np.ndarray  # (B,) points kept


def line_stats(
    p: np.ndarray,
    w: np.ndarray,
    t: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    cov: np.ndarray,
    *,
    exact: bool = False,
) -> LineStats:
    """:class:`LineStats` of lines (c, d, scatter ``cov`` from :func:`tls`) through
    points p (B, N, 3) mm kept by w (B, N), travel t (N,) or (B, N) mm.

    slope = Σ(t − t̄)(x − c) / Σ(t − t̄)²; ρ = the part of x − c across the
    line. ``exact`` (one run): on the kept points, ρ from the points (and
    no travel among them is an EstimationError); else masked, Σρρᵀ = the
    scatter minus its along-line part λ·ddᵀ.
    """
    tt = np.broadcast_to(np.asarray(t, dtype=float), w.shape)
    if exact:
        slopes, sxxs, scats = [], [], []
        for b in range(p.shape[0]):
            keep = w[b]
            pts, tb = p[b][keep], tt[b][keep]
            tc = tb - tb.mean()
            sxx = float(tc @ tc)
            if sxx <= 0:
                raise EstimationError("zero travel among the points used")
            rel = pts - c[b]
            perp = rel - np.outer(rel @ d[b], d[b])
            slopes.append(tc @ rel / sxx)
            sxxs.append(sxx)
            scats.append(perp.T @ perp)
        return LineStats(
            slope=np.array(slopes),
            sxx=np.array(sxxs),
            scatter=np.array(scats),
            n_used=w.sum(axis=-1),
        )
    wf = w.astype(float)
    nu = wf.sum(axis=-1)
    tc = (tt - ((wf * tt).sum(-1) / nu)[:, None]) * wf
    s = (tc * tc).sum(-1)
    g = np.matmul(tc[:, None, :], p - c[:, None, :])[:, 0, :] / s[:, None]
    lam = np.sum(d * np.matmul(cov, d[..., None])[..., 0], axis=-1)
    scat = cov - lam[:, None, None] * (d[:, :, None] * d[:, None, :])
    return LineStats(slope=g, sxx=s, scatter=scat, n_used=nu)


@dataclass(frozen=True)
class Line:
    point: np.ndarray  # mm, the centroid of the points used
    direction: np.ndarray  # unit, oriented along the travel

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Perpendicular distance of each point (N, 3) to the line, mm."""
        pts = np.asarray(points, dtype=float)
        d = distances(pts[None], self.point[None], self.direction[None], exact=True)
        return np.asarray(d[0])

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
    """TLS line of one set of points (N, 3) mm: :func:`tls` on a batch of one.

    ``travel`` (one value per point, e.g. the commanded distance along the
    trajectory) orients the direction; without it the order of the points
    does (first to last).
    """
    pts = check_points(points, name)
    order = np.arange(len(pts), dtype=float) if travel is None else np.asarray(travel, float)
    c, d, _ = tls(pts[None], np.ones((1, len(pts)), dtype=bool), order, exact=True, name=name)
    return Line(point=c[0], direction=d[0])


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
    :mod:`orthod.estimate.rejection` on one line (a batch of one), the lines
    fitted by :func:`tls` and measured by :func:`distances` (``exact``).

    robust: a robust start, then threshold k·s with s the robust RMS distance
    of the kept points, floored at the readings' resolution; the worst point
    goes first and the line is refitted. fixed: the paper's rule, every point
    beyond ``threshold_mm`` dropped at each pass. Both remove at most
    ``max_fraction`` of the points and always keep three.
    """
    pts = check_points(points, name)  # refuses what is no line at all, whatever the rule
    order = np.arange(len(pts), dtype=float) if travel is None else np.asarray(travel, float)
    r = rejection.reject(
        pts[None],
        order,
        partial(tls, exact=True, name=name),
        partial(distances, exact=True),
        method=method,
        k=k,
        max_fraction=max_fraction,
        threshold_mm=threshold_mm,
        resolution_mm=resolution_mm,
    )
    return line_fit_of(r, 0)


def line_fit_of(r: rejection.Rejection, b: int) -> LineFit:
    """Trial ``b`` of a rejection's result as a :class:`LineFit`."""
    used = r.used[b]
    thr, s = float(r.threshold_mm[b]), float(r.noise_mm[b])
    return LineFit(
        line=Line(point=r.centroid[b], direction=r.direction[b]),
        used=used,
        rejected=[int(i) for i in np.flatnonzero(~used)],
        threshold_mm=None if math.isnan(thr) else thr,
        noise_mm=None if math.isnan(s) else s,
    )
