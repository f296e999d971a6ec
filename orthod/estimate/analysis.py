"""One analysis of one campaign's samples: lines, angles, verdicts, compensation.

``analyze`` is pure: arrays in (one :class:`TrajectorySamples` per
trajectory, in campaign order), the results document of SPEC §5 out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from orthod.config import AnalysisConfig
from orthod.errors import EstimationError
from orthod.estimate.angles import angle_record, included_angle_deg, overall_verdict, pairs
from orthod.estimate.compensation import compensation_from_axes, stage_axes
from orthod.estimate.lines import LineFit, fit_with_rejection

RESULTS_SCHEMA = "orthod.results/1"


@dataclass(frozen=True)
class TrajectorySamples:
    """The recorded points of one trajectory (rows of samples.csv)."""

    name: str
    index: np.ndarray  # (N,) point index along the trajectory
    cmd: np.ndarray  # (N, 3) commanded stage position, mm, O-XYZ
    enc: np.ndarray | None  # (N, 3) encoder readings, mm, O-XYZ (None: no encoders)
    s: np.ndarray  # (N, 3) mean sensor readings u, v, w, mm, Q-UVW
    s_sd: np.ndarray | None = None  # (N, 3) their standard deviation over n reads
    n: np.ndarray | None = None  # (N,) reads averaged per point

    @property
    def stage_positions(self) -> np.ndarray:
        """The position truth: encoders where present, else the commands."""
        return self.enc if self.enc is not None else self.cmd

    def stage_direction(self) -> np.ndarray:
        """Unit direction of travel in stage coordinates (first to last command)."""
        span = self.cmd[-1] - self.cmd[0]
        norm = float(np.linalg.norm(span))
        if norm < 1e-12:
            raise EstimationError(f"trajectory {self.name!r}: zero travel (commands do not move)")
        return span / norm

    def travel(self) -> np.ndarray:
        """Distance travelled from the first point along the stage direction, mm."""
        pos = self.stage_positions
        return (pos - pos[0]) @ self.stage_direction()


def _slope(fit: LineFit, points: np.ndarray, travel: np.ndarray) -> np.ndarray:
    """Measured advance per mm of stage travel (vector, measurement frame)."""
    used = fit.used
    along = fit.line.along(points[used])
    t = travel[used] - travel[used].mean()
    var = float(t @ t)
    if var <= 0:
        raise EstimationError("zero travel among the points used")
    return fit.line.direction * float(along @ t) / var


def _angle_u_deg(fa: LineFit, pa: np.ndarray, fb: LineFit, pb: np.ndarray) -> float:
    """Closed-form standard uncertainty of the included angle, deg.

    Only noise across a line in the plane of the two directions moves the
    angle: for line a, var = σ²/Σ(t−t̄)² with σ² the residual variance along
    the in-plane normal (N−2 degrees of freedom) and t the along-line
    coordinates; the two lines are independent.
    """
    total = 0.0
    for f, p, other in ((fa, pa, fb.direction), (fb, pb, fa.direction)):
        d = f.direction
        normal = other - (other @ d) * d
        norm = float(np.linalg.norm(normal))
        if norm < 1e-12:
            return float("nan")
        normal /= norm
        used = p[f.used]
        rel = used - f.point
        r = rel @ normal
        t = rel @ d
        dof = max(len(used) - 2, 1)
        total += float(r @ r) / dof / float(t @ t)
    return math.degrees(math.sqrt(total))


def fit_trajectories(
    trajs: list[TrajectorySamples],
    cfg: AnalysisConfig,
    points: list[np.ndarray],
    resolution_mm: float = 0.0,
) -> list[LineFit]:
    out = cfg.outliers
    return [
        fit_with_rejection(
            p,
            t.travel(),
            method=out.method,
            k=out.k,
            max_fraction=out.max_fraction,
            threshold_mm=out.threshold_mm,
            resolution_mm=resolution_mm,
            name=t.name,
        )
        for t, p in zip(trajs, points, strict=True)
    ]


def analyze(
    trajs: list[TrajectorySamples], cfg: AnalysisConfig | None = None, *, resolution_mm: float = 0.0
) -> dict:
    """Analyse a campaign's samples; returns the results.json document."""
    cfg = (cfg or AnalysisConfig()).effective()
    if len(trajs) < 2:
        raise EstimationError(f"{len(trajs)} trajectory in the data; angles need at least 2")
    points = [np.asarray(t.s, dtype=float) for t in trajs]
    fits = fit_trajectories(trajs, cfg, points, resolution_mm)
    names = [t.name for t in trajs]

    lines: dict[str, dict] = {}
    for t, f, p in zip(trajs, fits, points, strict=True):
        d = f.line.distances(p)
        lines[t.name] = {
            "point_mm": f.point.tolist(),
            "direction": f.direction.tolist(),
            "points": len(p),
            "used": int(f.used.sum()),
            "rejected": [int(t.index[i]) for i in f.rejected],
            "rms_residual_mm": float(np.sqrt(np.mean(d[f.used] ** 2))),
            "stage_direction": t.stage_direction().tolist(),
            "travel_mm": float(np.ptp(t.travel())),
            "rejection_threshold_mm": f.threshold_mm,
        }

    angles: dict[str, dict] = {}
    for i, j, pair in pairs(names):
        a, b = fits[i].direction, fits[j].direction
        if float(np.linalg.norm(np.cross(a, b))) < 1e-9:
            raise EstimationError(
                f"trajectories {names[i]!r} and {names[j]!r} are parallel: no included angle"
            )
        angle = included_angle_deg(a, b)
        u = _angle_u_deg(fits[i], points[i], fits[j], points[j])
        angles[pair] = angle_record(angle, u, cfg.uncertainty.k, cfg.threshold_deg)
    verdicts = [a["verdict"] for a in angles.values()]

    compensation: dict | None
    try:
        dirs = np.array([t.stage_direction() for t in trajs])
        slopes = np.array(
            [_slope(f, p, t.travel()) for t, f, p in zip(trajs, fits, points, strict=True)]
        )
        comp = compensation_from_axes(stage_axes(dirs, slopes))
        compensation = {
            "axes": comp.axes.tolist(),
            "matrix": comp.matrix.tolist(),
            "frame_in_measurement": comp.frame.tolist(),
        }
    except EstimationError as exc:
        compensation = {"axes": None, "matrix": None, "reason": str(exc)}

    overall = overall_verdict(verdicts)
    return {
        "schema": RESULTS_SCHEMA,
        "lines": lines,
        "angles": angles,
        "threshold_deg": cfg.threshold_deg,
        "orthogonal": overall == "orthogonal",
        "verdict": overall,
        "deviation_sign": "deviation = angle − 90°; positive means obtuse",
        "compensation": compensation,
        "method": {
            "analysis": cfg.method,
            "line_fit": "total least squares",
            "outliers": cfg.outliers.model_dump(),
            "scale_calibration": "none",
            "uncertainty": {"method": "closed-form", "k": cfg.uncertainty.k},
            "resolution_mm": resolution_mm,
        },
    }
