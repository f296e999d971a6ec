"""Compensation of non-orthogonal axes (paper §3.3, docs/reference.md §3).

O-XGH shares X with the stage and the XY plane, with Y on the +G side and
Z on the +H side. With the stage axis unit vectors as the columns of M
(expressed in O-XGH), M is upper triangular with a positive diagonal — the
R of a QR decomposition of the axis matrix in any frame — and a target r in
O-XGH is reached by the stage command C·r, C = M⁻¹.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from orthod.errors import EstimationError

#: Largest condition number of M accepted. C = M⁻¹ multiplies every target
#: error by up to this factor; a bench square to within degrees has cond(M)
#: close to 1 (1.3 at 80° between two axes), while 100 means an axis lies
#: within about half a degree of the plane of the other two — axes that are
#: coplanar in all but rounding, whose C would be a huge, meaningless matrix.
MAX_CONDITION = 100.0


@dataclass(frozen=True)
class Compensation:
    axes: np.ndarray  # M: stage axis unit vectors as columns, in O-XGH
    matrix: np.ndarray  # C = M⁻¹: O-XGH target → stage command
    frame: np.ndarray  # columns X, G, H of O-XGH in the measurement frame

    def command_for(self, target_xgh: np.ndarray) -> np.ndarray:
        """Stage displacement (mm along each axis) that reaches target_xgh (mm)."""
        return np.asarray(self.matrix @ np.asarray(target_xgh, dtype=float))


def stage_axes(stage_directions: np.ndarray, slopes: np.ndarray) -> np.ndarray:
    """Stage axis unit vectors (columns) in the measurement frame.

    Each trajectory j moves along ``stage_directions[j]`` (unit, stage
    coordinates) and its measured points advance by ``slopes[j]`` (mm per mm
    of travel, measurement frame). Then slopes = A·directions, solved in the
    least-squares sense; for axis trajectories A's columns are the fitted
    directions themselves.
    """
    d = np.asarray(stage_directions, dtype=float)
    g = np.asarray(slopes, dtype=float)
    if d.shape[0] < 3 or np.linalg.matrix_rank(d, tol=1e-6) < 3:
        raise EstimationError(
            "compensation needs trajectories along three independent stage directions"
        )
    a_t, *_ = np.linalg.lstsq(d, g, rcond=None)  # d @ Aᵀ = g
    a = a_t.T
    norms = np.linalg.norm(a, axis=0)
    if np.any(norms < 1e-12):
        raise EstimationError("a stage axis shows no motion in the measurement frame")
    return np.asarray(a / norms)


def compensation_from_axes(axes: np.ndarray) -> Compensation:
    """QR of the axis matrix, signs fixed so that M has a positive diagonal.

    Raises EstimationError when the axes are parallel, coplanar or so nearly
    coplanar that cond(M) exceeds :data:`MAX_CONDITION`: no usable compensation.
    """
    a = np.asarray(axes, dtype=float)
    q, r = np.linalg.qr(a)
    signs = np.sign(np.diag(r))
    if np.any(signs == 0):
        raise EstimationError("stage axes are parallel or coplanar: no compensation exists")
    cond = float(np.linalg.cond(r))
    if not cond <= MAX_CONDITION:
        raise EstimationError(
            f"stage axes are nearly coplanar (condition number {cond:.3g} > "
            f"{MAX_CONDITION:g}): a compensation would amplify every error by up to "
            f"{cond:.3g}; none given"
        )
    q = q * signs
    r = signs[:, None] * r
    m = np.triu(r)
    c = np.linalg.solve(m, np.eye(3))
    return Compensation(axes=m, matrix=np.triu(c), frame=q)
