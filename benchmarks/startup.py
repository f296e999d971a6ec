"""Start-up time of the command line: whole processes, against ``import typer``.

Each command loads only what it uses (``orthod.cli.main`` registers its heavier
sub-commands lazily), so a command's start-up is the interpreter, typer and
the modules of that command. Measured in the same run, interleaved so that a
change in the machine's load hits every command alike:

- baseline: ``python -c "import typer"`` (the floor a typer CLI can reach);
- ``orthod --version``;
- ``orthod check configs/campaign-demo.yaml`` (loads and validates the
  campaign and its simulated bench, plans and predicts every point);
- ``orthod devices read configs/bench-sim.yaml`` (opens the simulated bench
  and reads every device once).

Prints the median and minimum wall time of each (seconds) and the ratio of
medians to the baseline. Targets: ``--version`` within 2× of the baseline,
``check`` of the demo under 1 s on an idle machine. Not a timed test.

    python benchmarks/startup.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable

COMMANDS: dict[str, list[str]] = {
    "import typer": [PY, "-c", "import typer"],
    "orthod --version": [PY, "-m", "orthod.cli.main", "--version"],
    "orthod check demo": [PY, "-m", "orthod.cli.main", "check", "configs/campaign-demo.yaml"],
    "orthod devices read sim": [
        PY,
        "-m",
        "orthod.cli.main",
        "devices",
        "read",
        "configs/bench-sim.yaml",
    ],
}


#: exit codes that mean the command did its whole job (the simulated stage sits at
#: home, where the sensors are out of range: `devices read` reads, says so, exits 1)
EXPECTED_EXIT = {"orthod devices read sim": (0, 1)}


def wall_s(name: str, cmd: list[str]) -> float:
    """Wall time of one whole process, s; it must end as expected."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    elapsed = time.perf_counter() - t0
    if proc.returncode not in EXPECTED_EXIT.get(name, (0,)):
        raise SystemExit(f"{name}: exit {proc.returncode}: {proc.stderr.decode()[-500:]}")
    return elapsed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="runs of each command")
    args = ap.parse_args()
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for name, cmd in COMMANDS.items():  # warm the file cache and the bytecode
        wall_s(name, cmd)
    for _ in range(args.repeats):
        for name, cmd in COMMANDS.items():
            times[name].append(wall_s(name, cmd))
    base = statistics.median(times["import typer"])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"whole-process start-up, {args.repeats} runs each, interleaved; load average {load:.2f}")
    print(f"{'command':<26}{'median / s':>12}{'min / s':>10}{'ratio':>8}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:<26}{med:>12.3f}{min(ts):>10.3f}{med / base:>8.2f}")
    print("ratio = median / median of `python -c 'import typer'` in this run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
