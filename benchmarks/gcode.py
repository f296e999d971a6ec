"""``orthod compensate`` on a long program: lines per second and peak memory.

A synthetic program (default 1 000 000 lines: G1 moves in a 50 mm box with an
arc every 50 lines, comments, spindle and feed words) is written to a temp
directory, then in the same run:

- baseline: a plain line copy of the same file (read a line, write it), the
  floor that Python's text I/O sets;
- orthod: ``orthod compensate`` of the same file into a file (each in a fresh
  subprocess, so that its peak RSS is its own).

Prints input lines per CPU second of each (CPU time: the 2 shared cores of
a CI machine make wall time depend on the neighbours), the ratio, the output size and each run's
peak RSS; the program is also rewritten at a tenth of the size, to show that
memory does not grow with the program (streaming). Not a timed test.

    .venv/bin/python benchmarks/gcode.py [--lines 1000000]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

COPY = """
import resource, sys, time
t0 = time.process_time()
with open(sys.argv[1], encoding="utf-8") as src, open(sys.argv[2], "w", encoding="utf-8") as dst:
    for line in src:
        dst.write(line)
dt = time.process_time() - t0
print(dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

REWRITE = """
import resource, sys, time
from pathlib import Path
from orthod.machine.gcode import rewrite_file
from orthod.machine.transform import load_compensation
comp = load_compensation(sys.argv[3])
t0 = time.process_time()
stats = rewrite_file(comp, Path(sys.argv[1]), Path(sys.argv[2]), tolerance_mm=0.001)
dt = time.process_time() - t0
print(dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, stats.lines_out, stats.chords)
"""


def write_program(path: Path, lines: int) -> None:
    """A program of ``lines`` lines inside x, y ∈ [5, 45], z ∈ [5, 20] mm."""
    with path.open("w", encoding="utf-8") as fh:
        fh.write(
            "(benchmark program)\nG21 G90 G17 G94\nG0 Z20\nG0 X25 Y25\nG1 Z10 F600\nM3 S1000\n"
        )
        n = 6
        x, y = 25.0, 25.0
        k = 0
        while n < lines - 1:
            k += 1
            if k % 50 == 0:
                # a half circle of 2 mm radius back and forth: 2 chords per degree or so
                fh.write(f"G2 X{x + 4:.4f} Y{y:.4f} I2 J0 ; arc {k}\n")
                fh.write(f"G3 X{x:.4f} Y{y:.4f} I-2 J0\n")
                n += 2
                continue
            a = 0.01 * k
            x = 25 + 15 * math.cos(a)
            y = 25 + 15 * math.sin(1.3 * a)
            fh.write(f"G1 X{x:.4f} Y{y:.4f} F{600 + (k % 7) * 50}\n")
            n += 1
        fh.write("M30\n")


def run(code: str, *args: str) -> list[float]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, check=True
    ).stdout
    return [float(v) for v in out.split()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=1_000_000)
    args = ap.parse_args()
    from compensation_helpers import make_run

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        run_dir = make_run(root, {"xy": 89.85, "xz": 90.12, "yz": 89.93})
        results = {}
        for lines in (args.lines // 10, args.lines):
            src = root / f"p{lines}.gcode"
            t0 = time.perf_counter()
            write_program(src, lines)
            gen = time.perf_counter() - t0
            copy_s, copy_rss = run(COPY, str(src), str(root / "copy.gcode"))
            rw_s, rw_rss, out_lines, chords = run(
                REWRITE, str(src), str(root / "out.gcode"), str(run_dir)
            )
            results[lines] = {
                "input_MB": src.stat().st_size / 1e6,
                "output_MB": (root / "out.gcode").stat().st_size / 1e6,
                "output_lines": int(out_lines),
                "chords": int(chords),
                "copy_lines_per_s": lines / copy_s,
                "compensate_lines_per_s": lines / rw_s,
                "slowdown_vs_copy": rw_s / copy_s,
                "copy_peak_rss_MB": copy_rss / 1024,
                "compensate_peak_rss_MB": rw_rss / 1024,
                "generate_s": gen,
            }
        for lines, r in results.items():
            print(
                f"{lines:>9} lines ({r['input_MB']:.1f} MB in, {r['output_MB']:.1f} MB / "
                f"{r['output_lines']} lines out, {r['chords']} chords): "
                f"copy {r['copy_lines_per_s']:,.0f} lines/s, compensate "
                f"{r['compensate_lines_per_s']:,.0f} lines/s ({r['slowdown_vs_copy']:.1f}× the copy's "
                f"time); peak RSS copy {r['copy_peak_rss_MB']:.0f} MB, compensate "
                f"{r['compensate_peak_rss_MB']:.0f} MB"
            )
        small, big = results[args.lines // 10], results[args.lines]
        print(
            f"peak RSS at {args.lines} lines / at {args.lines // 10}: "
            f"{big['compensate_peak_rss_MB'] / small['compensate_peak_rss_MB']:.2f} (streaming: ≈ 1)"
        )
        print(json.dumps(results))


if __name__ == "__main__":
    main()
