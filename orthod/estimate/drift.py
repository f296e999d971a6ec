"""Sensor drift and reversal, separated from the lines' geometry (two passes).

Model. For line j, point n (either pass) and sensor k (u, v, w):

    s_jnk = c_jk + g_jk·t_jn + r_jk·p_jn + δ_k·τ_jn + ε_jnk

t the travel (mm along the trajectory, from the stage positions), p = 1 on
the way back and 0 on the way out, τ the time of the point (min since the
run's start, samples.csv ``time_s`` / 60), δ_k the drift rate of sensor k
(mm/min, one per sensor: it is the sensor and its mount warming, whatever
line the stage runs), r_j the reversal of line j (mm, Q-UVW: where the
block's faces stand on the way back minus on the way out at the same stage
position) and c_j the line's intercepts, which absorb each line's share of
the drift offset. ε is the sensor noise, independent between sensors, so the
three sensors are three separate least-squares problems on one design.

Identifiability. Within one pass the points of a line are taken in order
along it, τ ≈ a + b·t: a drift adds δ·b to the line's slope and no data of a
single pass can tell it from geometry (the design is singular). Out and back
over the same points, τ ≈ a + b·t out and a' − b·t back: the drift tilts
the two passes oppositely, the geometry does not, so δ is identified from
the slope difference of the passes, pooled over every line. The reversal
(a constant offset between the passes of a line) has to be a parameter too:
left out, the later mean time of the return pass would let a reversal pass
for drift.

Solution (Frisch–Waugh). Z_j = [1, t, p] over line j's used points; the
residuals of τ and s after regressing on Z_j are τ̃_j, s̃_j; then
δ̂ = Σ_j τ̃_jᵀ s̃_j / T with T = Σ_j ‖τ̃_j‖² (min²), and with β_j, γ_j the
coefficients of t and p in the regression of τ on Z_j, the drift-corrected
slope and reversal are ĝ_j = ĝ⁰_j − δ̂·β_j and r̂_j = r̂⁰_j − δ̂·γ_j (ĝ⁰, r̂⁰
those of s on Z_j alone). τ̃ is orthogonal to Z_j, so δ̂ is uncorrelated
with ĝ⁰ and r̂⁰: Var δ̂_k = σ_k²/T, Cov(ĝ_jk, ĝ_lk) = σ_k²(δ_jl/S_j + β_jβ_l/T),
Var r̂_jk = σ_k²((Z_jᵀZ_j)⁻¹_pp + γ_j²/T). The β_jβ_l/T term is what the
estimated drift leaves in the angles; with symmetric passes β_j ≈ 0 and it
is small.

Arrays carry a leading trial axis B (B = 1 for one run) so that the one
implementation serves the single-run analysis and the vectorised batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from orthod.errors import EstimationError

#: T / Σ‖τ − τ̄‖² below this: the times follow the travel, drift is not separable
MIN_TIME_INFO = 1e-4


@dataclass(frozen=True)
class DriftFit:
    """Drift rates and reversals of B trials (see module). Shapes: B trials, J lines."""

    rate: np.ndarray  # (B, 3) δ of sensors a, b, c (readings u, v, w), mm/min (0: not estimated)
    estimated: bool  # δ estimated (else fixed at 0 and only reversals fitted)
    info: np.ndarray  # (B,) T = Σ_j ‖τ̃_j‖², min²
    time_spread: np.ndarray  # (B,) Σ_j ‖τ_j − τ̄_j‖², min² (T relative to it: separability)
    beta: np.ndarray  # (B, J) min/mm: a drift of 1 mm/min adds β_j to line j's slope
    gamma: np.ndarray  # (B, J) min: … and γ_j to its reversal
    slope: np.ndarray  # (B, J, 3) drift-corrected readings per mm of travel, ĝ
    reversal: np.ndarray  # (B, J, 3) mm, r̂ (NaN for a line with one pass)
    reversal_unit_var: np.ndarray  # (B, J) (Z_jᵀZ_j)⁻¹_pp, 1/points (NaN: one pass)
    two_pass: np.ndarray  # (J,) bool: the line has points of both passes
    rss: np.ndarray  # (B, 3) residual sum of squares per sensor, mm²
    dof: np.ndarray  # (B,) residual degrees of freedom

    @property
    def noise_var(self) -> np.ndarray:
        """(B, 3) the regression's own estimate of each sensor's noise variance, mm²."""
        return np.asarray(self.rss / np.maximum(self.dof, 1.0)[:, None])

    def rate_u(self, noise_var: np.ndarray | None = None) -> np.ndarray:
        """(B, 3) standard uncertainty of each drift rate, mm/min (σ_k²/T)."""
        var = self.noise_var if noise_var is None else noise_var
        return np.asarray(np.sqrt(var / self.info[:, None]))

    def reversal_u(self, noise_var: np.ndarray | None = None) -> np.ndarray:
        """(B, J, 3) standard uncertainty of each reversal component, mm."""
        var = self.noise_var if noise_var is None else noise_var
        extra = self.gamma**2 / self.info[:, None] if self.estimated else 0.0
        return np.asarray(np.sqrt(var[:, None, :] * (self.reversal_unit_var + extra)[..., None]))

    def correct(
        self, j: int, points: np.ndarray, times_min: np.ndarray, passes: np.ndarray
    ) -> np.ndarray:
        """Line j's readings (B, M, 3) with the drift and its reversal removed.

        What remains is referred to time 0 and to the outward pass.
        """
        tau = np.broadcast_to(np.asarray(times_min, float), points.shape[:2])
        out = points - self.rate[:, None, :] * tau[..., None]
        if self.two_pass[j]:
            p = np.broadcast_to(np.asarray(passes, float), points.shape[:2])
            out = out - self.reversal[:, j, None, :] * p[..., None]
        return np.asarray(out)

    def extra_parameters(self) -> np.ndarray:
        """(J,) parameters per line beyond a line's own two (for noise degrees of freedom)."""
        share = 1.0 / len(self.two_pass) if self.estimated else 0.0
        return np.asarray(self.two_pass.astype(float) + share)


