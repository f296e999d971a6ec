"""One analysis of one campaign's samples: lines, angles, verdicts, compensation.

``analyze`` is pure: arrays in (one :class:`TrajectorySamples` per
trajectory, in campaign order), the results document of docs/reference.md §5 out.
It runs the steps in order and assembles the document; the steps live in
the pipeline :func:`orthod.estimate.batch.analyze_batch` (lines, rejection,
drift, calibration: the same functions the Monte Carlo runs on many trials,
here on a batch of one), ``line_fits`` (its lines as records),
``drift_removal`` (two passes), ``uncertainty`` and ``budget``.
``TrajectorySamples`` (``samples``) stays importable from here.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from orthod.errors import EstimationError
from orthod.estimate.angles import (
    angle_record,
    included_angle_deg,
    overall_verdict,
    pairs,
    verdict,
)
from orthod.estimate.batch import CalibrationMode, analyze_batch
from orthod.estimate.budget import budget_record, calibration_record
from orthod.estimate.calibration import ScaleCalibration
from orthod.estimate.correction_matrix import compensation_from_axes, stage_axes
from orthod.estimate.drift import DriftFit
from orthod.estimate.drift_removal import (
    drift_plan,
    drift_record,
    drift_separable,
    pass_times,
    reversal_records,
)
from orthod.estimate.line_fits import fit_stats, line_fits, slope_per_travel
from orthod.estimate.lines import LineFit
from orthod.estimate.results import RESULTS_SCHEMA, Results
from orthod.estimate.samples import TrajectorySamples
from orthod.estimate.settings import AnalysisConfig
from orthod.estimate.straightness import (
    straightness,
    straightness_noise_record,
    straightness_record,
)
from orthod.estimate.uncertainty import (
    DRIFT,
    TypeB,
    closed_form,
    monte_carlo,
    noise_covariance,
)

__all__ = [
    "RESULTS_SCHEMA",
    "Results",
    "TrajectorySamples",
    "analyze",
    "short_lines",
]


def _calibration_mode(
    trajs: list[TrajectorySamples], cfg: AnalysisConfig
) -> tuple[CalibrationMode, str]:
    """How the pipeline runs the scale calibration the settings ask for
    ("on": must, "try": where it can, "off"), and a note on why not."""
    mode = cfg.scale_calibration
    if mode == "none":
        return "off", "off (analysis.scale_calibration: none)"
    if any(t.enc is None for t in trajs):
        if mode == "encoder":
            raise EstimationError(
                "analysis.scale_calibration: encoder needs encoder readings (enc_x_mm, "
                "enc_y_mm, enc_z_mm) in every row; these samples have none "
                "(use scale_calibration: auto or none)"
            )
        return "off", "skipped: no encoder readings"
    # What the trajectories were commanded to span decides, not the encoders'
    # micrometre jitter across them, which would make any set look 3-D.
    dirs = np.array([t.stage_direction() for t in trajs])
    if np.linalg.matrix_rank(dirs, tol=1e-3) < 3:
        msg = (
            "scale calibration needs trajectories along three independent stage directions "
            f"(these {len(trajs)} span {np.linalg.matrix_rank(dirs, tol=1e-3)})"
        )
        if mode == "encoder":
            raise EstimationError(msg + "; or set analysis.scale_calibration: none")
        return "off", f"skipped: {msg}"
    return ("on" if mode == "encoder" else "try"), "encoder-referenced"


def _straightness_u(
    t: TrajectorySamples,
    fit: LineFit,
    points: np.ndarray,
    residual_var: np.ndarray,
    cal: ScaleCalibration | None,
    resolution_mm: float,
) -> dict[str, Any]:
    """The line's straightness against the noise floor (``straightness_u``).

    The noise of a point is the repeatability of its reads (sd²/n, pooled
    over the points used) where the samples give it: independent of the
    line's form, so a floor that the form cannot hide in. Without it (one
    read per point) the residual-based noise is used, which holds the form
    too and so cannot tell it from noise.
    """
    used = fit.used
    st = straightness(points, fit.point, fit.direction, used)
    along = fit.line.along(points[used])
    var = np.asarray(residual_var, dtype=float)
    source = "residuals (one read per point: the form cannot be told from noise)"
    if t.s_sd is not None and t.n is not None and np.all(t.n[used] > 1):
        sd = np.asarray(t.s_sd, dtype=float)[used]
        if np.all(np.isfinite(sd)):
            var = np.mean(sd**2 / np.asarray(t.n, dtype=float)[used, None], axis=0)
            if cal is not None:
                var = var / cal.factors**2
            var = np.maximum(var, resolution_mm**2 / 12.0)
            source = "repeatability: the scatter of the reads at each point / √n"
    return straightness_noise_record(st, along, var, source)


#: a line shorter than this many times its readings' scatter (or resolution) gives
#: an angle whose U is not trustworthy: the Monte Carlo coverage of ±U falls to
#: 87 % at 4.8× (48 µm of travel at 10 µm noise) and is undefined below
MIN_SPAN_OVER_NOISE = 20.0


def short_lines(lines: dict[str, dict[str, Any]], resolution_mm: float) -> dict[str, str]:
    """Lines too short for a trustworthy U, with why: name → warning (mm)."""
    out = {}
    for name, ln in lines.items():
        floor = max(float(ln["rms_residual_mm"]), resolution_mm)
        span = float(ln["span_mm"])
        if floor > 0 and span < MIN_SPAN_OVER_NOISE * floor:
            out[name] = (
                f"line {name!r} spans {span:.4g} mm, less than {MIN_SPAN_OVER_NOISE:g}× its "
                f"readings' scatter or resolution ({floor:.3g} mm): its angles' U is not "
                "trustworthy, so their verdicts are undecided"
            )
    return out


def type_b_of(cfg: AnalysisConfig, *, calibrated: bool) -> TypeB:
    """The Type-B inputs the analysis file gives (standard uncertainties); the
    encoders' resolution enters only through the scale calibration."""
    return TypeB(
        scale_rel=cfg.sensors.scale_rel,
        face_squareness_rad=float(np.radians(cfg.artifact.face_squareness_deg)),
        encoder_resolution_mm=cfg.encoders.resolution_mm if calibrated else 0.0,
    )


