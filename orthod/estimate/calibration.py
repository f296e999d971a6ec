"""Encoder-referenced scale calibration of the three sensors (docs/reference.md §6).

A sensor whose beam is tilted from its face's normal, or whose gain is off,
reads the face's displacement times a factor k_i (reading = k_i × the
displacement along the face normal). The faces are square, so without the
factors the stage axes would appear in Q-UVW as the columns of
G = D·F·A, D = diag(k), F orthogonal (the face normals), A the true axes —
each of unit length per mm of encoder travel. Hence, with G estimated, the
column norms of D⁻¹·G must be 1:

    Σ_i G_ij² q_i = 1 for every stage axis j,   q_i = 1/k_i²,

three linear equations for three unknowns.

G comes from regressing the sensor readings (mm, Q-UVW) on the encoder
positions (mm, O-XYZ) over all trajectories at once, each trajectory with
its own intercept, using only the points the gross-error rejection kept.
Axis trajectories and virtual ones work alike; the trajectories must span
three independent stage directions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from orthod.errors import EstimationError

SENSOR_AXES = ("u", "v", "w")


@dataclass(frozen=True)
class ScaleCalibration:
    """Scale factors k (reading per mm of face displacement) of sensors u, v, w."""

    factors: np.ndarray  # (3,) k_u, k_v, k_w
    gain: np.ndarray  # (3, 3) G: readings per mm of encoder travel, columns = stage axes

    def correct(self, readings: np.ndarray) -> np.ndarray:
        """Readings (…, 3) mm divided by their sensor's factor."""
        return np.asarray(np.asarray(readings, dtype=float) / self.factors)

    def tilt_deg(self) -> dict[str, float]:
        """The tilt arccos(1/k) each factor implies, deg, only where k ≥ 1."""
        return {
            ax: math.degrees(math.acos(1.0 / float(k)))
            for ax, k in zip(SENSOR_AXES, self.factors, strict=True)
            if k >= 1.0
        }

    def record(self, source: str) -> dict[str, Any]:
        return {
            "scale_factors": dict(zip(SENSOR_AXES, self.factors.tolist(), strict=True)),
            "tilt_deg": self.tilt_deg(),
            "gain_mm_per_mm": self.gain.tolist(),
            "source": source,
        }


def scale_factors_from_gain(gain: np.ndarray) -> np.ndarray:
    """k from G (…, 3, 3): solve (G∘G)ᵀ q = 1, k = 1/√q. NaN where q ≤ 0."""
    g = np.asarray(gain, dtype=float)
    m = np.swapaxes(g * g, -1, -2)
    ones = np.ones((*g.shape[:-1], 1))
    q = np.linalg.solve(m, ones)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(q > 0, 1.0 / np.sqrt(np.where(q > 0, q, 1.0)), np.nan)


def gain_matrix(
    readings: list[np.ndarray], positions: list[np.ndarray], used: list[np.ndarray]
) -> np.ndarray:
    """G (3, 3) by least squares: readings = G·positions + one intercept per trajectory.

    readings and positions are (N_j, 3) per trajectory (mm); used masks the
    points kept by the rejection.
    """
    a = np.zeros((3, 3))  # Σ r̃ ẽᵀ
    b = np.zeros((3, 3))  # Σ ẽ ẽᵀ
    for r, e, m in zip(readings, positions, used, strict=True):
        r = np.asarray(r, dtype=float)[m]
        e = np.asarray(e, dtype=float)[m]
        if len(r) < 2:
            continue
        rt = r - r.mean(axis=0)
        et = e - e.mean(axis=0)
        a += rt.T @ et
        b += et.T @ et
    scale = max(float(np.trace(b)), 1e-300)
    if np.linalg.matrix_rank(b / scale, tol=1e-9) < 3:
        raise EstimationError(
            "scale calibration needs trajectories along three independent stage directions "
            "(or set analysis.scale_calibration: none)"
        )
    return np.linalg.solve(b, a.T).T


def fit_scale_calibration(
    readings: list[np.ndarray], positions: list[np.ndarray], used: list[np.ndarray]
) -> ScaleCalibration:
    """The three scale factors from readings and encoder positions (see module)."""
    g = gain_matrix(readings, positions, used)
    k = scale_factors_from_gain(g)
    if not np.all(np.isfinite(k)):
        raise EstimationError(
            "scale calibration has no solution (readings inconsistent with unit stage axes); "
            "check the encoder scale or set analysis.scale_calibration: none"
        )
    return ScaleCalibration(factors=k, gain=g)
