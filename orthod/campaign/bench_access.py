"""Open the bench a bench file describes: simulated, or real hardware."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from drivers.base import AXES, Bench
from drivers.errors import SensorOutOfRange
from orthod.config import BenchConfig


def open_bench(
    cfg: BenchConfig,
    *,
    wire_log: str | None = None,
    on_retry: Callable[[dict[str, Any]], object] | None = None,
    work_centre_mm: tuple[float, float, float] | None = None,
) -> Bench:
    """Build and connect every device of the bench; the caller closes it.

    ``work_centre_mm`` (a simulated bench only): the middle of the volume the
    campaign will visit, where the simulated operator centred the sensors
    unless the bench file fixes ``sim.gauge_block.zero_at_mm``.
    """
    if cfg.sim is not None:
        from sim_backends.devices import build_sim_bench

        return build_sim_bench(cfg.name, cfg.sim, work_centre_mm=work_centre_mm)
    from drivers.hardware_bench import open_hardware_bench

    return open_hardware_bench(cfg, wire_log=wire_log or cfg.wire_log, on_retry=on_retry)


def read_bench(bench: Bench) -> tuple[dict[str, Any], list[str]]:
    """One reading of everything the bench has, as ``orthod devices read --json``
    prints it and ``GET /v1/readings`` serves it; and the out-of-range messages.

    A sensor out of range reads None (null); so do the others when the device
    names only the first one out of range (an unknown reading is not a guess).
    Other hardware errors propagate. Reading never moves or unlocks the stage.
    """
    doc: dict[str, Any] = {}
    problems: list[str] = []
    if bench.sensors is not None:
        try:
            doc["sensors"] = {k: float(v) for k, v in bench.sensors.read().items()}
        except SensorOutOfRange as exc:
            readings = exc.readings or dict.fromkeys(bench.sensors.names)
            doc["sensors"] = {k: (None if v is None else float(v)) for k, v in readings.items()}
            problems.append(str(exc))
    if bench.encoders is not None:
        doc["encoders"] = {k: float(v) for k, v in bench.encoders.read().items()}
    if bench.stage is not None:
        doc["stage"] = dict(zip(AXES, (float(v) for v in bench.stage.position()), strict=True))
    return doc, problems
