"""Bench and campaign files for tests: the shipped ones, copied and changed."""

from __future__ import annotations

from pathlib import Path

import yaml

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SHIPPED_SIM_BENCH = CONFIGS / "bench-sim.yaml"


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


def demo_campaign(
    tmp_path: Path,
    bench: Path | dict,
    name: str,
    *,
    shift_mm: float = 0.0,
    points: int | None = None,
    settle_s: float | None = None,
    tolerance_mm: float | None = None,
) -> Path:
    """``tmp_path/name.yaml``: the shipped demo campaign on ``bench`` (a file or an
    inline mapping), writing under ``tmp_path/runs/name``, its starts moved by
    ``shift_mm`` on every axis; ``None`` keeps the demo's value."""
    data = yaml.safe_load((CONFIGS / "campaign-demo.yaml").read_text())
    data["bench"] = bench if isinstance(bench, dict) else str(bench)
    for traj in data["trajectories"]:
        traj["start_mm"] = [v + shift_mm for v in traj["start_mm"]]
        if points is not None:
            traj["points"] = points
    if settle_s is not None:
        data["acquisition"]["settle_s"] = settle_s
    if tolerance_mm is not None:
        data["acquisition"]["position_tolerance_mm"] = tolerance_mm
    data["output"] = {"dir": str(tmp_path / "runs" / name)}
    data["name"] = name
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
