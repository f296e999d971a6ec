"""Stage round trips over loopback: the Zaber driver against its emulator, GRBL's as the baseline.

Both emulators drive the same kind of bench model (the shipped bench-sim.yaml
at time_scale 0: motion is instantaneous, so what is measured is the
protocol and the drivers). Measured in the same run:

- ``position()``: Zaber asks ``get pos`` of each axis (three lines, three
  replies); GRBL asks ``?`` once;
- a short closed move ``move_to`` (0.01 mm on x, back and forth): Zaber sends
  ``get pos`` × 3, ``move abs`` and polls ``get pos`` until idle; GRBL sends
  ``?``, the G53 G1 line and polls ``?``.

Prints medians and the ratio Zaber / GRBL. Not a timed test.

    .venv/bin/python benchmarks/zaber.py [--samples 200]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import yaml

from drivers.bus import Bus
from drivers.grbl.stage import GrblStage
from drivers.zaber.stage import ZaberAxis, ZaberStage
from sim_backends.bench import BenchModel
from sim_backends.config import SimConfig
from sim_backends.wire.bench import ScaledWallClock
from sim_backends.wire.grbl import BoardSettings, GrblEmulator
from sim_backends.wire.zaber import ZaberEmulator

ROOT = Path(__file__).resolve().parents[1]


def median_s(fn: Callable[[], object], n: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=200)
    args = parser.parse_args()
    sim = SimConfig.model_validate(
        yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())["sim"]
    )
    travel = {a: tuple(sim.stage.travel_mm[a]) for a in "xyz"}

    clock_z = ScaledWallClock(0.0)
    zaber = ZaberEmulator(BenchModel(sim, clock_z), clock=clock_z).start()
    clock_g = ScaledWallClock(0.0)
    grbl = GrblEmulator(
        BenchModel(sim, clock_g), settings=BoardSettings(homing_enabled=False), clock=clock_g
    ).start()
    try:
        zbus = Bus("zaber", zaber.url, baudrate=115200, timeout_s=0.5)
        zstage = ZaberStage(
            zbus,
            axes={
                a: ZaberAxis(i + 1, 1, 1.0 / sim.stage.steps_per_mm) for i, a in enumerate("xyz")
            },
            poll_interval_s=0.001,
        )
        gbus = Bus("motion", grbl.url, baudrate=115200, timeout_s=1.0)
        gstage = GrblStage(gbus, travel_mm=travel, poll_interval_s=0.001, banner_timeout_s=0.0)
        zstage.connect()
        gstage.connect()
        results: dict[str, tuple[float, float]] = {}
        results["position()"] = (
            median_s(zstage.position, args.samples),
            median_s(gstage.position, args.samples),
        )
        flip = {"z": 0, "g": 0}

        def zmove() -> None:
            flip["z"] ^= 1
            zstage.move_to((25.0 + 0.01 * flip["z"], 25.0, 25.0))

        def gmove() -> None:
            flip["g"] ^= 1
            gstage.move_to((25.0 + 0.01 * flip["g"], 25.0, 25.0))

        n = max(20, args.samples // 4)
        results["move_to 0.01 mm"] = (median_s(zmove, n), median_s(gmove, n))
        print(f"{'operation':<18} {'zaber ms':>10} {'grbl ms':>10} {'zaber/grbl':>11}")
        for name, (z, g) in results.items():
            print(f"{name:<18} {z * 1e3:10.3f} {g * 1e3:10.3f} {z / g:11.2f}")
        zbus.close()
        gbus.close()
    finally:
        zaber.stop()
        grbl.stop()


if __name__ == "__main__":
    main()