def _design(t: np.ndarray, p: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    cols = [np.ones(shape), np.broadcast_to(t, shape)]
    if p is not None:
        cols.append(np.broadcast_to(p, shape))
    return np.stack(cols, axis=-1)  # (B, M, c)


def fit_drift(
    points: list[np.ndarray],
    travel: list[np.ndarray],
    times_min: list[np.ndarray],
    passes: list[np.ndarray],
    used: list[np.ndarray] | None = None,
    *,
    estimate_rate: bool = True,
) -> DriftFit:
    """Drift rates, drift-corrected slopes and reversals of B trials (see module).

    points (B, M_j, 3) mm Q-UVW per line j; travel (M_j,) or (B, M_j) mm;
    times_min (M_j,) or (B, M_j) min since the run's start; passes (M_j,)
    0 out / 1 back; used (B, M_j) bool, the points the rejection kept (all
    when None). ``estimate_rate`` False fixes δ = 0 (reversals only).
    """
    b = points[0].shape[0]
    nj = len(points)
    two = np.array(
        [bool(np.any(np.asarray(p) == 1) and np.any(np.asarray(p) == 0)) for p in passes]
    )
    tau_res, s_res, coef_tau, coef_s, ainv_pp = [], [], [], [], []
    spread = np.zeros(b)
    dof = np.zeros(b)
    for j in range(nj):
        pts = np.asarray(points[j], dtype=float)
        m = pts.shape[1]
        w = np.ones((b, m)) if used is None else np.asarray(used[j], dtype=float)
        tau = np.broadcast_to(np.asarray(times_min[j], dtype=float), (b, m))
        z = _design(
            np.asarray(travel[j], float), np.asarray(passes[j], float) if two[j] else None, (b, m)
        )
        zw = z * w[..., None]
        zwt = np.swapaxes(zw, 1, 2)  # (B, c, M)
        ainv = np.linalg.inv(zwt @ z)
        ct = (ainv @ (zwt @ tau[..., None]))[..., 0]
        cs = ainv @ (zwt @ pts)
        tau_res.append((tau - (z @ ct[..., None])[..., 0]) * w)
        s_res.append((pts - z @ cs) * w[..., None])
        coef_tau.append(ct)
        coef_s.append(cs)
        ainv_pp.append(ainv[:, 2, 2] if two[j] else np.full(b, np.nan))
        nw = w.sum(axis=-1)
        tbar = (tau * w).sum(axis=-1) / nw
        spread += (((tau - tbar[:, None]) * w) ** 2).sum(axis=-1)
        dof += nw - z.shape[-1]
    # builtin sum, in this order: the totals are byte-for-byte what they were
    info = np.asarray(sum(np.sum(r * r, axis=-1) for r in tau_res))
    if estimate_rate:
        num = sum((r[:, None, :] @ s)[:, 0, :] for r, s in zip(tau_res, s_res, strict=True))
        with np.errstate(invalid="ignore", divide="ignore"):
            rate = num / info[:, None]
        dof = dof - 1.0
    else:
        rate = np.zeros((b, 3))
    rss = np.asarray(
        sum(
            np.sum((s - r[..., None] * rate[:, None, :]) ** 2, axis=1)
            for r, s in zip(tau_res, s_res, strict=True)
        )
    )
    beta = np.stack([c[:, 1] for c in coef_tau], axis=1)
    gamma = np.stack([c[:, 2] if two[j] else np.zeros(b) for j, c in enumerate(coef_tau)], axis=1)
    slope = np.stack([c[:, 1, :] for c in coef_s], axis=1) - beta[..., None] * rate[:, None, :]
    rev = np.stack(
        [c[:, 2, :] if two[j] else np.full((b, 3), np.nan) for j, c in enumerate(coef_s)], axis=1
    )
    rev = rev - gamma[..., None] * rate[:, None, :]
    return DriftFit(
        rate=rate,
        estimated=estimate_rate,
        info=info,
        time_spread=spread,
        beta=beta,
        gamma=gamma,
        slope=slope,
        reversal=rev,
        reversal_unit_var=np.stack(ainv_pp, axis=1),
        two_pass=two,
        rss=rss,
        dof=dof,
    )


def check_separable(fit: DriftFit, names: list[str]) -> None:
    """Raise when the points' times cannot tell a drift from the lines' geometry."""
    ratio = fit.info / np.maximum(fit.time_spread, 1e-300)
    if fit.estimated and not np.all(ratio > MIN_TIME_INFO):
        single = [n for n, two in zip(names, fit.two_pass, strict=True) if not two]
        why = (
            f"trajectories {', '.join(repr(n) for n in single)} have one pass"
            if single
            else "the points' times follow their positions along every line"
        )
        raise EstimationError(
            "analysis.drift: estimate cannot separate a drift from the lines' geometry: "
            f"{why}; within one pass a drift linear in time is one more slope of each line. "
            "Run the campaign with acquisition.passes: 2 (out and back over the same "
            "points), or set analysis.drift: auto or none"
        )


def drift_angle_variance(
    jac_slopes: np.ndarray, beta: np.ndarray, info: np.ndarray, noise_var: np.ndarray
) -> np.ndarray:
    """(…, P) rad²: what the estimated drift leaves in each included angle.

    jac_slopes (…, J, 3, P) ∂angle/∂slope (rad per mm/mm), beta (…, J)
    min/mm, info (…,) min², noise_var (…, 3) mm². Σ_k σ_k²/T·(Σ_j J_jkp β_j)².
    """
    lever = np.einsum("...jkp,...j->...kp", jac_slopes, beta)
    return np.asarray(np.einsum("...k,...kp->...p", noise_var / info[..., None], lever**2))


def predicted_drift_bias(jac_slopes: np.ndarray, beta: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """(…, P) rad: the bias a drift ``rate`` (…, 3) mm/min puts into each angle when it
    is not removed (first order: each line's slope moves by rate·β_j)."""
    return np.asarray(np.einsum("...jkp,...j,...k->...p", jac_slopes, beta, rate))


__all__ = [
    "MIN_TIME_INFO",
    "DriftFit",
    "check_separable",
    "drift_angle_variance",
    "fit_drift",
    "predicted_drift_bias",
]
