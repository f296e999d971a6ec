"""The ``monte-carlo`` study of ``orthod simulate``: a campaign on a simulated bench, many times.

The bench is ``sim:`` — a :class:`sim_backends.config.SimConfig`, the very
mapping a simulated bench file holds, so every key of it reaches the study
(stage angles and rotation, straightness, backlash, landing scatter, step
size, feed; sensor model, noise, fixed beam tilts, conversion period, drift;
block size, rotation and face squareness; encoders; glitches). The campaign is
``trajectories``, ``acquisition`` (samples per point, settle, passes, …) and
``analysis``, the keys of a campaign file. ``campaign:`` takes all of them
from a campaign file and its simulated bench (``bench:`` only the bench);
keys given in the study override them, mapping by mapping.

Each simulated campaign runs that plan on the bench
(:mod:`orthod.study.campaigns`: the physics of :mod:`sim_backends.bench`
and the sequencing of ``orthod run``, vectorised over campaigns) and is
analysed by the vectorised estimator exactly as ``orthod run`` analyses a
run (rejection, scale calibration, drift and reversals on two passes,
closed-form u). ``vary`` draws what changes from one campaign to the next
beyond the noise: beam tilts and block rotation (a different assembly each
time), the drift's signs. The study reports per pair the bias, SD, RMS and
95 % error of the angle, the mean U and the coverage of ±U, and warns where
the coverage falls below its target.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.base import AXES
from orthod.campaign.check import check_campaign
from orthod.campaign.plan import Plan
from orthod.config import (
    AcquisitionConfig,
    AnalysisConfig,
    BenchConfig,
    CampaignConfig,
    Trajectory,
)
from orthod.errors import UserInputError
from orthod.estimate.angles import pairs
from orthod.estimate.batch import analyze_batch
from orthod.estimate.drift import fit_drift, predicted_drift_bias
from orthod.estimate.uncertainty import TypeB, angle_jacobian, closed_form, noise_covariance
from orthod.study.campaigns import CampaignDraws, SimulatedCampaigns, simulate_campaigns
from sim_backends.config import SimConfig


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Spread(_Strict):
    """A random input: uniform on [−value, value], normal with SD value, or fixed at value."""

    distribution: Literal["uniform", "normal", "fixed"] = "uniform"
    value: float = Field(0.0, ge=0, allow_inf_nan=False)

    def draw(self, rng: np.random.Generator, size: tuple[int, ...]) -> np.ndarray:
        if self.distribution == "uniform":
            return rng.uniform(-self.value, self.value, size=size)
        if self.distribution == "normal":
            return rng.normal(0.0, self.value, size=size)
        return np.full(size, self.value)


class Vary(_Strict):
    """What each simulated campaign draws afresh beyond the noise (default: nothing)."""

    sensor_tilt_deg: Spread | None = Field(
        None,
        description="each of the two tilt angles of each beam from its face normal, drawn "
        "per campaign (instead of sim.sensors.tilt_deg)",
    )
    block_rotation_deg: Spread | None = Field(
        None,
        description="each of θu, θv, θw of the block, drawn per campaign "
        "(instead of sim.gauge_block.rotation_deg)",
    )
    drift_signs: Literal["fixed", "random"] = Field(
        "fixed", description="random: each campaign gives each sensor's drift a random sign"
    )

    def draw(self, rng: np.random.Generator, b: int) -> CampaignDraws:
        return CampaignDraws(
            tilt_deg=None
            if self.sensor_tilt_deg is None
            else self.sensor_tilt_deg.draw(rng, (b, 3, 2)),
            block_rotation_deg=None
            if self.block_rotation_deg is None
            else self.block_rotation_deg.draw(rng, (b, 3)),
            drift_sign=None
            if self.drift_signs == "fixed"
            else rng.choice(np.array([-1.0, 1.0]), size=(b, 3)),
        )


def _default_trajectories() -> list[Trajectory]:
    return [Trajectory(name=n, direction=n, step_mm=0.3, points=25) for n in AXES]


class MonteCarloStudy(_Strict):
    study: Literal["monte-carlo"]
    campaign: str | None = Field(
        None,
        description="a campaign file on a simulated bench (relative to the study): its "
        "trajectories, acquisition and analysis, and its bench's sim: mapping, are this "
        "study's defaults; keys given here override",
    )
    bench: str | None = Field(
        None,
        description="a simulated bench file (relative to the study) whose sim: mapping is "
        "this study's default (a campaign's own bench otherwise)",
    )
    campaigns: int = Field(2000, ge=10, le=1_000_000)
    seed: int = Field(0, ge=0)
    sim: SimConfig = Field(
        default_factory=SimConfig, description="the simulated bench: a bench file's sim: mapping"
    )
    read_period_s: float | None = Field(
        None,
        ge=0,
        le=3600,
        allow_inf_nan=False,
        description="spacing of the reads of a point (a bench file's sensors.sample_period_s); "
        "default the module's own sim.sensors.sample_period_s",
    )
    trajectories: list[Trajectory] = Field(
        default_factory=_default_trajectories,
        min_length=2,
        description="as in a campaign; where no trajectory gives start_mm, each is centred "
        "on the stage's travel (else the first one is, and the rest follow it)",
    )
    acquisition: AcquisitionConfig = Field(default_factory=AcquisitionConfig)
    analysis: AnalysisConfig = Field(default_factory=AnalysisConfig)
    vary: Vary = Field(default_factory=Vary)

    @model_validator(mode="after")
    def _names(self) -> MonteCarloStudy:
        names = [t.name for t in self.trajectories]
        if len(set(names)) != len(names):
            raise ValueError("trajectory names must be unique")
        return self

    def campaign_config(self) -> CampaignConfig:
        """The campaign this study simulates (the first start centred on the travel if unset)."""
        trajs = list(self.trajectories)
        travel = self.sim.stage.travel_mm
        centre = np.array([0.5 * (travel[a][0] + travel[a][1]) for a in AXES])
        # none placed: every line crosses the centre of travel at its middle, where
        # the sensors read mid-range; else only the first is placed, the rest follow it
        todo = range(len(trajs)) if all(t.start_mm is None for t in trajs) else [0]
        for i in todo:
            t = trajs[i]
            if t.start_mm is None:
                off = t.offsets_mm
                start = centre - 0.5 * (off[0] + off[-1]) * np.asarray(t.unit_direction)
                trajs[i] = t.model_copy(update={"start_mm": tuple(float(v) for v in start)})
        return CampaignConfig(
            name="monte-carlo",
            trajectories=trajs,
            acquisition=self.acquisition,
            analysis=self.analysis,
        )

    def bench_config(self) -> BenchConfig:
        return BenchConfig(name="monte-carlo", sim=self.sim)

    def plan(self) -> Plan:
        """The campaign's plan on the bench; a campaign that cannot run is bad input."""
        plan = check_campaign(self.campaign_config(), self.bench_config())
        if plan.problems:
            shown = plan.problems[:5]
            more = len(plan.problems) - len(shown)
            raise UserInputError(
                "the study's campaign cannot run on its bench:\n  "
                + "\n  ".join(p.message for p in shown)
                + (f"\n  … and {more} more problems" if more else "")
            )
        return plan


