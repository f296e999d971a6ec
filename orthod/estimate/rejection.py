"""Gross-error rejection: the one implementation of the rule (docs/estimator.md).

The pipeline (:func:`orthod.estimate.batch.analyze_batch`) runs :func:`reject`
for B trials at once, the single analysis as a batch of one;
:func:`orthod.estimate.lines.fit_with_rejection` is the one-line form. The
lines it fits to the points kept and the distances it takes to them are
passed in (:func:`orthod.estimate.lines.tls` and
:func:`~orthod.estimate.lines.distances`, with the single run's exact
arithmetic or the batch's vectorised one).

The rule, for each trial (points (N, 3) mm in Q-UVW, travel (N,) mm):

1. **Robust start.** A line that a single far point cannot move: Tukey's
   resistant line (the line through the component-wise medians of the first
   and the last third of the points in travel order; :func:`robust_start`).
   The points farther from it than twice the threshold (``START_CUT``; robust:
   k·s with s the robust RMS distance to the start line, floored at the
   resolution; fixed: the threshold in mm) are left out of the first fit,
   worst first and at most the budget. The start line is rougher than a TLS one, so a point it left
   out that lies within the threshold (the same rule) of the TLS line of the
   others is taken back before the rule below starts: on data without a
   gross error every point is back, and the rule runs exactly as it did
   before the start existed.
2. **The existing rule** (docs/reference.md §6), from the TLS fit of the
   points kept: robust — the threshold k·s, s = √(median(d²)/ln 2) of the
   kept points' distances d, floored at the resolution, and the worst point
   beyond it is dropped and the line refitted, one at a time, so one gross
   error cannot drag the line onto good points; fixed (the paper's) — every
   kept point beyond ``threshold_mm`` dropped at each pass, worst first.
3. **Budget.** At most ⌊max_fraction·N⌋ points (and always three kept);
   the threshold reported is the last one computed, on the final line.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from orthod.estimate.settings import RejectionMethod

MIN_POINTS = 3
#: the start leaves out only points beyond this many times the rule's threshold
#: from its line: gross errors, never the tail of the noise (for Gaussian noise
#: a point beyond 2 × 3 s is a 1-in-10¹⁵ event), which the rule itself handles
START_CUT = 2.0

#: (points (b, N, 3), kept (b, N) bool, travel (b, N)) → (centroid (b, 3),
#: unit direction (b, 3) oriented along the travel, what else the fitter keeps (b, …))
FitFn = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
#: (points (b, N, 3), centroid (b, 3), direction (b, 3)) → distances (b, N) mm
DistanceFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Rejection:
    """What :func:`reject` leaves: per trial the points kept and the final fit."""

    used: np.ndarray  # (B, N) bool
    centroid: np.ndarray  # (B, 3) mm
    direction: np.ndarray  # (B, 3) unit
    extra: np.ndarray  # (B, …) the fitter's own output of the final fit
    threshold_mm: np.ndarray  # (B,) the last threshold applied (nan: method none)
    noise_mm: np.ndarray  # (B,) robust RMS distance s of the final pass (nan: not robust)


def budget_of(n: int, max_fraction: float) -> int:
    """Most points a line of n may lose: ⌊max_fraction·n⌋, always keeping three."""
    return max(0, min(math.floor(max_fraction * n + 1e-9), n - MIN_POINTS))


def masked_median(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Median over the last axis of the entries where ``w`` (b, N) is set (b,)."""
    s = np.sort(np.where(w, x, np.inf), axis=-1)
    m = w.sum(axis=-1)
    lo = np.take_along_axis(s, ((m - 1) // 2)[:, None], axis=-1)[:, 0]
    hi = np.take_along_axis(s, (m // 2)[:, None], axis=-1)[:, 0]
    return np.asarray(0.5 * (lo + hi))


def robust_rms(d: np.ndarray, w: np.ndarray) -> np.ndarray:
    """s = √(median(d²)/ln 2) over the kept points: the RMS point-to-line
    distance, exact for Gaussian noise (d² is then s²/2·χ²₂, median s²·ln 2)."""
    return np.asarray(np.sqrt(masked_median(d * d, w) / math.log(2.0)))


def squared_distances(p: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Squared distances (b, N) mm² of points (b, N, 3) to lines (c, d); nan
    where a reading is too large to square (1e300): compare with ``~(d2 <= x)``."""
    rel = p - c[:, None, :]
    along = np.matmul(rel, d[..., None])[..., 0]
    with np.errstate(over="ignore", invalid="ignore"):
        return np.asarray(np.einsum("bnk,bnk->bn", rel, rel) - along * along)


def _median_axis1(x: np.ndarray) -> np.ndarray:
    """Median over axis 1 of (b, m, 3) by a partition (no nan checks: this
    runs on every trial of the Monte Carlo)."""
    m = x.shape[1]
    if m % 2:
        return np.partition(x, m // 2, axis=1)[:, m // 2]
    part = np.partition(x, (m // 2 - 1, m // 2), axis=1)
    return np.asarray(0.5 * (part[:, m // 2 - 1] + part[:, m // 2]))


def robust_start(p: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The resistant line of step 1: its middle (b, 3) mm and its extent (b, 3) mm.

    Points (b, N, 3) mm, travel (N,) or (b, N) mm. Tukey's resistant line
    (Exploratory Data Analysis, 1977, the three-group line) in 3-D: the
    points sorted by travel, the component-wise medians ``lo`` of the first
    third and ``hi`` of the last third, and the line through the two; the
    middle is their mean and the extent ``hi − lo`` (the medians sit near a
    sixth of the span from each end, so the span's ends are at middle ±
    0.75·extent). A median of ⌊N/3⌋ points stands while fewer than half of
    them are far, so one far point (or a few, in different thirds) cannot
    move it; two partitions of N/3 points per trial, so the Monte Carlo can
    afford it.
    """
    n = p.shape[1]
    if t.ndim == 1:
        ps = p if np.all(t[1:] >= t[:-1]) else p[:, np.argsort(t, kind="stable"), :]
    else:
        order = np.argsort(t, axis=-1, kind="stable")
        ps = np.take_along_axis(p, order[..., None], axis=1)
    third = max(n // 3, 1)
    with np.errstate(over="ignore", invalid="ignore"):
        lo = _median_axis1(ps[:, :third, :])
        hi = _median_axis1(ps[:, n - third :, :])
        return 0.5 * (lo + hi), hi - lo


def reject(
    p: np.ndarray,
    t: np.ndarray,
    fit: FitFn,
    distances: DistanceFn,
    *,
    method: RejectionMethod = "robust",
    k: float = 3.0,
    max_fraction: float = 0.2,
    threshold_mm: float = 0.02,
    resolution_mm: float = 0.0,
) -> Rejection:
    """The rule of the module docstring on B trials: points (B, N, 3) mm,
    travel (N,) or (B, N) mm. A trial that dropped nothing in a pass is
    settled (its line and threshold no longer change), so later passes only
    revisit the trials still open."""
    b, n, _ = p.shape
    t = np.asarray(t, dtype=float)
    tb = np.broadcast_to(t, (b, n))
    w = np.ones((b, n), dtype=bool)
    thr = np.full(b, np.nan)
    noise = np.full(b, np.nan)
    if method == "none":
        c, d, extra = fit(p, w, tb)
        return Rejection(w, c, d, extra, thr, noise)
    budget = budget_of(n, max_fraction)
    removed = np.zeros(b, dtype=int)
    robust = method == "robust"

    def threshold(dist: np.ndarray, kept: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if robust:
            s = np.maximum(robust_rms(dist, kept), resolution_mm)
            return k * s, s
        return np.full(len(dist), threshold_mm), np.full(len(dist), np.nan)

    def start_cut(d2: np.ndarray) -> np.ndarray:
        """The threshold from squared distances to the resistant line, all points."""
        if not robust:
            return np.full(len(d2), threshold_mm)
        half = (n - 1) // 2, n // 2  # the median of a full row, by a partition
        part = np.partition(d2, half, axis=-1)  # (nan sorts last, like inf)
        med = 0.5 * (part[:, half[0]] + part[:, half[1]])
        # (a point on the line can come out at −1e-20 mm²: rounding, not a distance)
        return np.asarray(
            k * np.maximum(np.sqrt(np.maximum(med, 0.0) / math.log(2.0)), resolution_mm)
        )

    rows = np.zeros(0, dtype=int)
    if budget > 0:
        rows, out = _far_from_start(p, t, budget, start_cut)
        w[rows] &= ~out
    c, d, extra = fit(p, w, tb)
    if len(rows):
        # the resistant line is rougher than a TLS one: a point it left out
        # that lies within the threshold of the TLS line of the others is
        # taken back (on data without a gross error, every one)
        dist_r = distances(p[rows], c[rows], d[rows])
        thr_r, _ = threshold(dist_r, w[rows])
        back = out & (dist_r <= thr_r[:, None])
        w[rows] |= back
        again = rows[back.any(axis=-1)]
        if len(again):
            c[again], d[again], extra[again] = fit(p[again], w[again], tb[again])
        removed[rows] = (~w[rows]).sum(axis=-1)
    dist = distances(p, c, d)
    thr_o, s_o = threshold(dist, w)
    open_ = np.arange(b)
    while True:
        thr[open_], noise[open_] = thr_o, s_o
        wo = w[open_]
        over = wo & (dist > thr_o[:, None])
        active = over.any(axis=-1) & (removed[open_] < budget)
        if not active.any():
            break
        score = np.where(over, dist, -np.inf)
        if robust:
            drop = np.zeros_like(wo)
            drop[np.arange(len(open_)), np.argmax(score, axis=-1)] = True
        else:
            order = np.argsort(-score, axis=-1, kind="stable")
            rank = np.empty_like(order)
            np.put_along_axis(rank, order, np.broadcast_to(np.arange(n), order.shape), axis=-1)
            drop = over & (rank < (budget - removed[open_])[:, None])
        drop &= active[:, None]
        open_ = open_[active]
        w[open_] &= ~drop[active]
        removed[open_] += drop[active].sum(axis=-1)
        c[open_], d[open_], extra[open_] = fit(p[open_], w[open_], tb[open_])
        dist = distances(p[open_], c[open_], d[open_])
        thr_o, s_o = threshold(dist, w[open_])
    return Rejection(w, c, d, extra, thr, noise)


def _far_from_start(
    p: np.ndarray, t: np.ndarray, budget: int, cut: Callable[[np.ndarray], np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Step 1's left-out points: (trials with any (indices), their points left
    out (rows, N) bool) — beyond ``START_CUT`` × the threshold ``cut(d²)`` from
    the resistant line, worst first, at most the budget."""
    n = p.shape[1]
    mid, extent = robust_start(p, t)
    with np.errstate(over="ignore", invalid="ignore"):
        unit = extent / np.sqrt(np.sum(extent * extent, axis=-1, keepdims=True))
    ok = np.all(np.isfinite(unit), axis=-1) & np.all(np.isfinite(mid), axis=-1)
    d2 = squared_distances(p, mid, np.where(ok[:, None], unit, 0.0))
    # nan: a reading too large to square, the farthest of all
    far = ~(d2 <= (START_CUT * cut(d2))[:, None] ** 2) & ok[:, None]
    rows = np.flatnonzero(far.any(axis=-1))
    if len(rows) == 0:
        return rows, far[:0]
    fr = far[rows]
    score = np.where(fr, np.where(np.isnan(d2[rows]), np.inf, d2[rows]), -np.inf)
    order = np.argsort(-score, axis=-1, kind="stable")
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.broadcast_to(np.arange(n), order.shape), axis=-1)
    return rows, fr & (rank < budget)
