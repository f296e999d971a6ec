"""The uncertainty budget and the scale factors' uncertainty, as results.json records.

``uncertainty_budget`` (one entry per pair) lays the closed-form u of each
included angle out as an ISO/IEC Guide 98-3 budget: one row per independent
component, with its input quantity, the input's standard uncertainty, its
type (A: from this run's data; B: from the analysis file), the sensitivity
coefficient where the input is one number, and the contribution u_i (deg).
The components are independent, so u² = Σ u_i² — the quadrature sum of the
rows is the angle's closed-form u. The list is open: a later component
(drift, say) is one more row whose u_i² is part of u².

``calibration.scale_factor_u`` is each scale factor's standard uncertainty
(the noise of the points along each travel, propagated through the
calibration); the tilt a factor implies, arccos(1/k), is given only as the
interval that k ± U maps to, and only where that interval excludes 0°.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from orthod.estimate import uncertainty as unc
from orthod.estimate.calibration import SENSOR_AXES, ScaleCalibration
from orthod.estimate.results import BudgetComponent, Calibration, PairBudget, UncertaintyBudget

BUDGET_METHOD = (
    "closed form, first order (ISO/IEC Guide 98-3): independent components, u² = Σ u_i², U = k·u"
)


class _Kind(NamedTuple):
    """What a component is, whatever the run: its type, input quantity, unit, distribution."""

    type: str  # A: from this run's data; B: from the analysis file
    input: str
    unit: str
    distribution: str


# Every component a budget can hold, in the order its rows are listed.
_KINDS: dict[str, _Kind] = {
    unc.NOISE: _Kind(
        "A", "sensor readings across the two lines (noise per point, u v w)", "mm", "normal"
    ),
    unc.CALIBRATION: _Kind(
        "A", "scale factors k (u v w) from the encoder-referenced calibration", "1", "normal"
    ),
    unc.ARTIFACT: _Kind("B", "squareness of each pair of gauge-block faces", "deg", "normal"),
    unc.ENCODERS: _Kind("B", "encoder resolution (one count)", "mm", "rectangular"),
    unc.LINEARITY: _Kind("B", "sensor linearity", "mm", "normal"),
    unc.SENSOR_SCALE: _Kind("B", "relative scale of each sensor", "1", "normal"),
    unc.DRIFT: _Kind(
        "A",
        "drift rates of the sensors' readings (a b c), estimated from the passes and removed",
        "mm/min",
        "normal",
    ),
}

UInput = float | dict[str, float] | None


def _row(
    name: str, var_rad2: float, u_input: UInput, notes: str, u_total_deg: float
) -> BudgetComponent:
    """One budget row: component ``name`` contributing variance ``var_rad2`` (rad²)
    to a pair whose budget adds up to ``u_total_deg``."""
    kind = _KINDS[name]
    u_deg = _u_deg(var_rad2)
    sens = None
    if isinstance(u_input, int | float) and u_input > 0:
        sens = u_deg / float(u_input)
    return BudgetComponent(
        name=name,
        type=kind.type,
        input=kind.input,
        u_input=u_input,
        unit=kind.unit,
        distribution=kind.distribution,
        sensitivity_deg_per_unit=sens,
        u_deg=u_deg,
        notes=notes,
        share=(u_deg / u_total_deg) ** 2 if u_total_deg > 0 else 0.0,
    )


def _u_deg(var_rad2: float) -> float:
    """A component's u, deg, from its variance, rad²."""
    return math.degrees(math.sqrt(max(var_rad2, 0.0)))


def _included(
    cf: unc.ClosedForm,
    noise_sd_mm: np.ndarray,
    *,
    calibrated: bool,
    type_b: unc.TypeB,
    linearity_mm: float,
    encoder_resolution_given_mm: float,
    drift_rate_u_mm_per_min: np.ndarray | None,
) -> list[tuple[str, UInput, str]]:
    """The components this run's budget lists: (name, the input's u, notes), the same for every pair.

    Noise, artifact and encoders are always listed (the last two with a note
    when not given); calibration, linearity, sensor scale and drift only when
    they apply.
    """
    out: list[tuple[str, UInput, str]] = [
        (
            unc.NOISE,
            dict(zip(SENSOR_AXES, (float(x) for x in noise_sd_mm), strict=True)),
            "each line's direction from its points' scatter; noise estimated from "
            "the residuals of all lines",
        )
    ]
    if calibrated:
        k_u = dict(zip(SENSOR_AXES, cf.scale_factor_u().tolist(), strict=True))
        notes = (
            "the noise of the readings along each travel and on the other "
            "lines, through the scale factors it moves"
        )
        out.append((unc.CALIBRATION, k_u, notes))
    out.append(
        (
            unc.ARTIFACT,
            math.degrees(type_b.face_squareness_rad),
            "from analysis.artifact.face_squareness_deg (the block's certificate)"
            if type_b.face_squareness_rad
            else "not given (analysis.artifact.face_squareness_deg: 0): not included",
        )
    )
    if type_b.encoder_resolution_mm:
        enc_note = (
            "quantisation of the travel, through the calibration (analysis.encoders.resolution_mm)"
        )
    elif encoder_resolution_given_mm and not calibrated:
        enc_note = "enters only through the scale calibration, which did not run"
    else:
        enc_note = "not given (analysis.encoders.resolution_mm: 0): not included"
    out.append((unc.ENCODERS, type_b.encoder_resolution_mm / math.sqrt(12.0), enc_note))
    if linearity_mm:
        notes = "analysis.sensors.linearity_mm, independent between points"
        out.append((unc.LINEARITY, linearity_mm, notes))
    if type_b.scale_rel:
        notes = (
            "cancels: the scale calibration measures each sensor's scale"
            if calibrated
            else "analysis.sensors.scale_rel"
        )
        out.append((unc.SENSOR_SCALE, type_b.scale_rel, notes))
    if unc.DRIFT in cf.variances:
        drift_u = (
            None
            if drift_rate_u_mm_per_min is None
            else dict(zip(SENSOR_AXES, (float(x) for x in drift_rate_u_mm_per_min), strict=True))
        )
        out.append(
            (unc.DRIFT, drift_u, "what the drift estimate's own uncertainty leaves in the slopes")
        )
    return out


