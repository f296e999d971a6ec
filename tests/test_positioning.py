"""Closed-loop positioning with backlash take-up (sequencer and daemon alike)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from orthod.campaign.positioning import Positioner
from sim_backends.config import SimConfig
from sim_backends.devices import build_sim_bench

ROOT = Path(__file__).resolve().parents[1]


def _bench(backlash_mm: float, scatter_mm: float):
    sim = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())["sim"]
    # home at the origin: the first move to [25, 25, 25] is a + move on every axis
    sim["stage"].update(backlash_mm=backlash_mm, positioning_sd_mm=scatter_mm, home_mm=[0, 0, 0])
    return build_sim_bench("t", SimConfig.model_validate(sim))


def test_every_target_lands_within_tolerance_from_either_side():
    bench = _bench(backlash_mm=0.004, scatter_mm=0.003)
    corrections: list[tuple[int, np.ndarray]] = []
    pos = Positioner(
        bench.stage,
        bench.encoders,
        tolerance_mm=0.001,
        max_corrections=5,
        approach_mm=0.05,
        on_correction=lambda attempt, err, cmd: corrections.append((attempt, err)),
    )
    rng = np.random.default_rng(0)
    for target in rng.uniform(20, 30, size=(20, 3)):  # every axis reverses now and then
        landing = pos.move_to(target)
        assert landing.in_position, landing
        # the rulers (truth) agree with the report
        true = bench.model.actual
        assert np.max(np.abs(true - target)) <= 0.001 + 0.0001
    assert corrections and max(a for a, _ in corrections) <= 5


def test_a_reversing_axis_goes_past_and_comes_back():
    bench = _bench(backlash_mm=0.004, scatter_mm=0.0)
    pos = Positioner(bench.stage, None, tolerance_mm=0.001, max_corrections=0, approach_mm=0.05)
    pos.goto(np.array([25.0, 25.0, 25.0]))
    moves = bench.model.moves
    pos.goto(np.array([24.9, 25.0, 25.0]))  # x would reverse: past to 24.85, then up
    assert bench.model.moves == moves + 2
    pos.goto(np.array([24.95, 25.0, 25.0]))  # onwards in the same sense: one move
    assert bench.model.moves == moves + 3
    pos.goto(np.array([24.8, 25.0, 25.0]))  # down again: past and back up
    assert bench.model.moves == moves + 5
    # every arrival in the same (+) sense: the carriage lags by the same half backlash
    assert abs(bench.model.actual[0] - (24.8 - 0.002)) < 1e-12
