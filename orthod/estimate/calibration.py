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


def scale_factors_from_gain(gain: np.ndarray) -> np.ndarray:
    """k from G (…, 3, 3): solve (G∘G)ᵀ q = 1, k = 1/√q. NaN where q ≤ 0."""
    g = np.asarray(gain, dtype=float)
    m = np.swapaxes(g * g, -1, -2)
    ones = np.ones((*g.shape[:-1], 1))
    q = np.linalg.solve(m, ones)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(q > 0, 1.0 / np.sqrt(np.where(q > 0, q, 1.0)), np.nan)


#: the encoders' scatter matrix ÷ its trace with a singular value below this: the
#: trajectories do not span three stage directions
RANK_TOL = 1e-9

_RANK_MESSAGE = (
    "scale calibration needs trajectories along three independent stage directions "
    "(or set analysis.scale_calibration: none)"
)


def gain(
    readings: list[np.ndarray],
    positions: list[np.ndarray],
    used: list[np.ndarray],
    *,
    exact: bool = False,
) -> np.ndarray:
    """G (B, 3, 3) by least squares: readings = G·positions + one intercept per trajectory.

    The one implementation of the gain regression, for B trials at once.
    readings (B, N_j, 3) mm Q-UVW and positions (B or 1, N_j, 3) mm O-XYZ per
    trajectory j; used (B, N_j) bool, the points the rejection kept. G =
    (Σ r̃ẽᵀ)(Σ ẽẽᵀ)⁻¹ with r̃, ẽ each trajectory's kept points less their
    mean. EstimationError when some trial's positions do not span three
    stage directions (every trial of a Monte Carlo shares the design, so
    one lacking is all lacking).

    ``exact`` (one run): per trial, on the kept points selected by index (a
    trajectory with fewer than two left out), the arithmetic results.json
    has always been computed with; otherwise the kept points weighted by the
    0/1 mask, no loop over trials (the same G to rounding; see
    :mod:`orthod.estimate.lines` for why both).
    """
    if exact:
        out = []
        for b in range(readings[0].shape[0]):
            a = np.zeros((3, 3))  # Σ r̃ ẽᵀ
            bm = np.zeros((3, 3))  # Σ ẽ ẽᵀ
            for r, e, m in zip(readings, positions, used, strict=True):
                rb = np.asarray(r[b], dtype=float)[m[b]]
                eb = np.asarray(e[min(b, len(e) - 1)], dtype=float)[m[b]]
                if len(rb) < 2:
                    continue
                rt = rb - rb.mean(axis=0)
                et = eb - eb.mean(axis=0)
                a += rt.T @ et
                bm += et.T @ et
            _check_rank(bm[None])
            out.append(np.linalg.solve(bm, a.T).T)
        return np.array(out)
    acc: np.ndarray | float = 0.0
    bacc: np.ndarray | float = 0.0
    for p, e, w in zip(readings, positions, used, strict=True):
        wf = w.astype(float)[..., None]
        n = wf.sum(axis=1)
        e = np.broadcast_to(e, p.shape)
        pt = (p - (wf * p).sum(axis=1, keepdims=True) / n[:, None]) * wf
        et = (e - (wf * e).sum(axis=1, keepdims=True) / n[:, None]) * wf
        acc = acc + np.matmul(np.swapaxes(pt, 1, 2), et)
        bacc = bacc + np.matmul(np.swapaxes(et, 1, 2), et)
    bm_all = np.asarray(bacc)
    _check_rank(bm_all)
    return np.swapaxes(np.linalg.solve(bm_all, np.swapaxes(np.asarray(acc), -1, -2)), -1, -2)


def _check_rank(bm: np.ndarray) -> None:
    """EstimationError unless every Σẽẽᵀ (B, 3, 3) has full rank (relative to its trace)."""
    scale = np.maximum(np.trace(bm, axis1=-2, axis2=-1), 1e-300)
    if np.any(np.linalg.matrix_rank(bm / scale[:, None, None], tol=RANK_TOL) < 3):
        raise EstimationError(_RANK_MESSAGE)


def gain_matrix(
    readings: list[np.ndarray], positions: list[np.ndarray], used: list[np.ndarray]
) -> np.ndarray:
    """G (3, 3) of one run (readings, positions (N_j, 3) mm, used (N_j,)):
    :func:`gain` on a batch of one."""
    g = gain(
        [np.asarray(r, dtype=float)[None] for r in readings],
        [np.asarray(e, dtype=float)[None] for e in positions],
        [np.asarray(m, dtype=bool)[None] for m in used],
        exact=True,
    )
    return np.asarray(g[0])


def check_factors(k: np.ndarray) -> None:
    """EstimationError when some scale factor has no solution (NaN: q ≤ 0)."""
    if not np.all(np.isfinite(k)):
        raise EstimationError(
            "scale calibration has no solution (readings inconsistent with unit stage axes); "
            "check the encoder scale or set analysis.scale_calibration: none"
        )


def fit_scale_calibration(
    readings: list[np.ndarray], positions: list[np.ndarray], used: list[np.ndarray]
) -> ScaleCalibration:
    """The three scale factors from readings and encoder positions (see module)."""
    g = gain_matrix(readings, positions, used)
    k = scale_factors_from_gain(g)
    check_factors(k)
    return ScaleCalibration(factors=k, gain=g)
