"""One rejection rule (orthod.estimate.rejection) for the single and the batched
analysis, with a robust start: one far reading never drags the first fit."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import compensation_helpers
import numpy as np
import pytest

from orthod.estimate import batch, rejection
from orthod.estimate.analysis import analyze
from orthod.estimate.lines import fit_with_rejection
from orthod.estimate.settings import AnalysisConfig
from orthod.store import read_samples, to_trajectories

demo_dir = compensation_helpers.demo_dir
demo_run = compensation_helpers.demo_run


@pytest.mark.parametrize("add", [30.0, 1000.0, math.inf], ids=["+30mm", "+1000mm", "1e300"])
def test_one_gross_reading_in_the_demo_is_rejected_and_the_angles_stay(
    demo_run: Path, add: float
) -> None:
    """The estimator itself, on the demo's samples with one u reading made gross
    (the input layer refuses such a samples.csv row; the estimator must not need it)."""
    cfg = AnalysisConfig(threshold_deg=0.05)
    trajs = to_trajectories(read_samples(demo_run / "samples.csv"))
    clean = analyze(trajs, cfg)
    x = trajs[0]
    s = np.array(x.s, dtype=float)
    s[9, 0] = 1e300 if math.isinf(add) else s[9, 0] + add
    bad = analyze([dataclasses.replace(x, s=s), *trajs[1:]], cfg)
    line = bad.lines["x"]
    assert line.rejected == [int(x.index[9])] and line.used == len(x.index) - 1
    for pair, a in bad.angles.items():
        ref = clean.angles[pair]
        assert a.U_deg is not None and math.isfinite(a.U_deg), pair
        assert ref.U_deg is not None and abs(a.angle_deg - ref.angle_deg) < ref.U_deg, pair
        assert a.verdict == ref.verdict, pair


def _noisy_lines(b: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = 0.3 * np.arange(n)
    p = np.outer(t, [1.0, 0.01, -0.004])[None] + rng.normal(0, 0.01, (b, n, 3))
    return p, t


def test_a_reading_far_along_the_line_would_drag_a_plain_fit_but_not_the_start() -> None:
    """+30 mm on u of a line along u, 7 mm long: the TLS line of all points
    turns by ~1°, so no point stands out from it; the resistant line does not."""
    p, t = _noisy_lines(1, 25, 3)
    p[0, 9, 0] += 30.0
    _, extent = rejection.robust_start(p, t)
    unit = extent[0] / np.linalg.norm(extent[0])
    truth = np.array([1.0, 0.01, -0.004]) / np.linalg.norm([1.0, 0.01, -0.004])
    assert math.degrees(math.acos(min(1.0, float(unit @ truth)))) < 0.1
    fit = fit_with_rejection(p[0], t)
    assert fit.rejected == [9]
    assert math.degrees(math.acos(min(1.0, float(fit.direction @ truth)))) < 0.05


@pytest.mark.parametrize("method", ["robust", "fixed"])
def test_single_and_batched_rejection_are_one_rule(method: str) -> None:
    p, t = _noisy_lines(200, 25, 7)
    rng = np.random.default_rng(8)
    for b in range(0, 200, 3):  # gross errors, some huge, in a third of the trials
        # across the line (an error along it is no error of the line)
        p[b, rng.integers(25), rng.integers(1, 3)] += rng.choice([0.1, 30.0, 1e300])
    used, _, d, _ = batch.reject(p, t, method=method)  # type: ignore[arg-type]
    for b in range(200):
        one = fit_with_rejection(p[b], t, method=method)  # type: ignore[arg-type]
        assert np.array_equal(one.used, used[b]), b
        assert float(np.abs(one.direction @ d[b])) == pytest.approx(1.0, abs=1e-12)
    assert (~used[::3]).sum() >= 67  # every planted error went


def test_clean_data_keeps_every_point_and_the_start_changes_nothing() -> None:
    p, t = _noisy_lines(2000, 25, 11)
    used, _, _, _ = batch.reject(p, t)
    # the plain rule alone (no start possible: a zero budget has no start)
    assert used.mean() > 0.995
    far_rows, _ = rejection._far_from_start(p, t, 5, lambda d2: np.full(len(d2), 0.03))
    assert len(far_rows) == 0  # 2 × 3 s from the resistant line: never noise