def _drift_estimated(study: MonteCarloStudy, cfg: AnalysisConfig) -> bool:
    two = study.acquisition.passes == 2
    if cfg.drift == "estimate" and not two:
        raise UserInputError(
            "analysis.drift: estimate cannot separate a drift from the lines' geometry on "
            "one pass; set acquisition.passes: 2 (or analysis.drift: auto or none)"
        )
    return cfg.drift == "estimate" or (cfg.drift == "auto" and two)


def campaign_errors(
    study: MonteCarloStudy, analysis: AnalysisConfig, n: int, seed: int, chunk: int = 2000
) -> dict[str, np.ndarray]:
    """Angle errors (deg), standard uncertainties (deg) and more of n simulated campaigns.

    Keys: ``error_deg`` (n, P) estimate − truth, ``u_deg`` (n, P), ``true_deg``
    (P,), ``k``, ``u_drift_deg`` (n, P; zeros unless drift is estimated),
    ``drift_true`` / ``drift_est`` / ``drift_u`` (n, 3) mm/min (NaN unless
    estimated), ``predicted_bias_deg`` (n, P) the first-order bias a drift
    the analysis does not remove puts into the angles (zeros when removed or
    none), ``line_time_s`` (n, J) first to last point of each trajectory.
    """
    cfg = analysis.effective()
    plan = study.plan()
    campaign = study.campaign_config().model_copy(update={"analysis": cfg})
    rng = np.random.default_rng(seed)
    stage_dirs = np.array([t.direction for t in plan.trajectories], dtype=float)
    enc_on = study.sim.encoders.enabled
    if cfg.scale_calibration == "encoder" and not enc_on:
        raise UserInputError(
            "analysis.scale_calibration: encoder needs encoders (sim.encoders.enabled)"
        )
    spans = int(np.linalg.matrix_rank(stage_dirs, tol=1e-3))
    if cfg.scale_calibration == "encoder" and spans < 3:
        raise UserInputError(
            "analysis.scale_calibration: encoder needs trajectories along three independent "
            f"stage directions (these span {spans})"
        )
    # as analyze's auto: the calibration runs where it can
    calibrate = cfg.scale_calibration != "none" and enc_on and spans == 3
    estimate = _drift_estimated(study, cfg)
    type_b = TypeB(
        scale_rel=cfg.sensors.scale_rel,
        face_squareness_rad=math.radians(cfg.artifact.face_squareness_deg),
        encoder_resolution_mm=cfg.encoders.resolution_mm if calibrate else 0.0,
    )
    keys = ("est", "u", "u_drift", "d_true", "d_est", "d_u", "bias", "line_t")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    true = None
    done = 0
    while done < n:
        b = min(chunk, n - done)
        sim = simulate_campaigns(
            study.sim,
            campaign,
            plan,
            rng,
            b,
            study.vary.draw(rng, b),
            read_period_s=study.read_period_s,
        )
        true = sim.true_angles_rad
        out = _analyse(sim, cfg, stage_dirs, calibrate, estimate, type_b)
        for k in keys:
            parts[k].append(out[k])
        done += b
    assert true is not None
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return {
        "error_deg": np.degrees(cat["est"] - true),
        "u_deg": np.degrees(cat["u"]),
        "u_drift_deg": np.degrees(cat["u_drift"]),
        "true_deg": np.degrees(true),
        "k": np.array(cfg.uncertainty.k),
        "drift_true": cat["d_true"],
        "drift_est": cat["d_est"],
        "drift_u": cat["d_u"],
        "predicted_bias_deg": np.degrees(cat["bias"]),
        "line_time_s": cat["line_t"],
    }


