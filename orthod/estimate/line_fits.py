"""The trajectories' lines as the analysis fits them, and what the uncertainty needs of them.

``fit_trajectories``: TLS with gross-error rejection (the settings'
:meth:`~orthod.estimate.settings.OutlierConfig.rule`), one line per
trajectory; ``refit``: the same points fitted again after a correction;
``fit_stats``: slope, Σ(t − t̄)² and scatter of the raw readings for the
closed-form uncertainty; ``slope_per_travel``: the measured advance per mm of
stage travel, for the compensation. Readings in mm (Q-UVW), travel in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from orthod.errors import EstimationError
from orthod.estimate.lines import LineFit, best_fit, fit_with_rejection
from orthod.estimate.samples import TrajectorySamples
from orthod.estimate.settings import AnalysisConfig


def slope_per_travel(fit: LineFit, points: np.ndarray, travel: np.ndarray) -> np.ndarray:
    """Measured advance per mm of stage travel (vector, measurement frame)."""
    used = fit.used
    along = fit.line.along(points[used])
    t = travel[used] - travel[used].mean()
    var = float(t @ t)
    if var <= 0:
        raise EstimationError("zero travel among the points used")
    return np.asarray(fit.line.direction * float(along @ t) / var)


def fit_trajectories(
    trajs: list[TrajectorySamples],
    cfg: AnalysisConfig,
    points: list[np.ndarray],
    resolution_mm: float = 0.0,
) -> list[LineFit]:
    """One line per trajectory through ``points`` (N_j, 3) mm, with the settings' rejection."""
    rule = cfg.outliers.rule()
    return [
        fit_with_rejection(p, t.travel(), **rule, resolution_mm=resolution_mm, name=t.name)
        for t, p in zip(trajs, points, strict=True)
    ]


def refit(fit: LineFit, points: np.ndarray, travel: np.ndarray, name: str) -> LineFit:
    """The same points kept, fitted again (after the scale correction)."""
    line = best_fit(points[fit.used], travel[fit.used], name)
    return LineFit(
        line=line,
        used=fit.used,
        rejected=fit.rejected,
        threshold_mm=fit.threshold_mm,
        noise_mm=fit.noise_mm,
    )


@dataclass(frozen=True)
class FitStats:
    """Per trajectory, what the uncertainty needs (raw readings, used points)."""

    slope: np.ndarray  # (3,) raw readings per mm of travel
    sxx: float  # Σ (t − t̄)², mm²
    scatter: np.ndarray  # (3, 3) Σ ρρᵀ of the raw residuals about the raw line
    n_used: int
    direction: np.ndarray  # raw line direction
    model: np.ndarray  # (N, 3) the fitted model's raw readings at every point


def fit_stats(fit: LineFit, points: np.ndarray, travel: np.ndarray) -> FitStats:
    """:class:`FitStats` of a fit over its used points (raw readings mm, travel mm)."""
    used = fit.used
    p, t = points[used], travel[used]
    tbar = t.mean()
    tc = t - tbar
    sxx = float(tc @ tc)
    if sxx <= 0:
        raise EstimationError("zero travel among the points used")
    slope = tc @ (p - fit.point) / sxx
    rel = p - fit.point
    perp = rel - np.outer(rel @ fit.direction, fit.direction)
    model = fit.point + np.outer(travel - tbar, slope)
    return FitStats(
        slope=slope,
        sxx=sxx,
        scatter=perp.T @ perp,
        n_used=int(used.sum()),
        direction=fit.direction,
        model=model,
    )
