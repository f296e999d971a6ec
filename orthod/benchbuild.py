"""Open the bench a bench file describes: simulated, or real hardware."""

from __future__ import annotations

from collections.abc import Callable

from drivers.base import Bench
from orthod.config import BenchConfig


def open_bench(
    cfg: BenchConfig,
    *,
    wire_log: str | None = None,
    on_retry: Callable[[dict], None] | None = None,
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
    from drivers.registry import open_hardware_bench

    return open_hardware_bench(cfg, wire_log=wire_log or cfg.wire_log, on_retry=on_retry)
