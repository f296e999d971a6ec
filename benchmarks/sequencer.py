"""Sequencer overhead per point, against a bluesky RunEngine scan (same run).

orthod: the demo campaign's 75 points (3 × 25) on the in-process simulated
bench with zero settle, one read per point, the run directory written and
fsync'd as on the bench — so the time per point is the sequencer's own
overhead plus its simulated devices. bluesky (optional: pip install
'orthod[bench]'): a RunEngine `list_scan` over the same 75 positions with
ophyd.sim motors and detector, no documents saved.

Prints both per-point times and their ratio. Not a timed test.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from orthod.campaign.plan import build_plan
from orthod.campaign.runner import execute
from orthod.campaign.sequencer import Sequencer
from orthod.config import load_campaign
from orthod.store import RunStore
from sim_backends.devices import build_sim_bench

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 5


def orthod_per_point() -> tuple[float, float]:
    """(sequencer alone, whole `execute` incl. plan check and analysis) per point, s."""
    loaded = load_campaign(ROOT / "configs" / "campaign-demo.yaml")
    campaign = loaded.campaign.model_copy(deep=True)
    campaign.acquisition.settle_s = 0.0
    campaign.acquisition.samples_per_point = 1
    loaded = loaded.model_copy(update={"campaign": campaign})
    plan = build_plan(campaign)
    seq_times, run_times = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(REPEATS):
            bench = build_sim_bench("bench", loaded.bench.sim)
            store = RunStore.create(Path(tmp), "seq", {"name": "seq"})
            t0 = time.perf_counter()
            status = Sequencer(bench, campaign, plan, store).run()
            seq_times.append((time.perf_counter() - t0) / plan.total_points)
            store.close()
            assert status == "completed"
            t0 = time.perf_counter()
            out = execute(loaded, output_dir=Path(tmp))
            run_times.append((time.perf_counter() - t0) / plan.total_points)
            assert out.status == "completed"
    return statistics.median(seq_times), statistics.median(run_times)


def bluesky_per_point() -> float | None:
    try:
        from bluesky import RunEngine
        from bluesky.plans import list_scan
        from ophyd.sim import SynAxis, SynGauss
    except ImportError:
        return None
    loaded = load_campaign(ROOT / "configs" / "campaign-demo.yaml")
    targets = np.array(
        [p.target for t in build_plan(loaded.campaign).trajectories for p in t.points]
    )
    mx, my, mz = (SynAxis(name=n) for n in ("mx", "my", "mz"))
    det = SynGauss("det", mx, "mx", center=0, Imax=1, sigma=1)
    engine = RunEngine({})
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        engine(
            list_scan(
                [det], mx, list(targets[:, 0]), my, list(targets[:, 1]), mz, list(targets[:, 2])
            )
        )
        times.append((time.perf_counter() - t0) / len(targets))
    return statistics.median(times)


def main() -> None:
    ours, whole = orthod_per_point()
    print(f"orthod sequencer + in-process sim : {ours * 1e3:8.3f} ms per point")
    print(f"orthod whole run (check, analysis): {whole * 1e3:8.3f} ms per point")
    theirs = bluesky_per_point()
    if theirs is None:
        print("bluesky/ophyd not installed (pip install 'orthod[bench]'): no baseline")
        return
    print(f"bluesky RunEngine + ophyd.sim     : {theirs * 1e3:8.3f} ms per point")
    print(f"ratio orthod / bluesky            : {ours / theirs:8.3f} (target ≤ 0.2)")


if __name__ == "__main__":
    main()