def _analyse(
    sim: SimulatedCampaigns,
    cfg: AnalysisConfig,
    stage_dirs: np.ndarray,
    calibrate: bool,
    estimate: bool,
    type_b: TypeB,
) -> dict[str, np.ndarray]:
    """The vectorised estimator on one chunk of simulated campaigns (see campaign_errors)."""
    travel = sim.travel()
    times = [t / 60.0 for t in sim.time_s]
    fits = analyze_batch(
        sim.readings,
        travel,
        sim.encoders if calibrate else None,
        calibrate=calibrate,
        **cfg.outliers.rule(),
        resolution_mm=sim.resolution_mm,
        times_min=times,
        passes=sim.passes,
        drift=estimate,
    )
    b = fits.angles_rad.shape[0]
    raw_dirs = fits.slopes_raw / np.linalg.norm(fits.slopes_raw, axis=-1, keepdims=True)
    sigma = noise_covariance(fits.scatter_raw, fits.noise_points, raw_dirs, sim.resolution_mm)
    if cfg.sensors.linearity_mm:
        sigma = sigma + cfg.sensors.linearity_mm**2 * np.eye(3)
    u0 = closed_form(fits.slopes_raw, fits.sxx, stage_dirs, sigma, calibrate, type_b).u
    d_est = np.full((b, 3), np.nan)
    d_u = np.full((b, 3), np.nan)
    u, u_drift = u0, np.zeros_like(u0)
    drift = fits.drift
    if drift is not None and drift.estimated:
        u = closed_form(
            fits.slopes_raw,
            fits.sxx,
            stage_dirs,
            sigma,
            calibrate,
            type_b,
            drift=(drift.beta, drift.info),
        ).u
        u_drift = np.sqrt(np.maximum(u**2 - u0**2, 0.0))
        d_est = drift.rate
        d_u = drift.rate_u(np.maximum(drift.noise_var, sim.resolution_mm**2 / 12.0))
    bias = np.zeros_like(u0)
    if not estimate and np.any(sim.drift_mm_per_min != 0):
        # what the drift left in, to first order: each line's slope moved by rate·β_j
        timing = fit_drift(sim.readings, travel, times, sim.passes, estimate_rate=False)
        jac = angle_jacobian(fits.slopes_raw, fits.sxx, stage_dirs, calibrate)
        nj = fits.slopes_raw.shape[1]
        jg = jac[..., : 3 * nj, :].reshape(b, nj, 3, -1)
        bias = predicted_drift_bias(jg, timing.beta, sim.drift_mm_per_min)
    line_t = np.stack([t[:, -1] - t[:, 0] for t in sim.time_s], axis=1)
    return {
        "est": fits.angles_rad,
        "u": u,
        "u_drift": u_drift,
        "d_true": sim.drift_mm_per_min,
        "d_est": d_est,
        "d_u": d_u,
        "bias": bias,
        "line_t": line_t,
    }


