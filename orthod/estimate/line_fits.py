"""The trajectories' lines as the single-run analysis reads them from the pipeline.

:func:`orthod.estimate.batch.analyze_batch` fits the lines of one run as a
batch of one (``exact``); ``line_fits`` turns its trial 0 into one
:class:`~orthod.estimate.lines.LineFit` per trajectory (raw or final),
``fit_stats`` into what the closed-form uncertainty and the Monte Carlo
need of each raw line, and ``slope_per_travel`` gives the measured advance
per mm of stage travel, for the compensation. Readings in mm (Q-UVW),
travel in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from orthod.errors import EstimationError
from orthod.estimate.batch import BatchFits
from orthod.estimate.lines import Line, LineFit


def slope_per_travel(fit: LineFit, points: np.ndarray, travel: np.ndarray) -> np.ndarray:
    """Measured advance per mm of stage travel (vector, measurement frame)."""
    used = fit.used
    along = fit.line.along(points[used])
    t = travel[used] - travel[used].mean()
    var = float(t @ t)
    if var <= 0:
        raise EstimationError("zero travel among the points used")
    return np.asarray(fit.line.direction * float(along @ t) / var)


def line_fits(fits: BatchFits, *, raw: bool) -> list[LineFit]:
    """Trial 0's lines as :class:`LineFit` (``raw``: before the scale calibration)."""
    cs = fits.centroids_raw if raw else fits.centroids
    ds = fits.directions_raw if raw else fits.directions
    out = []
    for j, used in enumerate(fits.used):
        thr, s = float(fits.threshold_mm[0, j]), float(fits.noise_mm[0, j])
        out.append(
            LineFit(
                line=Line(point=cs[0, j], direction=ds[0, j]),
                used=used[0],
                rejected=[int(i) for i in np.flatnonzero(~used[0])],
                threshold_mm=None if math.isnan(thr) else thr,
                noise_mm=None if math.isnan(s) else s,
            )
        )
    return out


@dataclass(frozen=True)
class FitStats:
    """Per trajectory, what the uncertainty needs (raw readings, used points)."""

    slope: np.ndarray  # (3,) raw readings per mm of travel
    sxx: float  # Σ (t − t̄)², mm²
    scatter: np.ndarray  # (3, 3) Σ ρρᵀ of the raw residuals about the raw line
    n_used: int
    direction: np.ndarray  # raw line direction
    model: np.ndarray  # (N, 3) the fitted model's raw readings at every point


def fit_stats(fits: BatchFits, travels: list[np.ndarray]) -> list[FitStats]:
    """Trial 0's :class:`FitStats` per trajectory; the model is the raw line's
    centroid plus the slope times the travel from the kept points' mean travel."""
    out = []
    for j, tr in enumerate(travels):
        used = fits.used[j][0]
        slope = fits.slopes_raw[0, j]
        model = fits.centroids_raw[0, j] + np.outer(tr - tr[used].mean(), slope)
        out.append(
            FitStats(
                slope=slope,
                sxx=float(fits.sxx[0, j]),
                scatter=fits.scatter_raw[0, j],
                n_used=int(fits.n_used[0, j]),
                direction=fits.directions_raw[0, j],
                model=model,
            )
        )
    return out
