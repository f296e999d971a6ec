"""Copies of the shipped simulated bench with ``sim.`` keys changed, for tests."""

from __future__ import annotations

from pathlib import Path

import yaml

SHIPPED_SIM_BENCH = Path(__file__).resolve().parents[1] / "configs" / "bench-sim.yaml"


def sim_bench(
    workdir: Path, name: str = "bench-test.yaml", *, source: Path | None = None, **changes: object
) -> Path:
    """``workdir/name``: the simulated bench (``workdir/bench-sim.yaml`` when there, else
    the shipped one; or ``source``) with ``sim.`` keys changed by dotted path, e.g.
    ``sim_bench(workdir, time_scale=0.5, **{"stage.home_mm": [21, 25, 25]})``.
    ``name="bench-sim.yaml"`` edits the workdir's copy in place."""
    if source is None:
        local = workdir / "bench-sim.yaml"
        source = local if local.exists() else SHIPPED_SIM_BENCH
    data = yaml.safe_load(source.read_text())
    for dotted, value in changes.items():
        node = data["sim"]
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    path = workdir / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
