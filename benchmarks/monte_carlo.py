"""Trials per second of the vectorised Monte Carlo uncertainty vs a per-trial loop.

Both resample the same 3 × 25-point campaign (sensor noise 10 µm, scale
calibration and robust rejection on) through the whole pipeline; the loop
runs the single-run analysis once per trial, the vectorised one batches
every trial through orthod.estimate.batch. Same run, same machine.

    python benchmarks/monte_carlo.py [--trials 100000] [--loop-trials 300]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from orthod.config import AnalysisConfig
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.uncertainty import monte_carlo
from sim_backends.bench import axes_from_angles


def campaign(seed: int = 0) -> list[TrajectorySamples]:
    rng = np.random.default_rng(seed)
    axes = axes_from_angles(89.9, 90.1, 89.95)
    k = np.array([1.004, 1.0, 1.008])
    out = []
    for j, name in enumerate("xyz"):
        idx = np.arange(25)
        cmd = np.full((25, 3), 25.0)
        cmd[:, j] += 0.3 * idx
        s = k * ((cmd - 25.0) @ axes.T) + rng.normal(0, 0.01, (25, 3))
        out.append(TrajectorySamples(name=name, index=idx, cmd=cmd, enc=cmd.copy(), s=s))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=100_000)
    ap.add_argument("--loop-trials", type=int, default=300)
    args = ap.parse_args()
    trajs = campaign()
    base = analyze(trajs)
    assert base.method is not None and base.method.uncertainty.noise_sd_mm is not None
    sd = np.array(list(base.method.uncertainty.noise_sd_mm.values()))
    sigma = np.diag(sd**2)

    # the synthetic truth: the fitted model (what analyze(method: monte-carlo) uses)
    from orthod.estimate.batch import analyze_batch
    from orthod.estimate.line_fits import fit_stats

    cfg = AnalysisConfig()
    outliers = cfg.outliers.rule()  # the defaults: robust, k 3, at most 20 %
    travels = [t.travel() for t in trajs]
    one = analyze_batch([t.s[None] for t in trajs], travels, **outliers, exact=True)
    models = [s.model for s in fit_stats(one, travels)]

    t0 = time.perf_counter()
    mc = monte_carlo(
        models,
        travels,
        [t.enc for t in trajs],
        sigma,
        calibrate=True,
        outliers=outliers,
        trials=args.trials,
        seed=1,
    )
    t_vec = time.perf_counter() - t0

    rng = np.random.default_rng(2)
    loop_angles = []
    t0 = time.perf_counter()
    for _ in range(args.loop_trials):
        synth = [
            TrajectorySamples(t.name, t.index, t.cmd, t.enc, m + rng.normal(size=m.shape) * sd)
            for t, m in zip(trajs, models, strict=True)
        ]
        res = analyze(synth, cfg)
        loop_angles.append([a.angle_deg for a in res.angles.values()])
    t_loop = time.perf_counter() - t0
    loop_u = np.std(np.array(loop_angles), axis=0, ddof=1)

    rate_vec = args.trials / t_vec
    rate_loop = args.loop_trials / t_loop
    print(f"vectorised: {args.trials} trials in {t_vec:.2f} s  ({rate_vec:,.0f} trials/s)")
    print(
        f"per-trial loop over analyze(): {args.loop_trials} trials in {t_loop:.2f} s  "
        f"({rate_loop:,.0f} trials/s)"
    )
    print(f"speed-up: {rate_vec / rate_loop:,.0f}×")
    print("u / deg   vectorised MC   loop MC   closed form")
    for p, pair in enumerate(base.angles):
        print(
            f"  {pair}    {mc.u_deg[p]:.5f}        {loop_u[p]:.5f}   {base.angles[pair].u_deg:.5f}"
        )


if __name__ == "__main__":
    main()
