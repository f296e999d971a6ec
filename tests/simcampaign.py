"""A campaign acquired straight from the simulated devices, for fast estimator tests.

No sequencer, store or report: each point is a move, a settle on the
virtual clock and ``samples_per_point`` reads, as the run does, so that 50
campaigns take seconds. The devices and their physics are the simulated
bench's own (:mod:`sim_backends.devices`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from orthod.config import AXIS_DIRECTIONS, BenchConfig, CampaignConfig
from orthod.estimate.analysis import TrajectorySamples
from sim_backends.devices import build_sim_bench

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def demo_configs(**sim_overrides: object) -> tuple[CampaignConfig, BenchConfig]:
    """The demo campaign and its simulated bench, with ``sim`` keys replaced."""
    campaign = yaml.safe_load((CONFIGS / "campaign-demo.yaml").read_text())
    bench = yaml.safe_load((CONFIGS / "bench-sim.yaml").read_text())
    bench["sim"].update(sim_overrides)
    campaign["bench"] = bench
    c = CampaignConfig.model_validate(campaign)
    assert isinstance(c.bench, BenchConfig)
    return c, c.bench


def acquire(
    campaign: CampaignConfig, bench_cfg: BenchConfig
) -> tuple[list[TrajectorySamples], float, np.ndarray]:
    """(trajectories, reading resolution mm, true scale factors k of u, v, w)."""
    assert bench_cfg.sim is not None
    bench = build_sim_bench(bench_cfg.name, bench_cfg.sim)
    model = bench.model
    acq = campaign.acquisition
    trajs = []
    for t, start in zip(campaign.trajectories, campaign.starts(), strict=True):
        d = np.asarray(
            AXIS_DIRECTIONS[t.direction] if isinstance(t.direction, str) else t.unit_direction
        )
        cmd, enc, mean, sd = [], [], [], []
        for off in t.offsets_mm:
            target = np.asarray(start) + off * d
            bench.stage.move_to(tuple(target))
            bench.clock.sleep(acq.settle_s)
            reads = []
            for _ in range(acq.samples_per_point):
                r = bench.sensors.read()
                reads.append([r["a"], r["b"], r["c"]])
                bench.clock.sleep(0.1)
            e = bench.encoders.read()
            cmd.append(target)
            enc.append([e["x"], e["y"], e["z"]])
            mean.append(np.mean(reads, axis=0))
            sd.append(np.std(reads, axis=0, ddof=1))
        trajs.append(
            TrajectorySamples(
                name=t.name,
                index=np.arange(t.n_points),
                cmd=np.array(cmd),
                enc=np.array(enc),
                s=np.array(mean),
                s_sd=np.array(sd),
                n=np.full(t.n_points, acq.samples_per_point),
            )
        )
    # a beam reads its face's displacement divided by cos(beam, face normal)
    k_true = 1.0 / np.abs(np.sum(model.beams * model.face_normals.T, axis=1))
    return trajs, bench.sensor_resolution_mm, k_true
