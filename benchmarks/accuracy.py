"""The paper's Table 4 experiment on the simulated bench: paper method vs orthod.

Six groups of three virtual trajectories on an orthogonal stage, their
mutual angles 90°, 88.578°, 87.137°, 85.682°, 84.213°, 82.728°; sensors of
10 µm precision (one read per point), each beam tilted by two angles drawn
uniformly within ±10°, gauge block rotated within ±1° about each axis,
25 points × 0.3 mm per trajectory, encoders of 0.1 µm, straight guides.
Every seed is one simulated campaign (the physics of sim_backends.bench
and the sequencing of orthod run, vectorised: orthod.study.campaigns);
the paper method (plain TLS, fixed 0.02 mm rejection, no calibration) and
orthod (robust rejection, encoder-referenced scale calibration) analyse the
SAME samples. Prints bias ± standard error and RMS error per group and
pair, their ratio, and checks orthod's |bias| < max(0.005°, 3 SE) and
RMS ≤ 1.1 × its closed-form u.

    python benchmarks/accuracy.py [--seeds 2000]
"""

from __future__ import annotations

import time

from table4 import GROUPS, seeds_option, table4_study  # benchmarks/ is on the path of its scripts

from orthod.config import AnalysisConfig
from orthod.study.sensitivity import MonteCarloStudy, campaign_errors, summarize


def group_study(angle: float, seeds: int) -> MonteCarloStudy:
    # the paper's setting: one read per point
    return table4_study(angle, seeds, acquisition={"samples_per_point": 1})


def main() -> None:
    seeds = seeds_option()
    t0 = time.perf_counter()
    ok = True
    print(
        f"{seeds} simulated campaigns per group; errors in deg (estimate − truth)\n"
        f"{'group':>8} {'pair':>4} | {'paper bias ± se':>20} {'paper rms':>10} | "
        f"{'orthod bias ± se':>20} {'orthod rms':>10} {'u (cf)':>8} | {'rms ratio':>9}  check"
    )
    for g, angle in enumerate(GROUPS, start=1):
        st = group_study(angle, seeds)
        seed = 1000 + g
        paper = summarize(
            campaign_errors(st, AnalysisConfig(method="paper"), seeds, seed), ["x", "y", "z"]
        )
        ours = summarize(campaign_errors(st, AnalysisConfig(), seeds, seed), ["x", "y", "z"])
        for pair in ours:
            p, o = paper[pair], ours[pair]
            good = abs(o["bias_deg"]) < max(0.005, 3 * o["bias_se_deg"]) and o["rms_deg"] <= (
                1.1 * o["mean_u_deg"]
            )
            ok &= good
            print(
                f"{angle:>8.3f} {pair:>4} | {p['bias_deg']:>+10.5f} ± {p['bias_se_deg']:.5f} "
                f"{p['rms_deg']:>10.5f} | {o['bias_deg']:>+10.5f} ± {o['bias_se_deg']:.5f} "
                f"{o['rms_deg']:>10.5f} {o['mean_u_deg']:>8.5f} | "
                f"{p['rms_deg'] / o['rms_deg']:>9.2f}  {'ok' if good else 'FAIL'}"
            )
    print(f"{'all groups pass' if ok else 'SOME GROUPS FAIL'}  ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
