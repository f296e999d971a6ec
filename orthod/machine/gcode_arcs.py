"""G2/G3 arcs as points along them: the centre of an R arc, the sweep, the chords.

Pure geometry in the program's true frame (mm): the rewriter
(:mod:`orthod.machine.gcode_rewriter`) resolves units, offsets and the
plane before, and commands and writes the points after. What cannot be an arc
raises :class:`ArcError`, which the rewriter turns into a refusal naming the
line.
"""

from __future__ import annotations

import math

import numpy as np

#: chords of one arc: a million lines of output per arc line is no program
MAX_CHORDS = 1_000_000
#: turns (P) of one helical arc
MAX_TURNS = 10_000


class ArcError(ValueError):
    """An arc that cannot be drawn (its reason is the message)."""


#: GRBL 1.1's arc end-point rule (gcode.c, gc_execute_line, the offset-mode
#: arc checks): with Δr = |end radius − start radius| about the centre, an arc is
#: refused with error:33 ("invalid target") when Δr > 0.005 mm and either
#: Δr > 0.5 mm or Δr > 0.1 % of the start radius. orthod applies it to every
#: program it rewrites (whatever the controller): an end that far off its
#: circle is a mistake in the program, not an arc to draw.
ARC_END_MIN_MM = 0.005
ARC_END_MAX_MM = 0.5
ARC_END_REL = 0.001


def end_off_circle(r_start: float, r_end: float) -> bool:
    """GRBL's rule: is the end (radius ``r_end`` about the centre, mm) too far off
    the circle through the start (radius ``r_start``)?"""
    dr = abs(r_end - r_start)
    return dr > ARC_END_MIN_MM and (dr > ARC_END_MAX_MM or dr > ARC_END_REL * r_start)


def radius_centre(
    sa: float, sb: float, ea: float, eb: float, radius: float, clockwise: bool
) -> tuple[float, float]:
    """The centre (a, b) of the R form's arc from (sa, sb) to (ea, eb), in the plane's axes.

    R > 0 is the short way round, R < 0 the long way (RS274NGC).
    """
    da, db = ea - sa, eb - sb
    chord = math.hypot(da, db)
    if chord < 1e-9:
        raise ArcError("an R arc cannot be a full circle (give I, J, K)")
    half = chord / 2
    if half > abs(radius) + 1e-6:
        raise ArcError(f"R {abs(radius):.4f} mm is shorter than half the chord")
    h = math.sqrt(max(radius * radius - half * half, 0.0))
    # Counter-clockwise with the centre on the chord's left is the short way round.
    side = 1.0 if (not clockwise) == (radius > 0) else -1.0
    la, lb = -db / chord, da / chord
    return sa + da / 2 + side * h * la, sb + db / 2 + side * h * lb


def arc_points(
    start: tuple[float, float, float],
    end: tuple[float, float, float],
    centre: tuple[float, float],
    plane: tuple[int, int, int],
    *,
    clockwise: bool,
    full: bool,
    turns: float,
    chord_tol_mm: float,
) -> np.ndarray:
    """The points (n + 1, 3) from ``start`` to exactly ``end`` whose chords stay
    within ``chord_tol_mm`` of the arc (helical along the plane's normal).

    ``plane`` (a, b, normal) axis indices; ``centre`` in (a, b); ``full``: an
    I/J/K arc ending where it starts is a whole circle; ``turns`` the P word.
    Refused: zero radius, an end point off its circle by GRBL's rule
    (:func:`end_off_circle`), P not a whole number ≥ 1.
    """
    ia, ib, inorm = plane
    ca, cb = centre
    sa, sb = start[ia], start[ib]
    ea, eb = end[ia], end[ib]
    r0 = math.hypot(sa - ca, sb - cb)
    r1 = math.hypot(ea - ca, eb - cb)
    if r0 < 1e-9:
        raise ArcError("an arc of zero radius")
    if end_off_circle(r0, r1):
        raise ArcError(
            f"the arc's end point is {abs(r1 - r0):.4f} mm off its circle (radius "
            f"{r0:.4f} mm at the start, {r1:.4f} mm at the end); GRBL refuses an end "
            f"more than {ARC_END_MIN_MM:g} mm and either {ARC_END_MAX_MM:g} mm or "
            f"{ARC_END_REL * 100:g} % of the radius off (error:33)"
        )
    t0 = math.atan2(sb - cb, sa - ca)
    t1 = math.atan2(eb - cb, ea - ca)
    if clockwise:
        sweep = -((t0 - t1) % (2 * math.pi))
        if full or sweep == 0.0:
            sweep = -2 * math.pi
    else:
        sweep = (t1 - t0) % (2 * math.pi)
        if full or sweep == 0.0:
            sweep = 2 * math.pi
    if turns < 1 or not float(turns).is_integer():
        raise ArcError("P (turns) of an arc must be a whole number ≥ 1")
    if turns > MAX_TURNS:
        raise ArcError(f"P {turns:g}: more than {MAX_TURNS} turns in one arc")
    sweep += math.copysign(2 * math.pi * (turns - 1), sweep)
    rmax = max(r0, r1)
    if rmax <= chord_tol_mm:
        n = 1
    else:
        step = 2 * math.acos(1 - chord_tol_mm / rmax)
        chords = abs(sweep) / step if step > 0 else math.inf
        if not chords <= MAX_CHORDS:
            # the output would be this many lines: an arc of a huge radius (I1e11) or
            # a tolerance finer than the arithmetic (1e-300) is refused, not written
            raise ArcError(
                f"the arc (radius {rmax:.6g} mm) needs more than {MAX_CHORDS} chords at "
                f"{chord_tol_mm:g} mm: a larger --tolerance-mm, or check I, J, K, R and P"
            )
        n = max(1, math.ceil(chords))
    f = np.arange(1, n + 1) / n
    phi = t0 + sweep * f
    rad = r0 + (r1 - r0) * f
    pts = np.empty((n + 1, 3))
    pts[0] = start
    pts[1:, ia] = ca + rad * np.cos(phi)
    pts[1:, ib] = cb + rad * np.sin(phi)
    pts[1:, inorm] = start[inorm] + (end[inorm] - start[inorm]) * f
    pts[-1] = end  # exactly the programmed end: no drift into the next line
    return pts
