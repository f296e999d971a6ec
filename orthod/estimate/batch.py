"""The estimator's pipeline, once, for B trials: the single run is the batch of one.

:func:`analyze_batch` runs the steps of docs/estimator.md in their order —
on two passes the drift and reversals fitted on every point and removed,
the gross-error rejection, the drift fitted again on the points kept;
TLS lines; the encoder-referenced scale calibration on the kept points;
the lines refitted on the corrected readings; included angles — with a
leading trial axis B on every array and loops only over rejection passes and
trajectories, never over trials. The Monte Carlo uncertainty (JCGM 101) and
the simulation studies call it with thousands of trials;
:func:`orthod.estimate.analysis.analyze` calls it with one (``exact=True``)
and builds the results document from what it returns. Each rule it applies
lives in one module: the rejection in :mod:`~orthod.estimate.rejection`, the
lines (fit, distances, slope, Σ(t − t̄)², scatter) in
:mod:`~orthod.estimate.lines`, drift and reversals in
:mod:`~orthod.estimate.drift`, the gain regression and the scale factors in
:mod:`~orthod.estimate.calibration`, the included angle in
:mod:`~orthod.estimate.angles`.

Why ``exact``: the single run keeps the arithmetic its results.json has
always been written with (an SVD per line, sums over the kept points
selected by index), the batch the masked, vectorised one (power iteration,
0/1 weights); they are the two paths of the same functions and agree to the
last ulp or two (:mod:`orthod.estimate.lines`). ``exact`` also turns a
trial's degenerate data (a line with no travel, positions spanning fewer than
three directions, a calibration without solution) into an EstimationError
naming what is wrong, where the batch gives NaN for that trial.

Shapes: points (B, N_j, 3) mm in Q-UVW per trajectory j; travel (N_j,) or
(B, N_j) mm along the trajectory; positions (B or 1, N_j, 3) mm in O-XYZ
(encoders) for the calibration.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Literal

import numpy as np

from orthod.errors import EstimationError
from orthod.estimate import rejection
from orthod.estimate.angles import included_angle_rad
from orthod.estimate.angles import pair_indices as pair_indices
from orthod.estimate.calibration import check_factors, gain, scale_factors_from_gain
from orthod.estimate.drift import DriftFit, fit_drift
from orthod.estimate.lines import check_points, distances, line_stats, tls
from orthod.estimate.settings import RejectionMethod

__all__ = ["BatchFits", "analyze_batch", "angles_between", "pair_indices", "reject"]


@dataclass(frozen=True)
class BatchFits:
    """Per trial: final angles and what the closed-form uncertainty needs."""

    angles_rad: np.ndarray  # (B, P) included angles of the pairs, campaign order
    directions: np.ndarray  # (B, J, 3) final line directions (calibrated frame if applied)
    centroids: np.ndarray  # (B, J, 3) mm, final line points (calibrated frame if applied)
    used: list[np.ndarray]  # per trajectory (B, N_j) bool: points kept by the rejection
    factors: np.ndarray  # (B, 3) scale factors applied (ones without calibration)
    slopes_raw: np.ndarray  # (B, J, 3) raw readings per mm of travel (used points)
    sxx: np.ndarray  # (B, J) Σ (t − t̄)² over the used points, mm²
    scatter_raw: np.ndarray  # (B, J, 3, 3) Σ ρρᵀ of raw residuals about the raw TLS line
    n_used: np.ndarray  # (B, J)
    centroids_raw: np.ndarray  # (B, J, 3) mm, the raw lines' points
    directions_raw: np.ndarray  # (B, J, 3) the raw lines' directions
    threshold_mm: np.ndarray  # (B, J) the rejection's last threshold (nan: method none)
    noise_mm: np.ndarray  # (B, J) its robust RMS distance s (nan: not robust)
    #: per trajectory (B, N_j, 3) mm: the readings the raw lines fit (drift and
    #: reversals removed; the calibrated lines fit these ÷ ``factors``)
    points_raw: list[np.ndarray]
    #: drift and reversals removed before the lines (two passes)
    drift: DriftFit | None = None
    gain: np.ndarray | None = None  # (B, 3, 3) G when the calibration ran
    #: why the calibration asked for did not run (``calibration="try"``), else None
    calibration_skipped: str | None = None

    @property
    def calibrated(self) -> bool:
        return self.gain is not None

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


def reject(
    p: np.ndarray,
    t: np.ndarray,
    *,
    method: RejectionMethod = "robust",
    k: float = 3.0,
    max_fraction: float = 0.2,
    threshold_mm: float = 0.02,
    resolution_mm: float = 0.0,
    exact: bool = False,
    name: str = "",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gross-error rejection per trial: :func:`orthod.estimate.rejection.reject`
    with the lines fitted by :func:`~orthod.estimate.lines.tls` and measured by
    :func:`~orthod.estimate.lines.distances` (``exact`` as there).

    Returns (used (B, N), centroid, direction, scatter) of the final fit.
    """
    r = _reject(p, t, method, k, max_fraction, threshold_mm, resolution_mm, exact, name)
    return r.used, r.centroid, r.direction, r.extra


def _reject(
    p: np.ndarray,
    t: np.ndarray,
    method: RejectionMethod,
    k: float,
    max_fraction: float,
    threshold_mm: float,
    resolution_mm: float,
    exact: bool,
    name: str,
) -> rejection.Rejection:
    if exact:
        for b in range(p.shape[0]):
            check_points(p[b], name)  # refuses what is no line at all, whatever the rule
    return rejection.reject(
        p,
        np.asarray(t, dtype=float),
        partial(tls, exact=exact, name=name),
        partial(distances, exact=exact),
        method=method,
        k=k,
        max_fraction=max_fraction,
        threshold_mm=threshold_mm,
        resolution_mm=resolution_mm,
    )


