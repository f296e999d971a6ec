"""Every stage orthod can drive keeps the stage contract (tests/stage_conformance.py):
the in-process simulated stage, and the real driver of every controller the
simulated bench serves on the wire (sim_backends.wire.bench.WIRE_CONTROLLERS),
against its emulator."""

from __future__ import annotations

import pytest
from stage_conformance import check_stage_contract

from drivers.hardware_bench import open_hardware_bench
from orthod.config import BenchConfig
from sim_backends.config import SimConfig
from sim_backends.devices import build_sim_bench
from sim_backends.wire.bench import WIRE_CONTROLLERS, WireBench

STAGE = {
    "positioning_sd_mm": 0.0,
    "backlash_mm": 0.0,
    "travel_mm": {"x": [0, 50], "y": [0, 50], "z": [0, 50]},
    "home_mm": [0, 0, 0],
}


@pytest.mark.parametrize("controller", sorted(WIRE_CONTROLLERS))
def test_the_real_driver_of_each_simulated_controller_keeps_the_contract(
    controller: str,
) -> None:
    sim = SimConfig.model_validate({"seed": 5, "stage": {**STAGE, "controller": controller}})
    with WireBench(sim) as wire:
        cfg = BenchConfig.model_validate(wire.bench_dict())
        with open_hardware_bench(cfg) as bench:
            assert bench.stage is not None
            check_stage_contract(bench.stage)


def test_the_in_process_simulated_stage_keeps_the_contract() -> None:
    with build_sim_bench("s", SimConfig.model_validate({"stage": STAGE})) as bench:
        assert bench.stage is not None
        check_stage_contract(bench.stage)
