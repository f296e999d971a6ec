"""Loopback load: 50 clients polling /v1/status at 20 Hz while a campaign runs in real time.

Proves no request fails and the campaign's time per point stays within 10 %
of the same campaign without the load. Each run gets a fresh ``orthod serve``
process, so the simulated bench replays the same positioning scatter and both
runs make the same moves. The suite runs a shortened load (6 s, 30 points);
``ORTHOD_DAEMON_FULL_LOAD=1`` runs the full one (20 s, 75 points), as does
``benchmarks/daemon.py``.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml

from orthod.daemon.loadgen import per_point_ratio, timed_run
from orthod.daemon.testing import ServeProcess

FULL = os.environ.get("ORTHOD_DAEMON_FULL_LOAD") == "1"
CLIENTS, RATE_HZ = 50, 20.0
DURATION_S = 20.0 if FULL else 6.0
POINTS = 25 if FULL else 10


def test_status_polling_under_a_real_time_run_neither_fails_nor_slows_it(workdir: Path):
    bench = yaml.safe_load((workdir / "bench-sim.yaml").read_text())
    bench["sim"]["time_scale"] = 1
    bench["sim"]["stage"]["home_mm"] = [21.0, 25.0, 25.0]  # no long first move
    (workdir / "bench-rt.yaml").write_text(yaml.safe_dump(bench, sort_keys=False))
    campaign = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    campaign.pop("bench")
    for t in campaign["trajectories"]:
        t["points"] = POINTS
    body = yaml.safe_dump(campaign, sort_keys=False).encode()

    with ServeProcess(workdir / "bench-rt.yaml", workdir / "runs-a") as d:
        alone = timed_run(d.url, body)
    with ServeProcess(workdir / "bench-rt.yaml", workdir / "runs-b") as d:
        loaded = timed_run(
            d.url, body, load_clients=CLIENTS, load_rate_hz=RATE_HZ, load_duration_s=DURATION_S
        )
    assert alone.state == loaded.state == "completed"
    load = loaded.load
    assert load is not None
    assert load.failures == 0, load.errors
    offered = CLIENTS * RATE_HZ * DURATION_S
    assert load.requests >= 0.95 * offered
    ratio, compared = per_point_ratio(loaded, alone)
    assert compared >= (50 if FULL else 12)  # the load covered most of the run
    assert 0.9 <= ratio <= 1.1, (ratio, loaded.per_point_s, alone.per_point_s)
    assert 0.25 < alone.per_point_s < 0.35  # 60 ms move + 200 ms settle + 8 reads, real time
