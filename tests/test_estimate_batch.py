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


def test_the_line_fit_known_answer_on_both_arithmetics() -> None:
    """Points on a known line (noise symmetric about it): tls gives its centroid and
    direction, oriented along the travel, with the exact (SVD) and the batched
    (power iteration) arithmetic; the first point's gross error is masked out."""
    from orthod.estimate.lines import distances, tls

    d = np.array([1.0, 0.02, -0.01]) / np.linalg.norm([1.0, 0.02, -0.01])
    across = np.cross(d, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    t = np.arange(11) * 0.5
    c0 = np.array([1.0, 2.0, 3.0])
    wiggle = 0.001 * np.array([1, -1, 1, -1, 1, 0, -1, 1, -1, 1, -1], dtype=float)
    p = c0 + np.outer(t - t.mean(), d) + np.outer(wiggle, across)
    p[0] += [0.0, 0.5, 0.0]  # a gross error, not kept
    w = np.ones(11, dtype=bool)
    w[0] = False
    want_c = p[1:].mean(axis=0)
    for exact in (True, False):
        c, u, _ = tls(p[None], w[None], t, exact=exact)
        assert np.allclose(c[0], want_c, atol=1e-12)
        assert float(u[0] @ d) > 0  # oriented along the travel
        assert np.allclose(u[0], d, atol=2e-4)  # the wiggle's pull, below 0.2 mrad
        dist = distances(p[None], c, u, exact=exact)[0]
        assert dist[0] > 0.4 and np.all(dist[1:] < 0.002)
    exact_u = tls(p[None], w[None], t, exact=True)[1][0]
    batch_u = tls(p[None], w[None], t, exact=False)[1][0]
    assert np.allclose(exact_u, batch_u, atol=1e-14)


def test_the_gain_regression_known_answer_on_both_arithmetics() -> None:
    """Noise-free readings G·enc + a per-trajectory offset: gain returns G itself,
    exact (one run) and batched, whatever the points masked out."""
    from orthod.estimate.calibration import gain, gain_matrix

    g_true = np.array([[1.004, 0.002, -0.001], [0.0015, 0.998, 0.003], [-0.002, 0.001, 1.01]])
    rng = np.random.default_rng(7)
    readings, positions, used = [], [], []
    for j in range(3):
        enc = np.zeros((9, 3))
        enc[:, j] = 0.3 * np.arange(9)
        enc += rng.normal(0, 0.01, enc.shape)
        readings.append(enc @ g_true.T + rng.uniform(-2, 2, 3))
        positions.append(enc)
        keep = np.ones(9, dtype=bool)
        keep[j] = False
        used.append(keep)
    assert np.allclose(gain_matrix(readings, positions, used), g_true, atol=1e-12)
    batched = gain(
        [r[None] for r in readings],
        [e[None] for e in positions],
        [m[None] for m in used],
        exact=False,
    )
    assert np.allclose(batched[0], g_true, atol=1e-12)
