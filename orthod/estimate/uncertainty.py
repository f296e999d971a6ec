"""Standard uncertainty of the included angles: closed form and Monte Carlo.

Closed form (GUM, first order). Points of trajectory j are
p_n = c_j + g_j·t_n + ε_n with t the travel (mm) and ε the sensor noise,
covariance Σ (mm², Q-UVW; the three sensors are independent, so Σ is
diagonal). To first order the TLS direction of the line is the direction of
the regression slope g_j, whose error η_j = Σ ε_n (t_n − t̄)/Σ(t − t̄)² has
covariance Σ/S_j, S_j = Σ(t − t̄)², independent between trajectories. The
angles after the optional scale calibration are functions of the slopes
alone — the calibration's gain matrix is G = [Σ_j g_j u_jᵀ S_j][Σ_j u_j u_jᵀ S_j]⁻¹
(u_j the unit stage direction of trajectory j) and the corrected slopes are
g_j/k — so u² = J·Cov·Jᵀ with J the Jacobian of the angles with respect to
the slopes (and to the Type-B inputs), taken by central differences over a
batch. This includes the calibration's own uncertainty (noise along the
lines moves k) and reduces, without calibration, to the classic
σ⊥²/S per line with σ⊥ the noise across the line in the plane of the pair.

Σ is estimated from the residuals of all lines together: for line j the
residual scatter Σ ρρᵀ has expectation (N_j − 2)·P_j Σ P_j (P_j the
projector ⟂ the line), linear in the three sensor variances, which are
solved for by least squares and floored at the readings' resolution²/12.

An estimated sensor drift (two passes, :mod:`orthod.estimate.drift`) adds
σ_k²·β_jβ_l/T to the covariance of slopes j, l of sensor k: the part of the
drift estimate's own uncertainty left in the lines (``closed_form(drift=)``).

Type-B inputs (only when given, defaults zero): the relative scale
uncertainty of each sensor (it cancels when the scale calibration runs),
the squareness of each pair of gauge-block faces (a shear of the reading
frame), the encoder resolution (uniform quantisation of the travel).

The budget (ISO/IEC Guide 98-3, uncorrelated inputs): u² is the sum of
independent components — the sensors' noise across the lines (the line
fit), the noise acting through the scale calibration's factors, and each
Type-B input given — see :func:`closed_form`. Their quadrature sum is u.

Monte Carlo (JCGM 101): trials of synthetic data — the fitted model plus
noise drawn from Σ and the Type-B distributions — each analysed by the
whole vectorised pipeline (rejection and calibration included); u is the
trials' standard deviation and U the half-width of the shortest 95 %
coverage interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from orthod.estimate.batch import analyze_batch, angles_between, pair_indices
from orthod.estimate.settings import RejectionRule

FD_STEP = 1e-6


@dataclass(frozen=True)
class TypeB:
    """Systematic inputs of the budget (standard uncertainties)."""

    scale_rel: float = 0.0  # relative, per sensor
    face_squareness_rad: float = 0.0  # per pair of faces
    encoder_resolution_mm: float = 0.0  # quantisation step of the encoders


def noise_covariance(
    scatter: np.ndarray,
    n_used: np.ndarray,
    directions: np.ndarray,
    resolution_mm: float = 0.0,
) -> np.ndarray:
    """Diagonal Σ (…, 3, 3) mm² of the three sensors from the residual scatters.

    scatter (…, J, 3, 3) Σρρᵀ about each raw line, n_used (…, J), raw unit
    directions (…, J, 3).
    """
    d = directions
    proj = np.eye(3) - d[..., :, None] * d[..., None, :]  # (…, J, 3, 3)
    # E[scatter_kl]/(n−2) = Σ_i σ_i² P_ki P_li  → design (…, J·9, 3)
    design = proj[..., :, :, None, :] * proj[..., :, None, :, :]  # (…, J, k, l, i)
    dof = np.maximum(n_used - 2.0, 1.0)
    obs = scatter / dof[..., None, None]
    lead = design.shape[:-4]
    a = design.reshape(*lead, -1, 3)
    y = obs.reshape(*lead, -1)
    ata = np.einsum("...mi,...mj->...ij", a, a)
    aty = np.einsum("...mi,...m->...i", a, y)
    var = np.linalg.solve(ata, aty[..., None])[..., 0]
    var = np.maximum(var, resolution_mm**2 / 12.0)
    var = np.maximum(var, 1e-30)
    return var[..., :, None] * np.eye(3)


def calibrated_slopes(g: np.ndarray, stage_dirs: np.ndarray, sxx: np.ndarray) -> np.ndarray:
    """Slopes (…, J, 3) divided by the scale factors the calibration would find."""
    k = scale_factors_from_slopes(g, stage_dirs, sxx)
    return np.asarray(g / k[..., None, :])


def angles_from_slopes(
    g: np.ndarray,
    stage_dirs: np.ndarray,
    sxx: np.ndarray,
    calibrate: bool,
    scale: np.ndarray | None = None,
    shear: np.ndarray | None = None,
) -> np.ndarray:
    """Included angles (…, P) rad of the lines with slopes g (…, J, 3).

    ``scale`` (…, 3) relative sensor scale errors and ``shear`` (…, 3) face
    squareness errors (rad, pairs UV, UW, VW) perturb the readings first.
    """
    if scale is not None:
        g = g * (1.0 + scale[..., None, :])
    if shear is not None:
        s = np.zeros((*shear.shape[:-1], 3, 3))
        for n, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
            s[..., i, j] = s[..., j, i] = 0.5 * shear[..., n]
        g = g + np.einsum("...ab,...jb->...ja", s, g)
    if calibrate:
        g = calibrated_slopes(g, stage_dirs, sxx)
    d = g / np.linalg.norm(g, axis=-1, keepdims=True)
    return angles_between(d)


def angle_jacobian(
    slopes: np.ndarray, sxx: np.ndarray, stage_dirs: np.ndarray, calibrate: bool
) -> np.ndarray:
    """∂angle/∂input (…, 3J + 6, P) rad per unit, by central differences.

    Inputs in order: the J slopes' three components (mm/mm), the three
    relative sensor scale errors, the three face squareness errors (rad).
    """
    g = np.asarray(slopes, dtype=float)
    lead = g.shape[:-2]
    nj = g.shape[-2]
    n_in = 3 * nj + 6
    h = FD_STEP
    eye = np.eye(n_in) * h
    x = np.concatenate([eye, -eye], axis=0)  # (2n, n): +h then −h on each input
    dg = x[:, : 3 * nj].reshape(2 * n_in, nj, 3)
    dsc = x[:, 3 * nj : 3 * nj + 3]
    dsh = x[:, 3 * nj + 3 :]
    gp = g[..., None, :, :] + dg  # (…, 2n, J, 3)
    sx = np.broadcast_to(sxx[..., None, :], (*lead, 2 * n_in, nj))
    ang = angles_from_slopes(gp, stage_dirs, sx, calibrate, scale=dsc, shear=dsh)
    return np.asarray((ang[..., :n_in, :] - ang[..., n_in:, :]) / (2 * h))


# Names of the budget components (``uncertainty_budget`` in results.json). A
# component is one independent group of inputs; the variances add.
NOISE = "sensor noise (line fit)"
CALIBRATION = "scale calibration"
LINEARITY = "sensor linearity"
SENSOR_SCALE = "sensor scale"
ARTIFACT = "artifact (gauge-block face squareness)"
ENCODERS = "encoders (resolution)"
DRIFT = "drift"


@dataclass(frozen=True)
class ClosedForm:
    """The closed-form propagation of one campaign (or a batch of them).

    ``variances`` maps a budget component to its contribution (…, P) rad² to
    each angle's u²; they are independent and add. ``jac_slopes`` (…, J, 3,
    P) is ∂θ/∂g (rad per mm/mm), ``k_jac`` (…, J, 3, 3) ∂k/∂g of the scale
    factors (zeros without calibration), ``cov_slopes`` (…, J, 3, 3) the
    slopes' covariance (noise, linearity and encoders).
    """

    variances: dict[str, np.ndarray]
    jac_slopes: np.ndarray
    k_jac: np.ndarray
    cov_slopes: np.ndarray

    @property
    def u(self) -> np.ndarray:
        """Combined standard uncertainty (…, P) rad: the quadrature sum."""
        return np.sqrt(sum(self.variances.values()))

    def scale_factor_u(self) -> np.ndarray:
        """Standard uncertainty (…, 3) of the scale factors k the calibration finds."""
        return np.asarray(
            np.sqrt(
                np.einsum("...jai,...jab,...jbi->...i", self.k_jac, self.cov_slopes, self.k_jac)
            )
        )


def scale_factors_from_slopes(g: np.ndarray, stage_dirs: np.ndarray, sxx: np.ndarray) -> np.ndarray:
    """The scale factors (…, 3) the calibration finds from slopes g (…, J, 3)."""
    from orthod.estimate.calibration import scale_factors_from_gain

    u = np.broadcast_to(stage_dirs, g.shape)
    a = np.einsum("...j,...ja,...jb->...ab", sxx, g, u)
    b = np.einsum("...j,...ja,...jb->...ab", sxx, u, u)
    gm = np.swapaxes(np.linalg.solve(b, np.swapaxes(a, -1, -2)), -1, -2)
    return scale_factors_from_gain(gm)


def closed_form(
    slopes: np.ndarray,
    sxx: np.ndarray,
    stage_dirs: np.ndarray,
    sigma: np.ndarray,
    calibrate: bool,
    type_b: TypeB = TypeB(),
    linearity_mm: float = 0.0,
    drift: tuple[np.ndarray, np.ndarray] | None = None,
) -> ClosedForm:
    """The budget of each included angle (see module and :class:`ClosedForm`).

    slopes (…, J, 3) raw mm/mm, sxx (…, J) mm², stage_dirs (J, 3) unit in
    O-XYZ, sigma (…, 3, 3) mm² the sensors' noise; ``linearity_mm`` a Type-B
    deviation of every reading, independent between points and sensors.

    The noise is split by where it acts: a sensor's noise across a line of
    the pair moves that line's direction (``NOISE``); the noise of the
    sensor that follows a line's travel (its largest slope component), and
    every sensor's noise on the other lines, acts only through the scale
    factors it moves (``CALIBRATION``, present when the calibration runs).
    With Σ diagonal the inputs (line j, sensor a) are independent, so the
    split is exact. ``drift`` (β (…, J) min/mm, T (…,) min²) of an estimated
    drift (:mod:`orthod.estimate.drift`) adds what its uncertainty leaves in
    the slopes (``DRIFT``).
    """
    g = np.asarray(slopes, dtype=float)
    lead = g.shape[:-2]
    nj = g.shape[-2]
    h = FD_STEP
    jac = angle_jacobian(g, sxx, stage_dirs, calibrate)  # (…, 3J + 6, P)
    jg = jac[..., : 3 * nj, :].reshape(*lead, nj, 3, -1)
    npairs = jg.shape[-1]
    inv_sxx = 1.0 / sxx[..., :, None, None]
    cov_noise = sigma[..., None, :, :] * inv_sxx  # (…, J, 3, 3)
    var_noise = np.einsum("...jap,...jab,...jbp->...p", jg, cov_noise, jg)
    variances: dict[str, np.ndarray] = {}
    if calibrate:
        # (line j, sensor a) terms that act through the scale factors
        along = np.argmax(np.abs(g), axis=-1)  # (…, J) the sensor following each travel
        via_k = np.ones((*lead, nj, 3, npairs), dtype=bool)
        for p, (i, m) in enumerate(pair_indices(nj)):
            for j in (i, m):
                via_k[..., j, :, p] = np.arange(3) == along[..., j, None]
        diag = np.diagonal(cov_noise, axis1=-2, axis2=-1)  # (…, J, 3)
        var_cal = np.sum(np.where(via_k, jg**2 * diag[..., None], 0.0), axis=(-3, -2))
        variances[NOISE] = np.maximum(var_noise - var_cal, 0.0)
        variances[CALIBRATION] = var_cal
    else:
        variances[NOISE] = var_noise
    cov_g = cov_noise
    if linearity_mm:
        cov_lin = linearity_mm**2 * np.eye(3) * inv_sxx
        variances[LINEARITY] = np.einsum("...jap,...jab,...jbp->...p", jg, cov_lin, jg)
        cov_g = cov_g + cov_lin
    if type_b.encoder_resolution_mm:
        q = type_b.encoder_resolution_mm**2 / 12.0
        cov_enc = q * inv_sxx * (g[..., :, None] * g[..., None, :])
        variances[ENCODERS] = np.einsum("...jap,...jab,...jbp->...p", jg, cov_enc, jg)
        cov_g = cov_g + cov_enc
    if type_b.scale_rel:
        variances[SENSOR_SCALE] = type_b.scale_rel**2 * np.sum(
            jac[..., 3 * nj : 3 * nj + 3, :] ** 2, axis=-2
        )
    if type_b.face_squareness_rad:
        variances[ARTIFACT] = type_b.face_squareness_rad**2 * np.sum(
            jac[..., 3 * nj + 3 :, :] ** 2, axis=-2
        )
    if drift is not None:
        from orthod.estimate.drift import drift_angle_variance

        beta, info = drift
        noise_var = np.diagonal(sigma, axis1=-2, axis2=-1) + linearity_mm**2
        variances[DRIFT] = drift_angle_variance(jg, beta, info, noise_var)
    if calibrate:
        # ∂k/∂g by the same central differences (the calibration alone)
        e3 = np.eye(3 * nj).reshape(3 * nj, nj, 3) * h
        gk = g[..., None, :, :] + np.concatenate([e3, -e3], axis=0)
        sk = np.broadcast_to(sxx[..., None, :], (*lead, 6 * nj, nj))
        kk = scale_factors_from_slopes(gk, stage_dirs, sk)  # (…, 6J, 3)
        k_jac = ((kk[..., : 3 * nj, :] - kk[..., 3 * nj :, :]) / (2 * h)).reshape(*lead, nj, 3, 3)
    else:
        k_jac = np.zeros((*lead, nj, 3, 3))
    return ClosedForm(variances=variances, jac_slopes=jg, k_jac=k_jac, cov_slopes=cov_g)


def shortest_interval(samples: np.ndarray, p: float = 0.95) -> tuple[float, float]:
    """The shortest interval holding a fraction p of the samples (JCGM 101, 7.7)."""
    s = np.sort(np.asarray(samples, dtype=float))
    m = max(math.ceil(p * len(s)), 1)
    widths = s[m - 1 :] - s[: len(s) - m + 1]
    i = int(np.argmin(widths))
    return float(s[i]), float(s[i + m - 1])


@dataclass(frozen=True)
class MonteCarloResult:
    trials: np.ndarray  # (T, P) trial angles, deg
    u_deg: np.ndarray  # (P,) standard deviation of the trials
    U_deg: np.ndarray  # (P,) half-width of the shortest 95 % interval
    interval_deg: list[tuple[float, float]]


def monte_carlo(
    model_points: list[np.ndarray],
    travel: list[np.ndarray],
    positions: list[np.ndarray] | None,
    sigma: np.ndarray,
    *,
    calibrate: bool,
    outliers: RejectionRule,
    resolution_mm: float = 0.0,
    type_b: TypeB = TypeB(),
    trials: int = 20000,
    seed: int = 0,
    coverage: float = 0.95,
    chunk: int = 20000,
    times_min: list[np.ndarray] | None = None,
    passes: list[np.ndarray] | None = None,
    drift: bool = False,
) -> MonteCarloResult:
    """JCGM 101 Monte Carlo of the whole pipeline (see module).

    model_points: per trajectory (N_j, 3) noise-free raw readings of the fitted
    model, mm; positions (N_j, 3) the encoder readings (None: no calibration).
    ``times_min``, ``passes``, ``drift``: each trial has its reversals (and,
    with ``drift``, its drift rates) estimated and removed as the run's were.
    """
    rng = np.random.default_rng(seed)
    sd = np.sqrt(np.diag(sigma))
    out = []
    done = 0
    while done < trials:
        b = min(chunk, trials - done)
        pts, pos = [], []
        scale = rng.normal(0.0, type_b.scale_rel, size=(b, 3)) if type_b.scale_rel else None
        shear = (
            rng.normal(0.0, type_b.face_squareness_rad, size=(b, 3))
            if type_b.face_squareness_rad
            else None
        )
        for j, mp in enumerate(model_points):
            p = mp[None, :, :] + rng.normal(size=(b, *mp.shape)) * sd
            if scale is not None:
                p = p * (1.0 + scale[:, None, :])
            if shear is not None:
                s = np.zeros((b, 3, 3))
                for n, (i, k) in enumerate(((0, 1), (0, 2), (1, 2))):
                    s[:, i, k] = s[:, k, i] = 0.5 * shear[:, n]
                p = p + np.einsum("bik,bnk->bni", s, p)
            pts.append(p)
            if positions is not None:
                e = positions[j][None, :, :]
                if type_b.encoder_resolution_mm:
                    r = type_b.encoder_resolution_mm
                    e = e + rng.uniform(-r / 2, r / 2, size=(b, *positions[j].shape))
                pos.append(e)
        fits = analyze_batch(
            pts,
            travel,
            pos if positions is not None else None,
            calibrate=calibrate,
            resolution_mm=resolution_mm,
            times_min=times_min,
            passes=passes,
            drift=drift,
            **outliers,
        )
        out.append(np.degrees(fits.angles_rad))
        done += b
    t = np.concatenate(out, axis=0)
    intervals = [shortest_interval(t[:, p], coverage) for p in range(t.shape[1])]
    return MonteCarloResult(
        trials=t,
        u_deg=t.std(axis=0, ddof=1),
        U_deg=np.array([(hi - lo) / 2 for lo, hi in intervals]),
        interval_deg=intervals,
    )
