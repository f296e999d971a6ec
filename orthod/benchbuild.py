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
) -> Bench:
    """Build and connect every device of the bench; the caller closes it."""
    if cfg.sim is not None:
        from sim_backends.devices import build_sim_bench

        return build_sim_bench(cfg.name, cfg.sim)
    from drivers.registry import open_hardware_bench

    return open_hardware_bench(cfg, wire_log=wire_log or cfg.wire_log, on_retry=on_retry)
