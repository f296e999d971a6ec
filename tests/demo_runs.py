"""One completed demo run in a directory of its own, for tests that read or corrupt its files."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def completed_demo_run(base: Path) -> Path:
    """Copy the shipped configs into ``base``, run the demo campaign there, return its run directory."""
    from orthod.cli.main import main

    for f in (ROOT / "configs").glob("*.yaml"):
        shutil.copy(f, base / f.name)
    cwd = Path.cwd()
    os.chdir(base)
    try:
        assert main(["run", "campaign-demo.yaml"]) == 0
    finally:
        os.chdir(cwd)
    (run,) = (base / "runs").iterdir()
    return run
