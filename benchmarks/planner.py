"""The planner's predictions against runs, and its bench time against the naive way.

For each bench kind (the shipped bench; the paper's sensor on a 10 Hz module
that drifts; a long-range sensor; a slow stage), ``orthod plan`` designs the
campaign, which is then run on the simulated bench (virtual clock) with
other seeds: the achieved U of every pair against the predicted U, and the
run's bench time (its last point's ``time_s``) against the predicted
duration. Then the naive way to the same U: the demo's design (25 points
over 7.2 mm per axis, one pass) with its reads raised until its own
predicted U (the same closed form) is as low as the plan's, timed by the
same model — the ratio plan / naive is the planner's saving.

    .venv/bin/python benchmarks/planner.py [--seeds 20] [--kinds shipped,10hz-drift,...]

Prints one line per kind and a summary; exits 0.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orthod.campaign.planner import (  # noqa: E402
    Design,
    evaluate,
    inputs_of_bench,
    plan_campaign,
    summary,
)
from orthod.config import BenchConfig, CampaignConfig, LoadedCampaign  # noqa: E402
from orthod.store import read_samples  # noqa: E402


def shipped_bench() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())
    return data


def bench_kind(kind: str) -> dict[str, Any]:
    """A simulated bench of one kind (the shipped bench, changed where the kind says)."""
    b = shipped_bench()
    sim = b["sim"]
    if kind == "shipped":
        pass
    elif kind == "10hz-drift":  # the paper's HG-C1030 on an ADAM-4017+ class module, warming
        sim["sensors"].update(sample_period_s=0.1, drift_mm_per_min=0.001)
    elif kind == "long-range":  # HG-C1100: ±35 mm, 70 µm repeatability
        sim["sensors"].update(model="HG-C1100", noise_sd_mm=0.07)
        sim["gauge_block"]["size_mm"] = [60, 60, 60]
    elif kind == "slow-stage":  # a small stage: 60 mm/min, 5 mm/s²
        sim["stage"].update(feed_mm_min=60, max_rate_mm_min=100, accel_mm_s2=5)
    elif kind == "hgc1400-10hz":
        sim["sensors"].update(model="HG-C1400", noise_sd_mm=0.3, sample_period_s=0.1)
    else:
        raise ValueError(f"unknown bench kind {kind!r}")
    b["name"] = f"sim-{kind}"
    return b


def planned(bench: dict[str, Any], **opts: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """(campaign mapping with the bench inline, summary) of ``orthod plan`` on ``bench``."""
    cfg = BenchConfig.model_validate(bench)
    result = plan_campaign(inputs_of_bench(cfg, cfg), **opts)
    doc = summary(result)
    return doc["campaign"], doc


def run_campaign(campaign: dict[str, Any], seed: int, out: Path) -> dict[str, Any]:
    """Run ``campaign`` (bench inline) with ``sim.seed`` = ``seed`` on the virtual clock:
    {U_deg per pair, verdicts, duration_s (the last point's time_s), run_dir}."""
    from orthod.campaign.runner import execute

    data = json.loads(json.dumps(campaign))
    data["bench"]["sim"]["seed"] = seed
    data["bench"]["sim"]["time_scale"] = 0
    c = CampaignConfig.model_validate(data)
    assert isinstance(c.bench, BenchConfig)
    loaded = LoadedCampaign(campaign=c, bench=c.bench, path=out / "campaign.yaml")
    outcome = execute(loaded, output_dir=out)
    results = json.loads((outcome.run_dir / "results.json").read_text())
    rows = read_samples(outcome.run_dir / "samples.csv")
    return {
        "U_deg": {p: a["U_deg"] for p, a in results["angles"].items()},
        "verdict": {p: a["verdict"] for p, a in results["angles"].items()},
        "duration_s": max(r.time_s for r in rows),
        "run_dir": outcome.run_dir,
    }


def naive_time_s(bench: dict[str, Any], U_deg: float) -> tuple[float, int]:
    """(predicted bench time, reads) of the demo's design with its reads raised until its
    worst pair's predicted U is ``U_deg`` (the same closed form and time model)."""
    cfg = BenchConfig.model_validate(bench)
    inputs = inputs_of_bench(cfg, cfg)
    inputs.settle_s = 0.2  # the demo's settle
    names = ["x", "y", "z"]

    def at(reads: int) -> Any:
        e = evaluate(Design(7.2, 25, reads, 1, "uniform"), inputs, names, 0.05)
        assert e is not None
        return e

    lo, hi = 1, 1
    while max(at(hi).U_deg.values()) > U_deg and hi < 10000:
        lo, hi = hi, min(hi * 2, 10000)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if max(at(mid).U_deg.values()) > U_deg:
            lo = mid
        else:
            hi = mid
    return at(hi).duration_s, hi


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--kinds", default="shipped,10hz-drift,long-range,slow-stage")
    args = ap.parse_args()
    kinds = args.kinds.split(",")
    t0 = time.monotonic()
    print(f"planner benchmark: {args.seeds} seeds per bench kind, virtual clock")
    with tempfile.TemporaryDirectory() as tmp:
        for kind in kinds:
            bench = bench_kind(kind)
            camp, doc = planned(bench)
            pred_u = doc["pairs"]
            ratios, dur_ratios, worst_u, decided = [], [], 0.0, 0
            for i in range(args.seeds):
                r = run_campaign(camp, 1000 + i, Path(tmp))
                for p, u in r["U_deg"].items():
                    ratios.append(u / pred_u[p]["U_deg"])
                    worst_u = max(worst_u, u)
                    decided += r["verdict"][p] != "undecided"
                dur_ratios.append(r["duration_s"] / doc["duration_s"])
            n = len(ratios)
            mean = sum(ratios) / n
            within = sum(0.8 <= q <= 1.2 for q in ratios) / n
            t_naive, reads_naive = naive_time_s(bench, max(v["U_deg"] for v in pred_u.values()))
            traj = camp["trajectories"][0]
            pts = traj.get("points", len(traj.get("positions_mm", [])))
            print(
                f"{kind:>12}: plan {pts} pts × {camp['acquisition']['samples_per_point']} reads, "
                f"passes {doc['passes']}, {doc['duration_s']:.0f} s predicted | achieved/predicted "
                f"U mean {mean:.3f} (min {min(ratios):.3f}, max {max(ratios):.3f}; "
                f"{within:.0%} within ±20 %), worst U {worst_u:.4f}° vs target "
                f"{doc['target_U_deg']:.4f}° | duration actual/predicted "
                f"{min(dur_ratios):.3f}–{max(dur_ratios):.3f} | decided {decided}/{n} | naive "
                f"(demo design, {reads_naive} reads) {t_naive:.0f} s: ratio plan/naive "
                f"{doc['duration_s'] / t_naive:.2f}"
            )
    print(f"done in {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["bench_kind", "math", "naive_time_s", "planned", "run_campaign"]
