"""The arrows of the architecture hold at import time, not only on paper.

The estimator does no I/O and imports no driver: importing it (or the
analysis settings it is given) must load no module of ``drivers`` or
``sim_backends``. Checked in a fresh interpreter, so that modules other
tests imported do not hide a stray import.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


def _loaded_after(import_line: str) -> list[str]:
    code = f"import sys, json\n{import_line}\nprint(json.dumps(sorted(m for m in sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out)


@pytest.mark.parametrize(
    "module",
    [
        "orthod.estimate",
        "orthod.estimate.analysis",
        "orthod.estimate.batch",
        "orthod.estimate.settings",
        "orthod.estimate.uncertainty",
    ],
)
def test_estimator_imports_no_device_code(module: str) -> None:
    loaded = _loaded_after(f"import {module}")
    assert module in loaded
    devices = [m for m in loaded if m.split(".")[0] in ("drivers", "sim_backends")]
    assert devices == []


ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("fastapi", "uvicorn", "starlette", "matplotlib", "orthod.daemon", "orthod.report")


def _loaded_by_command(*argv: str) -> set[str]:
    """Modules loaded by one ``orthod`` command run in a fresh interpreter."""
    code = (
        "import json, sys\n"
        "from orthod.cli.main import main\n"
        f"rc = main({list(argv)!r})\n"
        "sys.stderr.write('\\nMODULES ' + json.dumps(sorted(sys.modules)) + '\\n')\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    line = [ln for ln in proc.stderr.splitlines() if ln.startswith("MODULES ")][-1]
    return set(json.loads(line[len("MODULES ") :]))


def _heavy(loaded: set[str]) -> list[str]:
    return sorted(m for m in loaded if m.startswith(HEAVY))


def test_version_loads_no_command_code() -> None:
    loaded = _loaded_by_command("--version")
    assert "orthod.cli.main" in loaded
    assert _heavy(loaded) == []
    assert not [m for m in loaded if m.split(".")[0] in ("pydantic", "numpy", "yaml", "drivers")]


def test_config_loads_no_simulator() -> None:
    """A bench's ``sim:`` section is validated by the simulator's model, loaded
    only when a bench file has one."""
    loaded = _loaded_after("import orthod.config")
    assert "orthod.config" in loaded
    assert [m for m in loaded if m.startswith("sim_backends")] == []


def test_check_of_a_hardware_bench_loads_no_simulator(tmp_path: Path) -> None:
    """The check predicts readings from orthod's nominal geometry, not the simulator's."""
    campaign = (ROOT / "configs" / "campaign-demo.yaml").read_text(encoding="utf-8")
    bench = ROOT / "configs" / "bench-hardware-zaber.yaml"
    lines = [f"bench: {bench}" if ln.startswith("bench:") else ln for ln in campaign.splitlines()]
    path = tmp_path / "campaign.yaml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    loaded = _loaded_by_command("check", str(path))
    assert "orthod.campaign.nominal" in loaded
    assert [m for m in loaded if m.startswith("sim_backends")] == []


def test_check_loads_neither_the_daemon_nor_the_report_nor_a_bus() -> None:
    loaded = _loaded_by_command("check", "configs/campaign-demo.yaml")
    assert "orthod.campaign.plan" in loaded
    assert _heavy(loaded) == []
    assert not [m for m in loaded if m.split(".")[0] in ("serial", "pymodbus")]
