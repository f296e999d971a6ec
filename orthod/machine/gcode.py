"""A streaming G-code reader and rewriter: ``orthod compensate`` (docs/reference.md §9).

This module streams a program file through the rewriter; the parts live in
``gcode_syntax`` (reading a line: comments, checksums, words, the code
tables), ``gcode_rewriter`` (the modal state and the commanded moves) and
``gcode_arcs`` (arcs as chords). Their public names are importable from here.

Every motion end point r — in mm, after units (G20/G21), distance mode
(G90/G91), G92 offsets and the plane — is commanded as o + C·(r − o); G2/G3
arcs (I/J/K and R forms, G17/G18/G19, helical, P turns) become G1 chords within
the tolerance of the true arc; each feed move's F is scaled so that the true
tool speed (along the programmed path, in O-XGH) is the programmed one.

The output is absolute millimetres (``G21 G90`` at its top): the input's
G20/G21, G90/G91, G90.1/G91.1 and G92 are applied by the rewriter and left
out (as a comment). Coordinates are taken as the run's machine coordinates
(no work offset, as the run measured): the travel check assumes so.

What is refused (exit 2 naming the line), because rewriting it safely needs
knowledge the program does not carry:

- canned cycles (G73, G76, G81–G89), probing (G38.x), threading, polar,
  rotation, scaling, cutter radius compensation (G41/G42), tool length
  offsets (G43), work offsets other than G54 (G55–G59.x, G10 L2/L20);
- G28/G30 with axis words that move (their intermediate point), unless the
  move is null (``G91 G28 Z0``): those pass, and the axes they home become
  unknown;
- axes other than X, Y, Z in a move (A, B, C, U, V, W, E): for a 3-D
  printer's extruder use the firmware's own skew correction (``orthod export``);
- a feed move (G1/G2/G3), a relative move or a G92 while an axis it needs has
  no known position: at the start, and after anything whose effect on the
  position orthod cannot know — G28/G30, G29, a GRBL ``$`` command, a named
  (Klipper/RRF) command, a subprogram or macro call (M98, M99, G65, an
  O-word, M24/M32 starting an SD file); the refusal names the line that lost
  the position. An absolute move naming X, Y and Z makes it known again. A
  rapid G0 that names only axes whose command is known (Z alone, then Y and
  Z, …) passes: C is upper triangular, so the Z command depends on z only,
  Y's on y and z; and every known axis whose command changes is commanded
  with it (``G0 Z10 / G0 Y20 / G0 Z40`` writes Y again with the Z40);
- G66/G66.1 (a modal macro call);
- F ≤ 0 (GRBL: error:4 negative value, error:22 at F0);
- an arc with both R and I/J/K (GRBL: error:36, unused words); an arc whose
  end point is off its circle by GRBL's rule (gcode.c: more than 0.005 mm and
  either 0.5 mm or 0.1 % of the radius; error:33); an R arc whose chord is
  longer than 2R;
- control flow and expressions (RepRapFirmware meta commands, ``#`` params).

Line numbers and checksums: a line with a ``*checksum`` is verified (a
mismatch is refused) and its N and checksum are dropped from every line it
becomes, since arcs become many lines and the sender numbers what it sends;
a line without one keeps its N on the first line it becomes.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from orthod.errors import UserInputError
from orthod.machine.gcode_rewriter import GcodeRefused, Rewriter, RewriteStats
from orthod.machine.gcode_syntax import split_comments
from orthod.machine.transform import RunCompensation
from orthod.safe_read import open_text

__all__ = [
    "GcodeRefused",
    "RewriteStats",
    "Rewriter",
    "rewrite_file",
    "rewrite_stream",
    "split_comments",
]


def rewrite_stream(
    rewriter: Rewriter,
    src: Iterable[str],
    dst: IO[str],
    *,
    total_bytes: int | None = None,
    progress: IO[str] | None = None,
) -> RewriteStats:
    """Stream src → dst through the rewriter; progress on ``progress`` every ~2 s."""
    out = rewriter.header()
    dst.write("\n".join(out) + "\n")
    stats = rewriter.stats
    stats.lines_out += len(out)
    done = 0
    last = time.monotonic()
    buf: list[str] = []
    for number, raw in enumerate(src, start=1):
        lines = rewriter.feed_line(number, raw)
        buf.extend(lines)
        if len(buf) >= 4096:
            stats.lines_out += len(buf)
            dst.write("\n".join(buf) + "\n")
            buf.clear()
        done += len(raw)
        if progress is not None and number % 8192 == 0 and time.monotonic() - last > 2.0:
            last = time.monotonic()
            pct = f" ({100 * done / total_bytes:.0f} %)" if total_bytes else ""
            progress.write(f"compensate: {number} lines, {done / 1e6:.1f} MB{pct}\n")
            progress.flush()
    if buf:
        stats.lines_out += len(buf)
        dst.write("\n".join(buf) + "\n")
    return stats


#: the longest line a program may have, characters (controllers take 80 to 256)
MAX_LINE_CHARS = 64 * 1024


def bounded_lines(src: IO[str], source: str) -> Iterator[str]:
    """The lines of ``src``, each read with a bound: a file of one endless line
    (no newline in a gigabyte) is refused at :data:`MAX_LINE_CHARS`, not loaded."""
    number = 0
    while True:
        line = src.readline(MAX_LINE_CHARS + 1)
        if not line:
            return
        number += 1
        if len(line) > MAX_LINE_CHARS:
            raise UserInputError(
                f"{source}:{number}: a line of more than {MAX_LINE_CHARS} characters: "
                "not a G-code program"
            )
        yield line


def rewrite_file(
    comp: RunCompensation,
    program: Path,
    output: Path | None,
    *,
    tolerance_mm: float = 0.001,
    origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
    progress: IO[str] | None = None,
) -> RewriteStats:
    """Rewrite ``program`` into ``output`` (atomically: a temp file renamed at the
    end, nothing left on refusal) or stdout."""
    program = Path(program)
    # bounded: a FIFO or a device is refused, not waited on or read forever
    src, size = open_text(program, "program")
    rewriter = Rewriter(comp, tolerance_mm=tolerance_mm, origin_mm=origin_mm, source=str(program))
    big = size > 20_000_000
    lines = bounded_lines(src, str(program))
    with src:
        try:
            if output is None:
                return rewrite_stream(
                    rewriter,
                    lines,
                    sys.stdout,
                    total_bytes=size,
                    progress=progress if big else None,
                )
            output = Path(output)
            tmp = output.with_name(f".{output.name}.{os.getpid()}.tmp")
            try:
                with tmp.open("w", encoding="utf-8", newline="\n") as dst:
                    stats = rewrite_stream(
                        rewriter, lines, dst, total_bytes=size, progress=progress if big else None
                    )
                os.replace(tmp, output)
            except OSError as exc:
                raise UserInputError(f"{output}: cannot write the output: {exc.strerror}") from None
            finally:
                if tmp.exists():
                    tmp.unlink()
            return stats
        except UnicodeDecodeError as exc:
            raise UserInputError(f"{program}: not a text file ({exc.reason})") from None
