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

Prints, for each, the median and minimum wall time and the median CPU time
(user + sys of the child, which a loaded machine inflates less than the wall
time) in seconds, and the ratios of the medians to the baseline's, with the
load average. Targets (issue 22): ``--version`` within 1.2× of the baseline;
``check`` of the demo under 0.5 s on an idle machine (on a loaded one its CPU
time is the better guide). The children write their bytecode (as an
installed package has it), whatever ``PYTHONDONTWRITEBYTECODE`` says: the
warm-up run compiles, the counted runs do not. Not a timed test.

    python benchmarks/startup.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import os
import resource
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


#: the children's environment: bytecode written and read, as installed
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_s(name: str, cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU time of one whole process, s; it must end as expected."""
    c0 = _children_cpu_s()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    elapsed = time.perf_counter() - t0
    cpu = _children_cpu_s() - c0
    if proc.returncode not in EXPECTED_EXIT.get(name, (0,)):
        raise SystemExit(f"{name}: exit {proc.returncode}: {proc.stderr.decode()[-500:]}")
    return elapsed, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="runs of each command")
    args = ap.parse_args()
    wall: dict[str, list[float]] = {name: [] for name in COMMANDS}
    cpu: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for name, cmd in COMMANDS.items():  # warm the file cache and the bytecode
        run_s(name, cmd)
    load0 = os.getloadavg()[0]
    for _ in range(args.repeats):
        for name, cmd in COMMANDS.items():
            w, c = run_s(name, cmd)
            wall[name].append(w)
            cpu[name].append(c)
    load1 = os.getloadavg()[0]
    base_wall = statistics.median(wall["import typer"])
    base_cpu = statistics.median(cpu["import typer"])
    print(
        f"whole-process start-up, {args.repeats} runs each, interleaved; "
        f"load average {load0:.2f} at the start, {load1:.2f} at the end "
        f"({os.cpu_count()} CPUs)"
    )
    print(
        f"{'command':<26}{'wall med':>10}{'wall min':>10}{'cpu med':>10}"
        f"{'wall ratio':>12}{'cpu ratio':>11}"
    )
    for name in COMMANDS:
        w, c = statistics.median(wall[name]), statistics.median(cpu[name])
        print(
            f"{name:<26}{w:>10.3f}{min(wall[name]):>10.3f}{c:>10.3f}"
            f"{w / base_wall:>12.2f}{c / base_cpu:>11.2f}"
        )
    print("times in s; ratio = median / median of `python -c 'import typer'` in this run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