def nominal_coverage(k: float) -> float:
    """The coverage of ±k·u for a normal error: erf(k/√2) (0.9545 for k = 2)."""
    return math.erf(k / math.sqrt(2.0))


def summarize(errors: dict[str, np.ndarray], names: list[str]) -> dict[str, Any]:
    err, u, k = errors["error_deg"], errors["u_deg"], float(errors["k"])
    n = err.shape[0]
    out = {}
    for p, (_, _, pair) in enumerate(pairs(names)):
        e = err[:, p]
        rec = {
            "true_deg": float(errors["true_deg"][p]),
            "bias_deg": float(e.mean()),
            "bias_se_deg": float(e.std(ddof=1) / math.sqrt(n)),
            "sd_deg": float(e.std(ddof=1)),
            "rms_deg": float(np.sqrt(np.mean(e**2))),
            "error95_deg": float(np.quantile(np.abs(e), 0.95)),
            "mean_u_deg": float(u[:, p].mean()),
            "mean_U_deg": float(k * u[:, p].mean()),
            "coverage": float(np.mean(np.abs(e) <= k * u[:, p])),
        }
        if "u_drift_deg" in errors and np.any(errors["u_drift_deg"][:, p] > 0):
            rec["mean_u_drift_deg"] = float(errors["u_drift_deg"][:, p].mean())
        if "predicted_bias_deg" in errors and np.any(errors["predicted_bias_deg"][:, p] != 0):
            rec["predicted_drift_bias_deg"] = float(errors["predicted_bias_deg"][:, p].mean())
        out[pair] = rec
    return out


def coverage_warnings(angles: dict[str, dict[str, Any]], k: float, n: int) -> list[str]:
    """Pairs whose ±U covers the truth less often than it claims (beyond the study's
    own sampling error): U understates the error there."""
    target = nominal_coverage(k)
    se = math.sqrt(target * (1 - target) / n)
    out = []
    for pair, a in angles.items():
        cov = a["coverage"]
        if not math.isfinite(cov) or (cov < target - 0.015 and cov < target - 2 * se):
            out.append(
                f"pair {pair}: ±U (k = {k:g}) covers the true angle in {cov:.1%} of the "
                f"campaigns, below its {target:.1%} target: U understates the error here "
                "(too little travel for the sensors' noise or resolution, or an error the "
                "analysis does not remove, such as drift on a single pass)"
            )
    return out


def _drift_summary(errors: dict[str, np.ndarray], k: float) -> dict[str, Any]:
    out = {}
    for i, name in enumerate("abc"):
        est, u, tru = (errors[key][:, i] for key in ("drift_est", "drift_u", "drift_true"))
        out[name] = {
            "true_mm_per_min": float(np.mean(tru)),
            "mean_error_mm_per_min": float(np.mean(est - tru)),
            "sd_mm_per_min": float(np.std(est - tru, ddof=1)),
            "mean_u_mm_per_min": float(np.mean(u)),
            "coverage": float(np.mean(np.abs(est - tru) <= k * u)),
        }
    return out


def run_monte_carlo(study: MonteCarloStudy) -> dict[str, Any]:
    names = [t.name for t in study.trajectories]
    errors = campaign_errors(study, study.analysis, study.campaigns, study.seed)
    k = float(study.analysis.uncertainty.k)
    angles = summarize(errors, names)
    plan = study.plan()
    warnings = [w.message for w in plan.warnings] + coverage_warnings(angles, k, study.campaigns)
    sens = study.sim.sensors
    doc = {
        "study": "monte-carlo",
        "campaigns": study.campaigns,
        "k": study.analysis.uncertainty.k,
        "passes": study.acquisition.passes,
        "samples_per_point": study.acquisition.samples_per_point,
        "sample_period_s": sens.sample_period_s,
        "drift_mm_per_min": dict(zip("abc", sens.drift_rates_mm_per_min, strict=True)),
        "time_per_line_s": dict(
            zip(names, errors["line_time_s"].mean(axis=0).tolist(), strict=True)
        ),
        "angles": angles,
        "warnings": warnings,
    }
    if np.all(np.isfinite(errors["drift_est"])):
        doc["drift"] = _drift_summary(errors, k)
    return doc
