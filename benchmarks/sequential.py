"""Wrong verdicts and time: the sequential design (until: decided) against the fixed one.

Both designs measure the same simulated runs: the shipped simulated bench
(configs/bench-sim.yaml) with its sensor noise set so that the demo campaign
(3 × 25 points) reaches U ≈ U_target = T/4 at its end, acquired in K rounds
(orthod.campaign.rounds) and simulated as the bench would take them
(orthod.study.campaigns.simulate_campaigns: moves, backlash, closed loop,
settle, reads, ADC). The fixed design analyses each run once, on all its
points, with k = 2; the sequential one after every round with the boundary
k_j of orthod.estimate.decisions, a pair final at its first decisive look.
Both through the vectorised estimator (orthod.estimate.batch) and the
closed-form u, as orthod run does.

At true deviations T + U_target/2 (the right verdict is non-orthogonal) and
T − U_target/2 (orthogonal), every pair of every run is one trial; a wrong
verdict is the opposite one (undecided is not wrong). Printed: both designs'
wrong-verdict rates with 95 % Wilson intervals, the runs where only one of
them erred (paired: same data), the undecided rates, and on stages far from
T (a square stage, and one 0.1° out on every pair) the bench time the
sequential design used as a share of the plan's, virtual clock.

    python benchmarks/sequential.py [--runs 4000] [--looks 4] [--seed 1]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from orthod.campaign.plan import build_plan
from orthod.campaign.rounds import in_rounds, points_per_round, round_of, round_order
from orthod.config import CampaignConfig, load_campaign
from orthod.estimate.batch import analyze_batch
from orthod.estimate.decisions import information_fractions, sequential_boundaries
from orthod.estimate.uncertainty import closed_form, noise_covariance
from orthod.study.campaigns import simulate_campaigns
from sim_backends.config import SimConfig

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
T = 0.05  # deg, the demo's threshold
TUR = 4.0
K_FIXED = 2.0


def _setup(looks: int) -> tuple[SimConfig, CampaignConfig]:
    loaded = load_campaign(CONFIGS / "campaign-demo.yaml")
    data = loaded.campaign.model_dump(mode="json", exclude_none=True)
    data["acquisition"].update({"until": "decided", "looks": looks})
    data["bench"] = None
    campaign = CampaignConfig.model_validate(data)
    assert loaded.bench.sim is not None
    return loaded.bench.sim, campaign


#: the estimator's own conditions: no axis straightness and a 0.01 µm step grid, so that
#: the true angle is the angle of the lines the points lie on (with the shipped bench's
#: 0.5 µm straightness and 1 µm steps a round's subset of points, or the whole set, sees
#: its own few-tenths-of-u tilt that no U covers; ``--bench shipped`` keeps them)
IDEAL = {"stage": {"straightness_um": 0.0, "steps_per_mm": 100_000}}


def _with(
    sim: SimConfig,
    noise_sd_mm: float,
    angles: tuple[float, float, float],
    ideal: bool = True,
    period_s: float | None = None,
) -> SimConfig:
    """The bench with this noise and these angles (``period_s``: the module's conversion
    period, None: the bench's own)."""
    data = sim.model_dump(mode="json")
    data["sensors"]["noise_sd_mm"] = noise_sd_mm
    data["stage"]["angles_deg"] = dict(zip(("xy", "xz", "yz"), angles, strict=True))
    if ideal:
        for section, values in IDEAL.items():
            data[section].update(values)
    if period_s is not None:
        data["sensors"]["sample_period_s"] = period_s
    return SimConfig.model_validate(data)


def _merged(sim, names: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """The round-ordered segments of each trajectory joined: its rows in the order taken."""
    out: dict[str, dict[str, list[np.ndarray]]] = {}
    for j, name in enumerate(sim.names):
        seg = out.setdefault(name, {"s": [], "e": [], "t": [], "i": []})
        seg["s"].append(sim.readings[j])
        seg["e"].append(sim.encoders[j])
        seg["t"].append(sim.time_s[j])
        seg["i"].append(sim.index[j])
    return {
        n: {
            "s": np.concatenate(out[n]["s"], axis=1),
            "e": np.concatenate(out[n]["e"], axis=1),
            "t": np.concatenate(out[n]["t"], axis=1),
            "i": np.concatenate(out[n]["i"]),
        }
        for n in names
    }


def _look(rows: dict[str, dict[str, np.ndarray]], names: list[str], keep, stage_dirs, res_mm):
    """Deviation (B, P) deg and u (B, P) deg of the rows ``keep(index)`` selects."""
    pts, trav, enc = [], [], []
    for j, n in enumerate(names):
        sel = keep(rows[n]["i"])
        e = rows[n]["e"][:, sel]
        pts.append(rows[n]["s"][:, sel])
        enc.append(e)
        trav.append((e - e[:, :1, :]) @ stage_dirs[j])
    fits = analyze_batch(pts, trav, enc, calibrate=True, resolution_mm=res_mm)
    raw_dirs = fits.slopes_raw / np.linalg.norm(fits.slopes_raw, axis=-1, keepdims=True)
    sigma = noise_covariance(fits.scatter_raw, fits.noise_points, raw_dirs, res_mm)
    u = closed_form(fits.slopes_raw, fits.sxx, stage_dirs, sigma, True).u
    return np.degrees(fits.angles_rad) - 90.0, np.degrees(u)


def _verdicts(dev: np.ndarray, big_u: np.ndarray) -> np.ndarray:
    """+1 non-orthogonal, −1 orthogonal, 0 undecided (orthod.estimate.angles.verdict)."""
    a = np.abs(dev)
    return np.where(a + big_u <= T, -1, np.where(a - big_u > T, 1, 0))


def simulate(sim_cfg, campaign, looks, runs, rng, chunk=1000):
    """Per run and pair: the fixed and sequential verdicts, and each run's stop time share."""
    plan = build_plan(campaign)
    rounds = in_rounds(plan, looks, campaign.acquisition.approach_mm)
    ks = sequential_boundaries(information_fractions(points_per_round(rounds)), K_FIXED)
    if runs > chunk:
        parts = [
            simulate(sim_cfg, campaign, looks, min(chunk, runs - i), rng, chunk)
            for i in range(0, runs, chunk)
        ]
        return (*tuple(np.concatenate([q[i] for q in parts]) for i in range(4)), ks)
    sim = simulate_campaigns(sim_cfg, campaign, round_order(rounds), rng, runs)
    names = [t.name for t in plan.trajectories]
    stage_dirs = np.array([t.direction for t in plan.trajectories])
    rows = _merged(sim, names)
    b, p = runs, 3
    seq = np.zeros((b, p), dtype=int)
    final = np.zeros((b, p), dtype=bool)
    stop_look = np.full(b, looks)
    fixed = None
    big_u_end = None
    for j in range(looks):
        dev, u = _look(
            rows,
            names,
            lambda i, j=j: round_of_array(i, looks) <= j,
            stage_dirs,
            sim.resolution_mm,
        )
        v = _verdicts(dev, ks[j] * u)
        new = ~final & ((v != 0) | (j == looks - 1))
        seq = np.where(new, v, seq)
        final |= v != 0
        done = final.all(axis=1) & (stop_look == looks)
        stop_look = np.where(done & (j < looks - 1), j + 1, stop_look)
        if j == looks - 1:
            fixed = _verdicts(dev, K_FIXED * u)
            big_u_end = K_FIXED * u
    # time of the last row of each round: the virtual clock where the run would stop
    ends = np.zeros((b, looks))
    for n in names:
        r = round_of_array(rows[n]["i"], looks)
        for j in range(looks):
            ends[:, j] = np.maximum(ends[:, j], rows[n]["t"][:, r == j].max(axis=1))
    ends = np.maximum.accumulate(ends, axis=1)
    # as a share of the rounds' planned maximum (the whole plan, in rounds)
    share = ends[np.arange(b), stop_look - 1] / ends[:, -1]
    return fixed, seq, share, big_u_end, ks


def fixed_design_s(sim_cfg, campaign, rng) -> tuple[float, float]:
    """Bench time (s) of the plan in its plain order (the fixed design) and in rounds."""
    plan = build_plan(campaign)
    rounds = round_order(
        in_rounds(plan, campaign.acquisition.looks_planned, campaign.acquisition.approach_mm)
    )
    out = []
    for p in (plan, rounds):
        sim = simulate_campaigns(sim_cfg, campaign, p, rng, 1)
        out.append(max(float(t.max()) for t in sim.time_s))
    return out[0], out[1]


def round_of_array(index: np.ndarray, looks: int) -> np.ndarray:
    return np.vectorize(lambda i: round_of(int(i), looks))(index)


def wilson(k: int, n: int) -> tuple[float, float]:
    z = 1.96
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), centre + half


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=4000)
    ap.add_argument("--looks", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--bench",
        choices=("ideal", "shipped"),
        default="ideal",
        help="ideal: the shipped bench without straightness, on a 0.01 µm step grid",
    )
    ap.add_argument(
        "--module-period-s",
        type=float,
        default=None,
        help="the module's conversion period (0.1: ADAM-4017+ class; default the bench's 0)",
    )
    args = ap.parse_args()
    ideal = args.bench == "ideal"
    period = args.module_period_s
    t0 = time.perf_counter()
    base, campaign = _setup(args.looks)
    rng = np.random.default_rng(args.seed)
    target_u = T / TUR
    # the noise that gives U ≈ U_target at the end of the plan (U ∝ noise)
    noise = 0.01
    for _ in range(3):  # U is not quite ∝ noise: the axes' straightness adds to the residuals
        _, _, _, big_u, _ = simulate(
            _with(base, noise, (90,) * 3, ideal, period), campaign, args.looks, 300, rng
        )
        noise *= target_u / float(np.median(big_u))
    print(
        f"bench: configs/bench-sim.yaml{' (no straightness, 0.01 µm steps)' if ideal else ''}, "
        f"demo campaign (3 × 25 points), K = {args.looks} looks; "
        f"noise {noise * 1e3:.2f} µm so that U_end ≈ T/{TUR:g} = {target_u:.4f}°"
    )
    print(
        f"{'truth':>22} {'design':>10} {'wrong':>8} {'rate':>8} {'95 % interval':>20} {'undecided':>10}"
    )
    totals = {}
    for label, d, right in (
        ("T + U_target/2", T + target_u / 2, 1),
        ("T − U_target/2", T - target_u / 2, -1),
        ("T (worst case)", T + 1e-9, 1),
    ):
        angles = (90 - d, 90 + d, 90 - d)
        fixed, seq, _, big_u, ks = simulate(
            _with(base, noise, angles, ideal, period), campaign, args.looks, args.runs, rng
        )
        n = fixed.size
        for name, v in (("fixed", fixed), ("sequential", seq)):
            wrong = int(np.sum(v == -right))
            lo, hi = wilson(wrong, n)
            und = float(np.mean(v == 0))
            print(
                f"{label:>22} {name:>10} {wrong:>8d} {wrong / n:>8.4%} [{lo:.4%}, {hi:.4%}]".rjust(
                    20
                )
                + f" {und:>10.1%}"
            )
            totals[(label, name)] = wrong
        only_f = int(np.sum((fixed == -right) & (seq != -right)))
        only_s = int(np.sum((seq == -right) & (fixed != -right)))
        print(
            f"{'':>22} paired: {only_f} pair-runs wrong only with the fixed design, {only_s} only "
            f"with the sequential; U_end median {np.median(big_u):.4f}°; {n} pair-runs"
        )
    print(f"k_j = {', '.join(f'{k:.3f}' for k in ks)}")
    fixed_s, rounds_s = fixed_design_s(
        _with(base, noise, (90.0,) * 3, ideal, period), campaign, rng
    )
    print(
        f"bench time of the plan: fixed design {fixed_s:.1f} s, in {args.looks} rounds "
        f"{rounds_s:.1f} s ({rounds_s / fixed_s:.2f}×: each round travels every line again)"
    )
    for label, angles in (
        ("square stage (0°)", (90.0, 90.0, 90.0)),
        ("0.1° out", (89.9, 90.1, 89.9)),
    ):
        _, seq, share, _, _ = simulate(
            _with(base, noise, angles, ideal, period), campaign, args.looks, args.runs, rng
        )
        right = -1 if angles[0] == 90.0 else 1
        wrong = int(np.sum(seq == -right))
        print(
            f"far from T, {label}: bench time used {np.mean(share):.1%} of the plan "
            f"(time saved {1 - np.mean(share):.1%}); ≤ 0.6 of the plan in {np.mean(share <= 0.6):.1%} "
            f"of runs; verdicts right {np.mean(seq == right):.2%}, wrong {wrong}; "
            f"{np.mean(share) * rounds_s / fixed_s:.1%} of the fixed design's time"
        )
    for label in ("T + U_target/2", "T − U_target/2"):
        ok = totals[(label, "sequential")] <= totals[(label, "fixed")]
        print(f"{label}: sequential wrong verdicts ≤ fixed: {'yes' if ok else 'NO'}")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