def budget_record(
    cf: unc.ClosedForm,
    pair_names: list[str],
    u_reported_deg: list[float],
    k: float,
    *,
    noise_sd_mm: np.ndarray,
    calibrated: bool,
    type_b: unc.TypeB,
    linearity_mm: float,
    encoder_resolution_given_mm: float,
    drift_rate_u_mm_per_min: np.ndarray | None = None,
) -> UncertaintyBudget:
    """``uncertainty_budget`` of results.json (see module).

    ``noise_sd_mm`` (3,) the sensors' noise per point (u, v, w); the Type-B
    values as the analysis gives them (standard uncertainties).
    """
    included = _included(
        cf,
        noise_sd_mm,
        calibrated=calibrated,
        type_b=type_b,
        linearity_mm=linearity_mm,
        encoder_resolution_given_mm=encoder_resolution_given_mm,
        drift_rate_u_mm_per_min=drift_rate_u_mm_per_min,
    )
    pairs: dict[str, PairBudget] = {}
    for p, pair in enumerate(pair_names):
        var = [
            float(cf.variances[name][..., p]) if name in cf.variances else 0.0
            for name, _, _ in included
        ]
        u_deg = math.sqrt(sum(_u_deg(v) ** 2 for v in var))
        rows = [
            _row(name, v, u_in, notes, u_deg)
            for (name, u_in, notes), v in zip(included, var, strict=True)
        ]
        pairs[pair] = PairBudget(
            components=rows,
            u_deg=u_deg,
            U_deg=k * u_deg,
            u_reported_deg=float(u_reported_deg[p]),
        )
    return UncertaintyBudget(method=BUDGET_METHOD, k=k, pairs=pairs)


def tilt_interval_deg(factor: float, expanded_u: float) -> tuple[float, float] | None:
    """The tilts arccos(1/k) of k in [factor − U, factor + U], deg; None when k + U < 1.

    A tilted beam reads more than the face moves (k = 1/cos tilt ≥ 1), so the
    part of the interval below 1 maps to 0°.
    """
    hi_k = factor + expanded_u
    if hi_k < 1.0:
        return None
    lo_k = max(factor - expanded_u, 1.0)
    return math.degrees(math.acos(1.0 / lo_k)), math.degrees(math.acos(1.0 / hi_k))


def calibration_record(cal: ScaleCalibration, u_k: np.ndarray, k: float) -> Calibration:
    """results.json's ``calibration``: the factors and gain of ``cal``, each
    factor's standard uncertainty ``u_k`` (3,) and what k·u says of the tilts
    (see module)."""
    intervals: dict[str, list[float]] = {}
    bounds: dict[str, float] = {}
    gain: list[str] = []
    for ax, f, u in zip(SENSOR_AXES, cal.factors, u_k, strict=True):
        iv = tilt_interval_deg(float(f), float(k * u))
        if iv is None:
            gain.append(ax)
        elif iv[0] > 0.0:
            intervals[ax] = [iv[0], iv[1]]
        else:
            bounds[ax] = iv[1]
    return Calibration(
        scale_factors=dict(zip(SENSOR_AXES, cal.factors.tolist(), strict=True)),
        tilt_deg=cal.tilt_deg(),
        gain_mm_per_mm=cal.gain.tolist(),
        source="encoders",
        scale_factor_u=dict(zip(SENSOR_AXES, (float(x) for x in u_k), strict=True)),
        scale_factor_U=dict(zip(SENSOR_AXES, (float(k * x) for x in u_k), strict=True)),
        k=k,
        tilt_interval_deg=intervals,
        tilt_upper_bound_deg=bounds,
        below_one=gain,
    )
