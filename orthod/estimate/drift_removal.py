"""Two passes in the analysis: drift and reversals fitted with the lines, removed, recorded.

``drift_plan`` decides from the settings and the data whether to fit the
passes' reversals and the sensors' drift rates, ``drift_separable`` whether
the points' times allow the rates; the pipeline
(:func:`orthod.estimate.batch.analyze_batch`) fits them jointly with the
lines (:mod:`orthod.estimate.drift`) and removes them; ``drift_record`` and
``reversal_records`` are their results.json entries.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from orthod.errors import EstimationError
from orthod.estimate.drift import DriftFit, check_separable, fit_drift
from orthod.estimate.lines import LineFit
from orthod.estimate.samples import TrajectorySamples
from orthod.estimate.settings import AnalysisConfig


def drift_plan(trajs: list[TrajectorySamples], cfg: AnalysisConfig) -> tuple[bool, bool]:
    """(fit the passes' reversals and perhaps a drift at all, estimate the drift rates).

    ``drift: auto`` estimates when some line was run out and back; ``estimate``
    always (an error when the data cannot separate it); ``none`` never (two
    passes still have their reversals fitted, a constant per line).
    """
    two = any(t.two_pass for t in trajs)
    if cfg.drift == "none":
        return two, False
    if cfg.drift == "auto" and not two:
        return False, False
    missing = [t.name for t in trajs if t.time_s is None]
    if missing:
        if cfg.drift == "estimate":
            raise EstimationError(
                "analysis.drift: estimate needs the time of every point (samples.csv "
                f"time_s); trajectories {', '.join(repr(n) for n in missing)} have none"
            )
        return two, False
    return True, True


def pass_times(trajs: list[TrajectorySamples]) -> list[np.ndarray]:
    """Each point's time, min since the run's start (zeros where a line has none)."""
    return [
        (np.asarray(t.time_s, float) if t.time_s is not None else np.zeros(len(t.index))) / 60.0
        for t in trajs
    ]


def drift_separable(
    trajs: list[TrajectorySamples],
    cfg: AnalysisConfig,
    raw: list[np.ndarray],
    travels: list[np.ndarray],
) -> bool:
    """Whether the drift rates can be estimated from these points' times.

    The pipeline's first drift fit (every point) is checked
    (:func:`~orthod.estimate.drift.check_separable`): ``drift: estimate``
    raises when it cannot, ``auto`` falls back to the reversals only (e.g.
    a return pass cut short after a point or two).
    """
    first = fit_drift(
        [p[None] for p in raw],
        travels,
        pass_times(trajs),
        [t.passes for t in trajs],
        None,
        estimate_rate=True,
    )
    try:
        check_separable(first, [t.name for t in trajs])
    except EstimationError:
        if cfg.drift == "estimate":
            raise
        return False
    return True


def drift_record(drift: DriftFit, noise_var: np.ndarray) -> dict[str, Any]:
    """results.json ``drift``: each sensor's rate and its standard uncertainty, mm/min."""
    u = drift.rate_u(noise_var[None])[0]
    return {
        name: {
            "rate_mm_per_min": float(drift.rate[0, i]),
            "u_mm_per_min": float(u[i]),
            "reading": reading,
        }
        for i, (name, reading) in enumerate(zip("abc", "uvw", strict=True))
    }


def reversal_records(
    drift: DriftFit,
    trajs: list[TrajectorySamples],
    fits: list[LineFit],
    travels: list[np.ndarray],
    factors: np.ndarray,
    noise_var: np.ndarray,
) -> dict[str, dict[str, Any]]:
    """results.json ``reversal_mm``, ``reversal_u_mm``, ``reversal_vector_mm`` of each
    two-pass line, by name; ``factors`` (3,) the scale calibration's (ones without)."""
    out: dict[str, dict[str, Any]] = {}
    rev_u = drift.reversal_u(noise_var[None])[0]
    for j, (t, f) in enumerate(zip(trajs, fits, strict=True)):
        if not drift.two_pass[j]:
            continue
        # r̂ is at the same ruler reading; the stage's reversal error is at the same
        # target (ISO 230-2): add what the rulers saw the passes land apart
        tr, pas, used = travels[j], t.passes, f.used
        gap = tr[used & (pas == 1)].mean() - tr[used & (pas == 0)].mean()
        # in the calibrated readings' units, as the line itself
        vec = (drift.reversal[0, j] + drift.slope[0, j] * gap) / factors
        vec_u = rev_u[j] / factors
        out[t.name] = {
            "reversal_mm": float(vec @ f.direction),
            "reversal_u_mm": float(np.sqrt(np.sum((vec_u * f.direction) ** 2))),
            "reversal_vector_mm": vec.tolist(),
        }
    return out