def analyze(
    trajs: list[TrajectorySamples], cfg: AnalysisConfig | None = None, *, resolution_mm: float = 0.0
) -> Results:
    """Analyse a campaign's samples; returns the results.json document.

    Readings in mm (Q-UVW), stage positions in mm (O-XYZ); angles in deg;
    ``time_s`` in s. Steps: on two passes (or ``drift: estimate``) the
    sensors' drift and each line's reversal fitted jointly with the lines and
    removed (:mod:`orthod.estimate.drift`); TLS + gross-error rejection on the
    raw readings; the
    encoder-referenced scale calibration on the points kept (when enabled);
    refit of the corrected readings; angles, uncertainty, verdicts,
    straightness, compensation.
    """
    cfg = (cfg or AnalysisConfig()).effective()
    if len(trajs) < 2:
        raise EstimationError(f"{len(trajs)} trajectory in the data; angles need at least 2")
    raw = [np.asarray(t.s, dtype=float) for t in trajs]
    travels = [t.travel() for t in trajs]
    names = [t.name for t in trajs]
    fit_passes, estimate_drift = drift_plan(trajs, cfg)
    if fit_passes and estimate_drift:
        estimate_drift = drift_separable(trajs, cfg, raw, travels)
    cal_mode, cal_note = _calibration_mode(trajs, cfg)
    # the pipeline on a batch of one, with the single run's arithmetic (batch.py)
    batch = analyze_batch(
        [p[None] for p in raw],
        travels,
        [np.asarray(t.enc, dtype=float)[None] for t in trajs] if cal_mode != "off" else None,
        calibrate=cal_mode,
        **cfg.outliers.rule(),
        resolution_mm=resolution_mm,
        times_min=pass_times(trajs) if fit_passes else None,
        passes=[t.passes for t in trajs] if fit_passes else None,
        drift=estimate_drift,
        exact=True,
        names=names,
    )
    drift: DriftFit | None = batch.drift
    # from here on "raw" are the readings with drift and reversals removed
    raw = [p[0] for p in batch.points_raw]
    stats = fit_stats(batch, travels)
    cal: ScaleCalibration | None = None
    if batch.gain is not None:
        cal = ScaleCalibration(factors=batch.factors[0], gain=batch.gain[0])
        points = [cal.correct(p) for p in raw]
        fits = line_fits(batch, raw=False)
    else:
        if batch.calibration_skipped is not None:
            cal_note = f"skipped: {batch.calibration_skipped}"
        points, fits = raw, line_fits(batch, raw=True)

    lines: dict[str, dict[str, Any]] = {}
    for t, f, p in zip(trajs, fits, points, strict=True):
        d = f.line.distances(p)
        st = straightness(p, f.point, f.direction, f.used)
        straight, residuals = straightness_record(st, t.index)
        if t.two_pass:
            residuals["pass"] = [int(v) for v in t.passes]
        lines[t.name] = {
            "point_mm": f.point.tolist(),
            "direction": f.direction.tolist(),
            "direction_angles_deg": np.degrees(np.arccos(np.clip(f.direction, -1, 1))).tolist(),
            "points": len(p),
            "used": int(f.used.sum()),
            "rejected": [int(t.index[i]) for i in f.rejected],
            "rms_residual_mm": float(np.sqrt(np.mean(d[f.used] ** 2))),
            "straightness_mm": straight,
            "residuals": residuals,
            "stage_direction": t.stage_direction().tolist(),
            "travel_mm": float(np.ptp(t.travel())),
            "span_mm": float(np.ptp((p[f.used] - f.point) @ f.direction)),
            "rejection_threshold_mm": f.threshold_mm,
        }
        if t.two_pass:
            lines[t.name]["passes"] = 2
            lines[t.name]["rejected_pass"] = [int(t.passes[i]) for i in f.rejected]

    noise_var = np.zeros(3)
    if drift is not None:
        noise_var = np.maximum(drift.noise_var[0], resolution_mm**2 / 12.0)
        factors = cal.factors if cal is not None else np.ones(3)
        for name, rec in reversal_records(drift, trajs, fits, travels, factors, noise_var).items():
            lines[name].update(rec)

    for i, j, _ in pairs(names):
        if float(np.linalg.norm(np.cross(fits[i].direction, fits[j].direction))) < 1e-9:
            raise EstimationError(
                f"trajectories {names[i]!r} and {names[j]!r} are parallel: no included angle"
            )
    type_b = type_b_of(cfg, calibrated=cal is not None)
    # the drift fit's extra parameters (reversal per line, rates shared) use up points
    extra = drift.extra_parameters() if drift is not None else np.zeros(len(stats))
    sigma = noise_covariance(
        np.array([s.scatter for s in stats]),
        np.array([s.n_used for s in stats], dtype=float) - extra,
        np.array([s.direction for s in stats]),
        resolution_mm,
    )
    sigma_noise = sigma
    if cfg.sensors.linearity_mm:
        # Type B: a sensor's linearity error, taken as an extra independent
        # deviation of every reading across the line (it is not seen in the
        # residual scatter when it is smooth, so it is not there already).
        sigma = sigma + cfg.sensors.linearity_mm**2 * np.eye(3)
    for t, f, p in zip(trajs, fits, points, strict=True):
        lines[t.name]["straightness_u"] = _straightness_u(
            t, f, p, np.diag(sigma_noise), cal, resolution_mm
        )
        lines[t.name]["straightness_um"] = {
            "lsq": lines[t.name]["straightness_mm"]["lsq"] * 1000.0,
            "min_zone": lines[t.name]["straightness_mm"]["min_zone"] * 1000.0,
        }
    stage_dirs = np.array([t.stage_direction() for t in trajs])
    slopes = np.array([s.slope for s in stats])
    sxx = np.array([s.sxx for s in stats])
    drift_in = (drift.beta[0], drift.info[0]) if drift is not None and drift.estimated else None
    cf = closed_form(
        slopes,
        sxx,
        stage_dirs,
        sigma_noise,
        cal is not None,
        type_b,
        cfg.sensors.linearity_mm,
        drift=drift_in,
    )
    u_cf = np.degrees(cf.u)
    # what the drift estimate's own uncertainty leaves in the slopes (a budget term)
    u_drift = np.degrees(np.sqrt(cf.variances[DRIFT])) if DRIFT in cf.variances else None
    unc_method: dict[str, Any] = {"method": cfg.uncertainty.method, "k": cfg.uncertainty.k}
    mc = None
    if cfg.uncertainty.method == "monte-carlo":
        mc_times = None
        if drift is not None and drift.estimated:
            mc_times = [np.asarray(t.time_s, float) / 60.0 for t in trajs]
        mc = monte_carlo(
            [s.model for s in stats],
            travels,
            [np.asarray(t.enc, float) for t in trajs] if cal is not None else None,
            sigma,
            calibrate=cal is not None,
            outliers=cfg.outliers.rule(),
            resolution_mm=resolution_mm,
            type_b=type_b,
            trials=cfg.uncertainty.trials,
            seed=cfg.uncertainty.seed,
            times_min=mc_times,
            passes=None if drift is None else [t.passes for t in trajs],
            drift=mc_times is not None,
        )
        unc_method.update({"trials": cfg.uncertainty.trials, "seed": cfg.uncertainty.seed})
    unc_method["noise_sd_mm"] = dict(zip("uvw", np.sqrt(np.diag(sigma)).tolist(), strict=True))

    angles: dict[str, dict[str, Any]] = {}
    for p_i, (i, j, pair) in enumerate(pairs(names)):
        angle = included_angle_deg(fits[i].direction, fits[j].direction)
        k = cfg.uncertainty.k
        if mc is None:
            rec = angle_record(angle, float(u_cf[p_i]), k, cfg.threshold_deg)
        else:
            rec = angle_record(angle, float(mc.u_deg[p_i]), k, cfg.threshold_deg)
            # JCGM 101: U is the half-width of the shortest 95 % interval
            rec["U_deg"] = float(mc.U_deg[p_i])
            rec["U_um_per_m"] = float(np.radians(mc.U_deg[p_i])) * 1e6
            rec["verdict"] = verdict(rec["deviation_deg"], rec["U_deg"], cfg.threshold_deg)
            rec["coverage_interval_deg"] = list(mc.interval_deg[p_i])
        rec["u_closed_form_deg"] = float(u_cf[p_i])
        if u_drift is not None:
            rec["u_drift_deg"] = float(u_drift[p_i])
        angles[pair] = rec
    short = short_lines(lines, resolution_mm)
    for i, j, pair in pairs(names):
        if names[i] in short or names[j] in short:
            angles[pair]["verdict"] = "undecided"
    verdicts = [a["verdict"] for a in angles.values()]
    budget = budget_record(
        cf,
        list(angles),
        [a["u_deg"] for a in angles.values()],
        cfg.uncertainty.k,
        noise_sd_mm=np.sqrt(np.diag(sigma_noise)),
        calibrated=cal is not None,
        type_b=type_b,
        linearity_mm=cfg.sensors.linearity_mm,
        encoder_resolution_given_mm=cfg.encoders.resolution_mm,
        drift_rate_u_mm_per_min=(
            drift.rate_u(noise_var[None])[0] if drift is not None and drift.estimated else None
        ),
    )

    compensation: dict[str, Any] | None
    try:
        slopes_c = np.array(
            [slope_per_travel(f, p, tr) for f, p, tr in zip(fits, points, travels, strict=True)]
        )
        comp = compensation_from_axes(stage_axes(stage_dirs, slopes_c))
        compensation = {
            "axes": comp.axes.tolist(),
            "matrix": comp.matrix.tolist(),
            "frame_in_measurement": comp.frame.tolist(),
        }
    except EstimationError as exc:
        compensation = {"axes": None, "matrix": None, "reason": str(exc)}

    overall = overall_verdict(verdicts)
    doc: dict[str, Any] = {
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
            "scale_calibration": "encoder" if cal is not None else "none",
            "scale_calibration_note": cal_note,
            "uncertainty": unc_method,
            "type_b": {
                "sensor_scale_rel": cfg.sensors.scale_rel,
                "face_squareness_deg": cfg.artifact.face_squareness_deg,
                "encoder_resolution_mm": cfg.encoders.resolution_mm,
                "sensor_linearity_mm": cfg.sensors.linearity_mm,
            },
            "resolution_mm": resolution_mm,
            "drift": {
                "mode": cfg.drift,
                "passes": 2 if any(t.two_pass for t in trajs) else 1,
                "estimated": bool(drift is not None and drift.estimated),
                "reversals_removed": drift is not None,
            },
        },
    }
    doc["uncertainty_budget"] = budget
    if short:
        doc["warnings"] = list(short.values())
    if drift is not None and drift.estimated:
        doc["drift"] = drift_record(drift, noise_var)
    if cal is not None:
        doc["calibration"] = calibration_record(cal, cf.scale_factor_u(), cfg.uncertainty.k)
    return Results.model_validate(doc)
