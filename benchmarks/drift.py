"""Drifting sensors, one pass against two: the bias a drift leaves and what two passes remove.

The six groups of benchmarks/accuracy.py (three virtual trajectories with
mutual angles 90° … 82.728°, 25 points × 0.3 mm, sensors of 10 µm, beams
tilted within ±10° and the block within ±1° afresh in every campaign), on a
bench with a 10 Hz analog-input module (sample_period_s 0.1, 8 reads a
point, settle 0.2 s: ≈ 1 s a point) whose three sensors drift by 1 µm/min,
each with a sign drawn once per group. The guides are straight, so that the
truth is the axes' angle at any travel. Every seed is one simulated campaign
(the physics and sequencing of orthod run, vectorised:
orthod.study.campaigns); the same bench, seeds and analysis run with
``passes: 1`` and ``passes: 2``. Prints per group and pair bias ± standard
error and RMS error of each, the single pass's predicted bias ((drift rate ×
time per line)/travel, first order through the estimator), the two-pass u,
and the ratios single/two of RMS and |bias|; checks two passes'
|bias| < 0.005° and RMS ≤ 1.1 u and both coverages.

    python benchmarks/drift.py [--seeds 2000]
"""

from __future__ import annotations

import time

import numpy as np
from table4 import GROUPS, seeds_option, table4_study  # benchmarks/ is on the path of its scripts

from orthod.study.sensitivity import MonteCarloStudy, campaign_errors, summarize

RATE_MM_MIN = 0.001


def group_study(angle: float, seeds: int, passes: int, signs: np.ndarray) -> MonteCarloStudy:
    # a 10 Hz module, 8 reads a point and each sensor drifting at RATE_MM_MIN with its sign
    return table4_study(
        angle,
        seeds,
        sensors={
            "sample_period_s": 0.1,
            "drift_mm_per_min": dict(zip("abc", (RATE_MM_MIN * signs).tolist(), strict=True)),
        },
        acquisition={"settle_s": 0.2, "samples_per_point": 8, "passes": passes},
    )


def main() -> None:
    seeds = seeds_option()
    t0 = time.perf_counter()
    ok = True
    print(
        f"{seeds} simulated campaigns per group and pass count; drift 1 µm/min per "
        "sensor; errors in deg (estimate − truth)\n"
        f"{'group':>7} {'signs':>6} {'pair':>4} | {'1 pass bias ± se':>18} {'predicted':>9} "
        f"{'rms':>8} {'cov':>5} | {'2 passes bias ± se':>18} {'rms':>8} {'u':>8} {'cov':>5} | "
        f"{'rms 1/2':>7} {'|bias| 1/2':>10}  check"
    )
    ratios_rms, ratios_bias = [], []
    for g, angle in enumerate(GROUPS, start=1):
        signs = np.random.default_rng(500 + g).choice([-1.0, 1.0], size=3)
        label = "".join("+" if s > 0 else "-" for s in signs)
        res = {}
        for passes in (1, 2):
            st = group_study(angle, seeds, passes, signs)
            res[passes] = summarize(
                campaign_errors(st, st.analysis, seeds, 1000 + g), ["x", "y", "z"]
            )
        for pair in res[2]:
            one, two = res[1][pair], res[2][pair]
            good = (
                abs(two["bias_deg"]) < 0.005
                and two["rms_deg"] <= 1.1 * two["mean_u_deg"]
                and 0.935 <= two["coverage"] <= 0.97
            )
            ok &= good
            r_rms = one["rms_deg"] / two["rms_deg"]
            r_bias = abs(one["bias_deg"]) / max(abs(two["bias_deg"]), 1e-12)
            ratios_rms.append(r_rms)
            ratios_bias.append(r_bias)
            print(
                f"{angle:>7.3f} {label:>6} {pair:>4} | {one['bias_deg']:>+9.5f} ± {one['bias_se_deg']:.5f} "
                f"{one.get('predicted_drift_bias_deg', 0.0):>+9.5f} {one['rms_deg']:>8.5f} "
                f"{one['coverage']:>5.3f} | {two['bias_deg']:>+9.5f} ± {two['bias_se_deg']:.5f} "
                f"{two['rms_deg']:>8.5f} {two['mean_u_deg']:>8.5f} {two['coverage']:>5.3f} | "
                f"{r_rms:>7.2f} {r_bias:>10.1f}  {'ok' if good else 'FAIL'}"
            )
    print(
        f"RMS ratio single/two passes: median {np.median(ratios_rms):.2f} "
        f"(range {min(ratios_rms):.2f}–{max(ratios_rms):.2f}); |bias| ratio median "
        f"{np.median(ratios_bias):.1f}"
    )
    print(
        f"{'two passes pass every check' if ok else 'SOME CHECKS FAIL'}  "
        f"({time.perf_counter() - t0:.1f} s)"
    )


if __name__ == "__main__":
    main()
