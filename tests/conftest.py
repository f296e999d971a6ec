"""Shared fixtures: shipped configs copied into a temp dir, quick CLI runner."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
import yaml

# the real-browser fixtures (Debian's chromium + Playwright): browser_page, orthod_serve, orthod_page
from browser import _playwright, browser_page, orthod_page, orthod_serve  # noqa: F401

if TYPE_CHECKING:
    from orthod.daemon.server import RunningDaemon

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temp cwd holding copies of the shipped configs (runs/ lands here)."""
    for f in CONFIGS.glob("*.yaml"):
        shutil.copy(f, tmp_path / f.name)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture
def cli(capsys: pytest.CaptureFixture):
    """Run `orthod ARGS` in-process: returns (exit code, stdout, stderr)."""
    from orthod.cli.main import main

    def run(*args: str) -> tuple[int, str, str]:
        code = main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return run


PYTHON = sys.executable


@pytest.fixture(autouse=True)
def _own_runtime_dir(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch):
    """Bench locks (orthod.locks) of each test in its own runtime directory."""
    monkeypatch.setenv("ORTHOD_RUNTIME_DIR", str(tmp_path_factory.mktemp("runtime")))


@pytest.fixture
def serve(workdir: Path) -> Iterator[Callable[..., RunningDaemon]]:
    """Start daemons in this process on loopback (stopped at the end):
    ``serve(bench="bench-sim.yaml", runs="d-runs", **ServeOptions fields)``; a
    relative bench or runs path is in the workdir."""
    from orthod.daemon.server import RunningDaemon, ServeOptions

    started: list[RunningDaemon] = []

    def start(
        bench: Path | str = "bench-sim.yaml", *, runs: str = "d-runs", **options: Any
    ) -> RunningDaemon:
        options.setdefault("log_level", "warning")
        d = RunningDaemon(
            ServeOptions(bench_file=workdir / bench, port=0, runs_dir=workdir / runs, **options)
        )
        started.append(d)
        return d

    yield start
    for d in started:
        d.stop()
