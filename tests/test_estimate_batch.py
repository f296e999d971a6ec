"""The vectorised estimator (Monte Carlo, studies) and the single-run analysis
are one estimator: on one trial, analyze_batch gives analyze's angles."""

from __future__ import annotations

import numpy as np
import pytest

from orthod.config import AnalysisConfig
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.batch import analyze_batch
from sim_backends.bench import axes_from_angles, rotation_matrix

CASES = 40


def _case(rng: np.random.Generator) -> list[TrajectorySamples]:
    """Three axis trajectories of a random stage seen by tilted, scaled sensors,
    with noise, encoder scatter and a few gross errors."""
    angles = 90.0 + rng.uniform(-2.0, 2.0, 3)
    axes = rotation_matrix(tuple(rng.uniform(-20, 20, 3))) @ axes_from_angles(*angles)
    gain = 1.0 + rng.uniform(0.0, 0.02, 3)  # sensors' cosine errors, as tilts give
    offset = rng.uniform(-2.0, 2.0, 3)
    n = int(rng.integers(12, 30))
    out = []
    for j, name in enumerate("xyz"):
        idx = np.arange(n)
        cmd = np.zeros((n, 3))
        cmd[:, j] = 0.3 * idx
        enc = cmd + rng.normal(0, 0.0005, (n, 3))
        s = (offset + enc @ axes.T) * gain + rng.normal(0, 0.003, (n, 3))
        for k in rng.choice(n, size=int(rng.integers(0, 3)), replace=False):
            s[k] += rng.choice([-1, 1]) * rng.uniform(0.03, 0.2) * rng.normal(size=3)
        out.append(TrajectorySamples(name=name, index=idx, cmd=cmd, enc=enc, s=s))
    return out


@pytest.mark.parametrize(
    ("method", "calibrate"), [("robust", True), ("robust", False), ("fixed", False)]
)
def test_batch_of_one_trial_equals_the_single_analysis(method: str, calibrate: bool) -> None:
    rng = np.random.default_rng(20261216)
    cfg = AnalysisConfig.model_validate(
        {
            "outliers": {"method": method},
            "scale_calibration": "encoder" if calibrate else "none",
        }
    )
    resolution = 0.0003
    worst = 0.0
    for _ in range(CASES):
        trajs = _case(rng)
        scalar = analyze(trajs, cfg, resolution_mm=resolution).to_json()
        out = cfg.outliers
        batch = analyze_batch(
            [t.s[None] for t in trajs],
            [t.travel()[None] for t in trajs],
            [t.enc[None] for t in trajs],
            calibrate=calibrate,
            method=method,
            k=out.k,
            max_fraction=out.max_fraction,
            threshold_mm=out.threshold_mm,
            resolution_mm=resolution,
        )
        got = np.degrees(batch.angles_rad[0])
        want = np.array([a["angle_deg"] for a in scalar["angles"].values()])
        worst = max(worst, float(np.max(np.abs(got - want))))
        for j, name in enumerate("xyz"):
            rejected = sorted(int(i) for i in np.flatnonzero(~batch.used[j][0]))
            assert rejected == scalar["lines"][name]["rejected"], (name, method)
    assert worst < 1e-9