CalibrationMode = Literal["off", "on", "try"]


def analyze_batch(
    points: list[np.ndarray],
    travel: list[np.ndarray],
    positions: list[np.ndarray] | None = None,
    *,
    calibrate: bool | CalibrationMode = False,
    method: RejectionMethod = "robust",
    k: float = 3.0,
    max_fraction: float = 0.2,
    threshold_mm: float = 0.02,
    resolution_mm: float = 0.0,
    times_min: list[np.ndarray] | None = None,
    passes: list[np.ndarray] | None = None,
    drift: bool = False,
    exact: bool = False,
    names: list[str] | None = None,
) -> BatchFits:
    """The whole estimator on B trials at once (see module docstring).

    ``calibrate``: True / "on" runs the scale calibration (an EstimationError
    when it cannot), "try" runs it where it can (else the lines stay
    uncalibrated and ``calibration_skipped`` says why), False / "off" not.
    ``times_min`` (M_j,) min since the run's start and ``passes`` (M_j,)
    0 out / 1 back: with two passes each line's reversal is fitted and
    removed, and with ``drift`` each sensor's drift rate too
    (:mod:`orthod.estimate.drift`): fitted on every point, removed, the
    rejection run, fitted again on the points kept. ``exact``: the single
    run's arithmetic and checks (module docstring); ``names`` the
    trajectories', for its errors.
    """
    mode: CalibrationMode = (
        ("on" if calibrate else "off") if isinstance(calibrate, bool) else calibrate
    )
    label = names if names is not None else [""] * len(points)
    rule = partial(
        _reject,
        method=method,
        k=k,
        max_fraction=max_fraction,
        threshold_mm=threshold_mm,
        resolution_mm=resolution_mm,
        exact=exact,
    )
    drift_fit: DriftFit | None = None
    if passes is not None and (drift or any(np.any(np.asarray(q) == 1) for q in passes)):
        if times_min is None:
            times_min = [np.zeros(np.shape(q)) for q in passes]
        first = fit_drift(points, travel, times_min, passes, None, estimate_rate=drift)
        corrected = [first.correct(j, p, times_min[j], passes[j]) for j, p in enumerate(points)]
        rejections = [rule(p, t, name=n) for p, t, n in zip(corrected, travel, label, strict=True)]
        kept = [r.used for r in rejections]
        drift_fit = fit_drift(points, travel, times_min, passes, kept, estimate_rate=drift)
        points = [drift_fit.correct(j, p, times_min[j], passes[j]) for j, p in enumerate(points)]
        # the lines on the corrected readings, the same points kept
        lines = [
            (r, *tls(p, r.used, t, exact=exact, name=n))
            for r, p, t, n in zip(rejections, points, travel, label, strict=True)
        ]
    else:
        rejections = [rule(p, t, name=n) for p, t, n in zip(points, travel, label, strict=True)]
        lines = [(r, r.centroid, r.direction, r.extra) for r in rejections]
    return _calibrate_and_measure(points, travel, positions, mode, lines, drift_fit, exact, label)


def _calibrate_and_measure(
    points: list[np.ndarray],
    travel: list[np.ndarray],
    positions: list[np.ndarray] | None,
    mode: CalibrationMode,
    lines: list[tuple[rejection.Rejection, np.ndarray, np.ndarray, np.ndarray]],
    drift_fit: DriftFit | None,
    exact: bool,
    label: list[str],
) -> BatchFits:
    """The raw lines' statistics, the calibration and refit, the angles."""
    used = [r.used for r, _, _, _ in lines]
    stats = [
        line_stats(p, w, t, c, d, cov, exact=exact)
        for p, t, w, (_, c, d, cov) in zip(points, travel, used, lines, strict=True)
    ]
    raw_c = np.stack([c for _, c, _, _ in lines], axis=1)
    raw_d = np.stack([d for _, _, d, _ in lines], axis=1)
    bsz = points[0].shape[0]
    factors = np.ones((bsz, 3))
    g: np.ndarray | None = None
    skipped: str | None = None
    if mode != "off":
        if positions is None:
            raise ValueError("calibration needs positions")
        try:
            g = gain(points, positions, used, exact=exact)
            factors = scale_factors_from_gain(g)
            if exact:
                check_factors(factors)
        except EstimationError as exc:
            if mode == "on":
                raise
            g, factors, skipped = None, np.ones((bsz, 3)), str(exc)
    if g is not None:
        refits = [
            tls(p / factors[:, None, :], w, t, exact=exact, name=n)
            for p, t, w, n in zip(points, travel, used, label, strict=True)
        ]
        centroids = np.stack([c for c, _, _ in refits], axis=1)
        directions = np.stack([d for _, d, _ in refits], axis=1)
    else:
        centroids, directions = raw_c, raw_d
    return BatchFits(
        angles_rad=angles_between(directions),
        directions=directions,
        centroids=centroids,
        used=used,
        factors=factors,
        slopes_raw=np.stack([s.slope for s in stats], axis=1),
        sxx=np.stack([s.sxx for s in stats], axis=1),
        scatter_raw=np.stack([s.scatter for s in stats], axis=1),
        n_used=np.stack([s.n_used for s in stats], axis=1),
        centroids_raw=raw_c,
        directions_raw=raw_d,
        threshold_mm=np.stack([r.threshold_mm for r, _, _, _ in lines], axis=1),
        noise_mm=np.stack([r.noise_mm for r, _, _, _ in lines], axis=1),
        points_raw=points,
        drift=drift_fit,
        gain=g,
        calibration_skipped=skipped,
    )
