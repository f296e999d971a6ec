"""The estimator vectorised over trials: many campaigns' data analysed at once.

Same pipeline as :func:`orthod.estimate.analysis.analyze` — TLS lines,
gross-error rejection (robust or fixed), encoder-referenced scale
calibration, refit, included angles — with a leading trial axis B on every
array and loops only over rejection passes and trajectories, never over
trials. Used by the Monte Carlo uncertainty (JCGM 101) and the simulation
studies.

Shapes: points (B, N_j, 3) mm in Q-UVW per trajectory j; travel (N_j,) or
(B, N_j) mm along the trajectory; positions (B or 1, N_j, 3) mm in O-XYZ
(encoders) for the calibration.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from orthod.estimate import rejection
from orthod.estimate.angles import included_angle_rad
from orthod.estimate.angles import pair_indices as pair_indices
from orthod.estimate.calibration import scale_factors_from_gain
from orthod.estimate.drift import DriftFit, fit_drift
from orthod.estimate.settings import RejectionMethod, RejectionRule


@dataclass(frozen=True)
class BatchFits:
    """Per trial: final angles and what the closed-form uncertainty needs."""

    angles_rad: np.ndarray  # (B, P) included angles of the pairs, campaign order
    directions: np.ndarray  # (B, J, 3) final line directions (calibrated frame if applied)
    used: list[np.ndarray]  # per trajectory (B, N_j) bool: points kept by the rejection
    factors: np.ndarray  # (B, 3) scale factors applied (ones without calibration)
    slopes_raw: np.ndarray  # (B, J, 3) raw readings per mm of travel (used points)
    sxx: np.ndarray  # (B, J) Σ (t − t̄)² over the used points, mm²
    scatter_raw: np.ndarray  # (B, J, 3, 3) Σ ρρᵀ of raw residuals about the raw TLS line
    n_used: np.ndarray  # (B, J)
    drift: DriftFit | None = None  # drift and reversals removed before the lines (two passes)

    @property
    def noise_points(self) -> np.ndarray:
        """(B, J) n_used less the parameters beyond a line's two the drift fit took
        (what the residual scatter's expectation (n − 2)·PΣP counts)."""
        if self.drift is None:
            return self.n_used
        return np.asarray(self.n_used - self.drift.extra_parameters()[None, :])


def angles_between(d: np.ndarray) -> np.ndarray:
    """Included angles (…, P) rad of unit directions (…, J, 3), pairs in campaign order."""
    return np.stack(
        [included_angle_rad(d[..., a, :], d[..., b, :]) for a, b in pair_indices(d.shape[-2])],
        axis=-1,
    )


def tls(p: np.ndarray, w: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masked TLS: (centroid (B, 3), unit direction (B, 3) oriented along t, scatter (B,3,3)).

    The direction is the principal eigenvector of the scatter matrix, found
    by power iteration started from the regression slope on t: for a line
    the eigenvalue gap is the travel² over the noise² (≳ 10⁴), so each
    iteration shrinks the error by that factor and four reach double
    precision (orders of magnitude faster than a batched eigh).
    """
    wf = w.astype(float)
    n = wf.sum(axis=-1)
    c = np.matmul(wf[:, None, :], p)[:, 0, :] / n[:, None]
    rel = (p - c[:, None, :]) * wf[..., None]
    cov = np.matmul(np.swapaxes(rel, 1, 2), rel)
    tt = np.broadcast_to(t, w.shape)
    tbar = (wf * tt).sum(axis=-1) / n
    tc = (tt - tbar[:, None]) * wf
    v = np.matmul(tc[:, None, :], rel)[:, 0, :]  # slope direction, oriented along t
    for _ in range(4):
        v = np.matmul(cov, v[..., None])[..., 0]
        v = v / np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    return c, v, cov


def distances(p: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distances (B, N) mm of points (B, N, 3) to lines (c, d); a reading too
    large to square (a gross error of 1e300, never kept) comes out nan."""
    rel = p - c[:, None, :]
    along = np.matmul(rel, d[..., None])[..., 0]
    with np.errstate(over="ignore", invalid="ignore"):
        d2 = np.sum(rel * rel, axis=-1) - along * along
    return np.asarray(np.sqrt(np.maximum(d2, 0.0)))


def reject(
    p: np.ndarray,
    t: np.ndarray,
    *,
    method: RejectionMethod = "robust",
    k: float = 3.0,
    max_fraction: float = 0.2,
    threshold_mm: float = 0.02,
    resolution_mm: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gross-error rejection per trial: :func:`orthod.estimate.rejection.reject`
    with the lines fitted by :func:`tls` and measured by :func:`distances`.

    Returns (used (B, N), centroid, direction, scatter) of the final fit.
    """
    r = rejection.reject(
        p,
        np.asarray(t, dtype=float),
        tls,
        distances,
        method=method,
        k=k,
        max_fraction=max_fraction,
        threshold_mm=threshold_mm,
        resolution_mm=resolution_mm,
    )
    return r.used, r.centroid, r.direction, r.extra


def gain(
    points: list[np.ndarray], positions: list[np.ndarray], used: list[np.ndarray]
) -> np.ndarray:
    """G (B, 3, 3): readings = G·positions + per-trajectory intercepts, used points only."""
    a = 0.0
    bm = 0.0
    for p, e, w in zip(points, positions, used, strict=True):
        wf = w.astype(float)[..., None]
        n = wf.sum(axis=1)
        e = np.broadcast_to(e, p.shape)
        pt = (p - (wf * p).sum(axis=1, keepdims=True) / n[:, None]) * wf
        et = (e - (wf * e).sum(axis=1, keepdims=True) / n[:, None]) * wf
        et_t = np.swapaxes(et, 1, 2)
        a = a + np.matmul(np.swapaxes(pt, 1, 2), et)
        bm = bm + np.matmul(et_t, et)
    return np.swapaxes(np.linalg.solve(bm, np.swapaxes(a, -1, -2)), -1, -2)


def analyze_batch(
    points: list[np.ndarray],
    travel: list[np.ndarray],
    positions: list[np.ndarray] | None = None,
    *,
    calibrate: bool = False,
    method: RejectionMethod = "robust",
    k: float = 3.0,
    max_fraction: float = 0.2,
    threshold_mm: float = 0.02,
    resolution_mm: float = 0.0,
    times_min: list[np.ndarray] | None = None,
    passes: list[np.ndarray] | None = None,
    drift: bool = False,
) -> BatchFits:
    """The whole estimator on B trials at once (see module docstring).

    ``times_min`` (M_j,) min since the run's start and ``passes`` (M_j,)
    0 out / 1 back: with two passes each line's reversal is fitted and
    removed, and with ``drift`` each sensor's drift rate too, as
    :func:`orthod.estimate.analysis.analyze` does (:mod:`orthod.estimate.drift`):
    fitted on every point, removed, the rejection run, fitted again on the
    points kept.
    """
    rule: RejectionRule = {
        "method": method,
        "k": k,
        "max_fraction": max_fraction,
        "threshold_mm": threshold_mm,
    }
    drift_fit: DriftFit | None = None
    if passes is not None and (drift or any(np.any(np.asarray(q) == 1) for q in passes)):
        if times_min is None:
            times_min = [np.zeros(np.shape(q)) for q in passes]
        first = fit_drift(points, travel, times_min, passes, None, estimate_rate=drift)
        corrected = [first.correct(j, p, times_min[j], passes[j]) for j, p in enumerate(points)]
        kept = [
            reject(p, t, **rule, resolution_mm=resolution_mm)[0]
            for p, t in zip(corrected, travel, strict=True)
        ]
        drift_fit = fit_drift(points, travel, times_min, passes, kept, estimate_rate=drift)
        points = [drift_fit.correct(j, p, times_min[j], passes[j]) for j, p in enumerate(points)]
        fits = _analyze(points, travel, positions, calibrate, kept, rule, resolution_mm)
        return dataclasses.replace(fits, drift=drift_fit)
    return _analyze(points, travel, positions, calibrate, None, rule, resolution_mm)


def _analyze(
    points: list[np.ndarray],
    travel: list[np.ndarray],
    positions: list[np.ndarray] | None,
    calibrate: bool,
    kept: list[np.ndarray] | None,
    rule: RejectionRule,
    resolution_mm: float,
) -> BatchFits:
    """Lines (with the rejection, or on the ``kept`` points), calibration, angles."""
    used, raw_dirs, slopes, sxx, scatter, n_used = [], [], [], [], [], []
    for j, (p, t) in enumerate(zip(points, travel, strict=True)):
        if kept is None:
            w, c, d, cov = reject(p, t, **rule, resolution_mm=resolution_mm)
        else:
            w = kept[j]
            c, d, cov = tls(p, w, np.asarray(t, dtype=float))
        wf = w.astype(float)
        tt = np.broadcast_to(t, w.shape)
        nu = wf.sum(axis=-1)
        tc = (tt - ((wf * tt).sum(-1) / nu)[:, None]) * wf
        s = (tc * tc).sum(-1)
        g = np.matmul(tc[:, None, :], p - c[:, None, :])[:, 0, :] / s[:, None]
        # residual scatter about the line: the covariance minus its along-line part
        lam = np.sum(d * np.matmul(cov, d[..., None])[..., 0], axis=-1)
        scat = cov - lam[:, None, None] * (d[:, :, None] * d[:, None, :])
        used.append(w)
        raw_dirs.append(d)
        slopes.append(g)
        sxx.append(s)
        scatter.append(scat)
        n_used.append(nu)
    bsz = points[0].shape[0]
    factors = np.ones((bsz, 3))
    if calibrate:
        if positions is None:
            raise ValueError("calibration needs positions")
        factors = scale_factors_from_gain(gain(points, positions, used))
        dirs = []
        for p, t, w in zip(points, travel, used, strict=True):
            _, d, _ = tls(p / factors[:, None, :], w, t)
            dirs.append(d)
        directions = np.stack(dirs, axis=1)
    else:
        directions = np.stack(raw_dirs, axis=1)
    return BatchFits(
        angles_rad=angles_between(directions),
        directions=directions,
        used=used,
        factors=factors,
        slopes_raw=np.stack(slopes, axis=1),
        sxx=np.stack(sxx, axis=1),
        scatter_raw=np.stack(scatter, axis=1),
        n_used=np.stack(n_used, axis=1),
    )
