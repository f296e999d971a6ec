"""Run directories with a known compensation, for the export / compensate tests."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml


def axes_for(angles_deg: dict[str, float]) -> np.ndarray:
    """M (unit stage axes as columns, O-XGH) for included angles xy, xz, yz (deg),
    built here from the geometry, independently of orthod."""
    a, b, c = (math.radians(angles_deg[p]) for p in ("xy", "xz", "yz"))
    y = np.array([math.cos(a), math.sin(a), 0.0])
    zx = math.cos(b)
    zy = (math.cos(c) - y[0] * zx) / y[1]
    z = np.array([zx, zy, math.sqrt(1 - zx * zx - zy * zy)])
    return np.column_stack([[1.0, 0.0, 0.0], y, z])


def make_run(
    root: Path,
    angles_deg: dict[str, float],
    *,
    U_deg: float = 0.004,
    travel: tuple[float, float] = (0.0, 50.0),
    name: str = "20261216T120000.000Z-known",
) -> Path:
    """A run directory whose results.json holds the compensation of a stage with
    these axis angles, measured along the stage axes with expanded uncertainty U_deg."""
    m = axes_for(angles_deg)
    c = np.linalg.inv(m)
    run = root / name
    run.mkdir(parents=True)
    lines = {
        n: {"stage_direction": np.eye(3)[i].tolist(), "points": 25, "used": 25}
        for i, n in enumerate("xyz")
    }
    angles = {
        p: {"angle_deg": angles_deg[p], "u_deg": U_deg / 2, "U_deg": U_deg, "k": 2}
        for p in ("xy", "xz", "yz")
    }
    doc = {
        "schema": "orthod.results/1",
        "lines": lines,
        "angles": angles,
        "compensation": {"axes": m.tolist(), "matrix": c.tolist()},
        "run": {"name": "known", "dir": name},
    }
    (run / "results.json").write_text(json.dumps(doc))
    bench = {
        "name": "bench-known",
        "sim": {"stage": {"angles_deg": angles_deg, "travel_mm": dict.fromkeys("xyz", travel)}},
    }
    campaign = {
        "name": "known",
        "bench": bench,
        "trajectories": [
            {"name": "x", "direction": "x", "start_mm": [1, 1, 1], "step_mm": 1, "points": 3},
            {"name": "y", "direction": "y", "step_mm": 1, "points": 3},
        ],
    }
    (run / "campaign.yaml").write_text(yaml.safe_dump(campaign, sort_keys=False))
    return run


def run_campaign(workdir: Path, campaign_file: str, *extra: str) -> Path:
    """``orthod run`` in-process in ``workdir``; returns the new run directory."""
    import os

    from orthod.cli.main import main

    before = set((workdir / "runs").iterdir()) if (workdir / "runs").exists() else set()
    cwd = os.getcwd()
    os.chdir(workdir)
    try:
        code = main(["run", campaign_file, *extra])
    finally:
        os.chdir(cwd)
    assert code == 0, f"orthod run {campaign_file} {' '.join(extra)} exited {code}"
    (new,) = set((workdir / "runs").iterdir()) - before
    return new


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory with the shipped configs, where the demo campaign has run once."""
    import shutil

    root = tmp_path_factory.mktemp("demo")
    for f in (Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"):
        shutil.copy(f, root / f.name)
    run_campaign(root, "campaign-demo.yaml")
    return root


@pytest.fixture(scope="session")
def demo_run(demo_dir: Path) -> Path:
    """The demo campaign's run directory (the reference's simulated bench, non-orthogonal stage)."""
    (run,) = sorted((demo_dir / "runs").iterdir())[:1]
    return run
