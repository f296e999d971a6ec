"""The G-code rewriter: one program's modal state, and each motion commanded as o + C·(r − o).

:class:`Rewriter` reads a program line by line (:mod:`orthod.machine.gcode_syntax`
splits the words), applies units, distance modes, G92 offsets and the plane
to find each end point r in mm, refuses what it cannot rewrite safely, and
writes the stage command with F scaled for the true tool speed; arcs become
chords (:mod:`orthod.machine.gcode_arcs`). What passes and what is
refused, and why: :mod:`orthod.machine.gcode`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from drivers.base import TRAVEL_TOLERANCE_MM, outside_travel
from orthod import __version__
from orthod.errors import UserInputError
from orthod.machine.gcode_arcs import ArcError, arc_points, radius_centre
from orthod.machine.gcode_syntax import (
    AFTER_MOTION_M,
    GROUPS,
    MOTION,
    PASS_G,
    PLANES,
    REFUSED_G,
    code_key,
    read_block,
    split_comments,
    strip_checksum,
)
from orthod.machine.transform import RunCompensation

INCH_MM = 25.4


class GcodeRefused(UserInputError):
    """A line orthod cannot rewrite safely (exit 2), naming the file and line."""


@dataclass
class RewriteStats:
    lines_in: int = 0
    lines_out: int = 0
    moves: int = 0
    arcs: int = 0
    chords: int = 0


@dataclass
class _Line:
    number: int
    text: str


def _known(v: list[float | None]) -> tuple[float, float, float] | None:
    """A position as a tuple when every axis is known."""
    x, y, z = v
    if x is None or y is None or z is None:
        return None
    return (x, y, z)


class Rewriter:
    """Rewrites one program, line by line; keeps only the modal state."""

    def __init__(
        self,
        comp: RunCompensation,
        *,
        tolerance_mm: float = 0.001,
        origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
        source: str = "<program>",
    ) -> None:
        self.comp = comp
        self.source = source
        self.tolerance_mm = tolerance_mm
        c = comp.matrix
        self.c = [[float(c[i][j]) for j in range(3)] for i in range(3)]
        self.c_np = np.array(self.c)
        self.o = tuple(float(v) for v in origin_mm)
        # Output rounding must not eat the chord tolerance: a few % of it at most.
        self.decimals = max(4, math.ceil(-math.log10(tolerance_mm / 20)))
        m_norm = float(max(1.0, sum(abs(v) for v in comp.axes.ravel()) / 3))
        rounding = 0.5 * 10.0**-self.decimals * math.sqrt(3) * m_norm
        self.chord_tol = tolerance_mm - 2 * rounding
        self.travel = comp.travel_mm
        # the stage's own travel rule (drivers.base): a command the rewriter lets
        # through is one the stage accepts
        self._box = (
            [
                (lo - TRAVEL_TOLERANCE_MM, hi + TRAVEL_TOLERANCE_MM)
                for lo, hi in (self.travel[a] for a in "xyz")
            ]
            if self.travel is not None
            else []
        )
        # modal state
        self.units = 1.0
        self.relative = False
        self.arc_absolute = False
        self.plane = PLANES["17"]
        self.motion: int | None = None
        self.inverse_time = False
        self.feed: float | None = None  # mm/min (or 1/min with G93)
        self.g92 = [0.0, 0.0, 0.0]
        self.pos: list[float | None] = [None, None, None]  # r, mm, machine frame
        #: the stage command last written per axis (mm; None: never, or lost), so
        #: a partial G0 re-commands every known axis whose command changes
        self.q: list[float | None] = [None, None, None]
        #: why the position is unknown (the line that lost it), for the refusals
        self.lost_at = "the program's start"
        self.said_numbers = False
        self.stats = RewriteStats()

    # -- output helpers ------------------------------------------------------
    def header(self) -> list[str]:
        c = self.c
        rows = "; ".join(" ".join(f"{v:+.9f}" for v in row) for row in c)
        return [
            f"; orthod {__version__} compensate: {self.source} rewritten for the measured stage",
            f"; run {self.comp.run} ({self.comp.source})",
            f"; C = [{rows}]; command = o + C·(r − o), o = "
            f"({', '.join(f'{v:g}' for v in self.o)}) mm",
            f"; arcs as G1 chords within {self.tolerance_mm:g} mm; F scaled per segment so "
            "the true tool speed is the programmed one",
            "; absolute millimetres from here on (the input's G20/G91/G92 applied by orthod)",
            "G21 G90",
        ]

    def _num(self, v: float) -> str:
        s = f"{v:.{self.decimals}f}"
        if "." in s:
            s = s.rstrip("0").rstrip(".")
        return "0" if s in ("-0", "") else s

    def _refuse(self, line: _Line, why: str) -> GcodeRefused:
        return GcodeRefused(f"{self.source}:{line.number}: {line.text.strip()!r}: {why}")

    def _command(self, r: tuple[float, float, float]) -> tuple[float, float, float]:
        """o + C·(r − o) for a fully known r (C upper triangular)."""
        (c00, c01, c02), (_, c11, c12), (_, _, c22) = self.c
        ox, oy, oz = self.o
        dx, dy, dz = r[0] - ox, r[1] - oy, r[2] - oz
        return (ox + c00 * dx + c01 * dy + c02 * dz, oy + c11 * dy + c12 * dz, oz + c22 * dz)

    def _check_travel(self, line: _Line, q: Iterable[float | None]) -> None:
        if self.travel is None:
            return
        box = self._box
        known = [v for v in q if v is not None]
        if len(known) == len(box) and all(
            lo <= v <= hi for v, (lo, hi) in zip(known, box, strict=True)
        ):
            return
        # an axis not yet known (None) is not checked: put it mid-travel
        known = [
            (lo + hi) / 2 if v is None else v
            for v, (lo, hi) in zip(q, (self.travel[a] for a in "xyz"), strict=True)
        ]
        for axis, v, (lo, hi) in outside_travel(known, self.travel)[:1]:
            raise self._refuse(
                line,
                f"the stage command {axis}={v:.4f} mm is outside travel_mm.{axis} "
                f"[{lo:g}, {hi:g}] of bench {self.comp.bench!r} (run {self.comp.run})",
            )

    def _speed_ratio(self, a: tuple[float, ...], b: tuple[float, ...]) -> float:
        """|C·Δr| / |Δr|: stage path length per mm of true path."""
        d = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
        true = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if true == 0.0:
            return 1.0
        (c00, c01, c02), (_, c11, c12), (_, _, c22) = self.c
        q = (c00 * d[0] + c01 * d[1] + c02 * d[2], c11 * d[1] + c12 * d[2], c22 * d[2])
        return math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]) / true

    def _move_line(self, g: int, q: tuple[float, float, float], feed: float | None) -> str:
        """One output move to the stage command q (mm), fixed decimals."""
        d = self.decimals
        if feed is None:
            return f"G{g} X{q[0]:.{d}f} Y{q[1]:.{d}f} Z{q[2]:.{d}f}"
        return f"G{g} X{q[0]:.{d}f} Y{q[1]:.{d}f} Z{q[2]:.{d}f} F{feed:.3f}"

    # -- one line ------------------------------------------------------------
    def feed_line(self, number: int, raw: str) -> list[str]:
        """The output lines for one input line (without line endings)."""
        self.stats.lines_in += 1
        line = _Line(number, raw)
        text = raw.rstrip("\r\n")
        stripped = text.strip()
        if not stripped or stripped == "%":
            return [text]
        try:
            code, comments = split_comments(text)
        except ValueError as exc:
            raise self._refuse(line, str(exc)) from None
        out_prefix: list[str] = []
        try:
            code, checksummed = strip_checksum(code)
        except ValueError as exc:
            raise self._refuse(line, str(exc)) from None
        if checksummed and not self.said_numbers:
            self.said_numbers = True
            out_prefix.append(
                "; orthod: line numbers and checksums dropped (arcs become many lines; "
                "the sender numbers what it sends)"
            )
        body = code.strip()
        if not body:
            return [*out_prefix, text if not checksummed else comments]
        try:
            kind, words, label, what = read_block(body)
        except ValueError as exc:
            raise self._refuse(line, str(exc)) from None
        if kind == "moves-unseen":
            # a GRBL $ command (homing, jogging), a named command (Klipper macro,
            # RRF), a subprogram or macro call: it passes, but may move where
            # orthod cannot follow, so every later move that needs a coordinate
            # is refused until an absolute move names it again
            self._lose_position(line, what)
            return [*out_prefix, text]
        if kind == "text":
            return [*out_prefix, text]
        keep_label = label and not checksummed
        lines = self._execute(line, words)
        if not lines:
            # all of it (units, distance mode, G92, F) is applied by orthod from here on
            lines = [f"; {body} (applied by orthod)"]
        if keep_label:
            lines[0] = f"{label} {lines[0]}".rstrip()
        if comments:
            lines[0] = f"{lines[0]} {comments}".strip()
        return [*out_prefix, *lines]

    def _lose_position(self, line: _Line, what: str, axes: str = "XYZ") -> None:
        """The position of ``axes`` is unknown after ``line`` (``what`` it is)."""
        for a in axes:
            i = "XYZ".index(a)
            self.pos[i] = self.q[i] = None
        self.lost_at = f"line {line.number}: {what}"

    def _unknown_note(self) -> str:
        return f"; the position is unknown since {self.lost_at}"

    def _set_feed(self, line: _Line, value: float) -> None:
        """F in the program's units (or 1/min under G93); a feed must be positive.

        GRBL refuses a negative F (error:4, gcode.c's negative-value check) and
        moves nothing at F0 (error:22, feed rate undefined); no controller moves
        along a path at a rate ≤ 0, and the scaled F would be meaningless.
        """
        if not value > 0:
            raise self._refuse(line, f"F{value:g}: a feed rate must be positive (mm/min)")
        self.feed = value if self.inverse_time else value * self.units

    def _fast_linear(self, line: _Line, words: list[tuple[str, str]]) -> list[str] | None:
        """The common line, ``G0/G1 X… Y… Z… F…`` and nothing else, without the
        general machinery; None when the line is anything else."""
        g = self.motion
        seen_g = False
        axes: dict[str, float] = {}
        feed = None
        for letter, value in words:
            if letter in "XYZ":
                if letter in axes:
                    return None
                axes[letter] = float(value)
            elif letter == "G":
                if seen_g or value not in ("0", "1", "00", "01"):
                    return None
                seen_g = True
                g = int(value)
            elif letter == "F":
                feed = float(value)
            else:
                return None
        if g not in (0, 1) or not axes:
            return None
        self.motion = g
        if feed is not None:
            self._set_feed(line, feed)
        return self._linear(line, g, axes, False)

    def _execute(self, line: _Line, words: list[tuple[str, str]]) -> list[str]:
        fast = self._fast_linear(line, words)
        if fast is not None:
            return fast
        gs: list[str] = []
        ms: list[str] = []
        params: dict[str, float] = {}
        order: list[tuple[str, str]] = []  # non-G/M words as written, for pass-through
        for letter, value in words:
            L = letter.upper()
            if L == "G":
                gs.append(code_key(value))
            elif L == "M":
                ms.append(value)
            else:
                if L in params:
                    raise self._refuse(line, f"{L} given twice")
                params[L] = float(value)
                order.append((L, value))
        if "N" in params and not any(code_key(v) == "110" for v in ms):
            raise self._refuse(line, "a line number that is not the first word")
        for group, members in GROUPS.items():
            hits = [g for g in gs if g in members]
            if len(hits) > 1:
                raise self._refuse(line, f"two {group} codes (G{' G'.join(hits)})")
        passed_g: list[str] = []
        motion: int | None = None
        g92: str | None = None
        home: str | None = None
        machine = False
        for g in gs:
            if g in REFUSED_G:
                raise self._refuse(line, f"G{g} is {REFUSED_G[g]}: orthod cannot rewrite it safely")
            if g in MOTION:
                motion = MOTION[g]
            elif g == "80":
                self.motion = None
                passed_g.append(g)
            elif g in PLANES:
                self.plane = PLANES[g]
            elif g in ("20", "21"):
                self.units = INCH_MM if g == "20" else 1.0
            elif g in ("90", "91"):
                self.relative = g == "91"
            elif g in ("90.1", "91.1"):
                self.arc_absolute = g == "90.1"
            elif g in ("92", "92.1"):
                g92 = g
            elif g in ("28", "30"):
                home = g
            elif g == "53":
                machine = True
            elif g == "10":
                if params.get("L") in (2.0, 20.0):
                    raise self._refuse(line, "G10 L2/L20 sets a work offset orthod cannot see")
                passed_g.append(g)
            elif g in PASS_G:
                if g == "93":
                    self.inverse_time = True
                elif g in ("94", "95"):
                    self.inverse_time = False
                elif g == "29":
                    self._lose_position(line, "G29 probes the bed, moving on its own")
                passed_g.append(g)
            else:
                raise self._refuse(line, f"G{g} is not a code orthod knows how to rewrite")
        before = [f"G{g}" for g in passed_g] + [
            f"M{v}" for v in ms if float(v) not in AFTER_MOTION_M
        ]
        after = [f"M{v}" for v in ms if float(v) in AFTER_MOTION_M]
        if "F" in params:
            self._set_feed(line, params.pop("F"))
        axes = {a: params.pop(a) for a in "XYZ" if a in params}
        extra = [a for a in "EABCUVW" if a in params]
        is_arc = (motion if motion is not None else self.motion) in (2, 3) and (
            axes or any(k in params for k in "IJKR")
        )
        consumed = set("XYZF") | (set("IJKRP") if is_arc else set())
        if g92 is not None:
            consumed.add("E")
        before += [f"{L}{v}" for L, v in order if L not in consumed]
        out: list[str] = []
        if g92 is not None:
            if motion is not None or home is not None:
                raise self._refuse(line, "G92 with a motion on the same line")
            if "E" in params:
                before.append(f"G92 E{self._num(params.pop('E'))}")
            self._set_g92(line, g92, axes)
            return [" ".join(before)] if before else []
        if home is not None:
            return [*self._home(line, home, axes, before), *after]
        if extra and (axes or motion is not None or self.motion is not None):
            raise self._refuse(
                line,
                f"axis {', '.join(extra)} in a move: orthod rewrites X, Y, Z only "
                "(for a 3-D printer use the firmware's skew correction: orthod export)",
            )
        if motion is not None:
            self.motion = motion
        if not axes and not is_arc:
            if motion is not None and motion in (2, 3):
                raise self._refuse(line, "an arc without I, J, K or R")
            return [" ".join(before), *after] if before or after else []
        if self.motion is None:
            raise self._refuse(line, "coordinates without a motion mode (G0, G1, G2, G3)")
        if machine and (self.relative or self.motion not in (0, 1)):
            raise self._refuse(line, "G53 works with G0/G1 in absolute mode (G90) only")
        if before:
            out.append(" ".join(before))
        if self.motion in (0, 1):
            out += self._linear(line, self.motion, axes, machine)
        else:
            out += self._arc(line, self.motion == 2, axes, params)
        out += after
        return out

    # -- positions ------------------------------------------------------------
    def _target(
        self, line: _Line, axes: dict[str, float], machine: bool = False
    ) -> list[float | None]:
        r = list(self.pos)
        for i, a in enumerate("XYZ"):
            if a not in axes:
                continue
            v = axes[a] * self.units
            if self.relative:
                here = r[i]
                if here is None:
                    raise self._refuse(
                        line,
                        f"a relative move of {a} from a position orthod does not know "
                        f"(unknown since {self.lost_at}); make it known with an absolute "
                        "move naming X, Y and Z first",
                    )
                r[i] = here + v
            else:
                r[i] = v if machine else v + self.g92[i]
        return r

    def _set_g92(self, line: _Line, code: str, axes: dict[str, float]) -> None:
        if code == "92.1":
            # the offsets go, the machine position stays
            self.g92 = [0.0, 0.0, 0.0]
            return
        for i, a in enumerate("XYZ"):
            if a in axes:
                here = self.pos[i]
                if here is None:
                    raise self._refuse(
                        line,
                        f"G92 of {a} at a position orthod does not know (unknown since "
                        f"{self.lost_at})",
                    )
                self.g92[i] = here - axes[a] * self.units

    def _home(self, line: _Line, code: str, axes: dict[str, float], before: list[str]) -> list[str]:
        """G28/G30: through an intermediate point to a stored one. Only a null
        intermediate move needs no rewriting; the homed axes are unknown after."""
        named = [a for a in "XYZ" if a in axes]
        if named:
            null = self.relative and all(axes[a] == 0 for a in named)
            if not null:
                raise self._refuse(
                    line,
                    f"G{code} with axis words moves through a point orthod would have to "
                    f"compensate; use G{code} without them (or G91 G{code} Z0)",
                )
            words = " ".join(f"{a}0" for a in named)
            self._lose_position(line, f"G{code} homes {', '.join(named)}", "".join(named))
            # the output is absolute: say G91 for this line only
            return [" ".join([*before, f"G91 G{code} {words}"]), "G90"]
        self._lose_position(line, f"G{code} homes every axis")
        return [" ".join([*before, f"G{code}"])]

    def _linear(self, line: _Line, g: int, axes: dict[str, float], machine: bool) -> list[str]:
        r = self._target(line, axes, machine)
        self.stats.moves += 1
        prefix = "G53 " if machine else ""
        known = _known(r)
        if known is None:
            if g != 0:
                unknown = ", ".join(a for a, v in zip("XYZ", r, strict=True) if v is None)
                raise self._refuse(
                    line,
                    f"a feed move from a position orthod does not know ({unknown} unknown "
                    f"since {self.lost_at}); make it known with an absolute move naming "
                    "X, Y and Z first",
                )
            qp = self._partial_command(line, r, axes)
            self._check_travel(line, qp)
            self.pos = r
            # every known axis whose command changes is commanded, the named ones
            # always: C couples Y to Z, so a Z move also moves Y's command
            words = " ".join(
                f"{a}{self._num(v)}"
                for i, (a, v) in enumerate(zip("XYZ", qp, strict=True))
                if v is not None and (a in axes or self.q[i] is None or v != self.q[i])
            )
            self.q = qp
            return [f"{prefix}G0 {words}"]
        start = _known(self.pos)
        if g != 0 and start is None:
            unknown = ", ".join(a for a, v in zip("XYZ", self.pos, strict=True) if v is None)
            raise self._refuse(
                line,
                f"a feed move from a position orthod does not know ({unknown} unknown since "
                f"{self.lost_at}); move to an absolute X, Y, Z first (G0)",
            )
        rr = (float(known[0]), float(known[1]), float(known[2]))
        self.pos = list(rr)
        q = self._command(rr)
        self._check_travel(line, q)
        self.q = list(q)
        feed = None
        if g == 1 and self.feed is not None and start is not None:
            feed = self.feed if self.inverse_time else self.feed * self._speed_ratio(start, rr)
        return [prefix + self._move_line(g, q, feed)]

    def _partial_command(
        self, line: _Line, r: list[float | None], axes: dict[str, float]
    ) -> list[float | None]:
        """The command of every axis that depends on known positions only (C is
        upper triangular: Z on z, Y on y and z, X on all three); a named axis
        whose command needs an unknown position is refused."""
        _, (_, c11, c12), (_, _, c22) = self.c
        _, oy, oz = self.o
        q: list[float | None] = [None, None, None]
        if r[2] is not None:
            q[2] = oz + c22 * (r[2] - oz)
        if r[1] is not None and r[2] is not None:
            q[1] = oy + c11 * (r[1] - oy) + c12 * (r[2] - oz)
        since = f"unknown since {self.lost_at}"
        if "Y" in axes and q[1] is None:
            raise self._refuse(line, f"Y's command needs Z's position ({since})")
        if "X" in axes:
            raise self._refuse(line, f"X's command needs Y's and Z's positions ({since})")
        return q

    def _arc(
        self, line: _Line, clockwise: bool, axes: dict[str, float], params: dict[str, float]
    ) -> list[str]:
        s = _known(self.pos)
        if s is None:
            raise self._refuse(
                line,
                f"an arc from a position orthod does not know (unknown since "
                f"{self.lost_at}); move to X, Y, Z first",
            )
        if not any(k in params for k in "IJKR"):
            raise self._refuse(line, "an arc without I, J, K or R")
        if "R" in params and any(k in params for k in "IJK"):
            # RS274/NGC: an arc is given either by R or by its centre; GRBL answers
            # error:36 (the I/J/K words are left unused in radius mode, gcode.c)
            given = ", ".join(k for k in "IJK" if k in params)
            raise self._refuse(
                line, f"an arc with both R and {given}: give either the radius or the centre"
            )
        end = _known(self._target(line, axes))
        assert end is not None  # known start, so every axis of the end is known
        ia, ib, _ = self.plane
        sa, sb = s[ia], s[ib]
        ea, eb = end[ia], end[ib]
        letters = "IJK"
        try:
            if "R" in params:
                radius = params["R"] * self.units
                ca, cb = radius_centre(sa, sb, ea, eb, radius, clockwise)
            else:
                oa = params.get(letters[ia], 0.0) * self.units
                ob = params.get(letters[ib], 0.0) * self.units
                if self.arc_absolute:
                    ca, cb = oa + self.g92[ia], ob + self.g92[ib]
                else:
                    ca, cb = sa + oa, sb + ob
            pts = arc_points(
                s,
                end,
                (ca, cb),
                self.plane,
                clockwise=clockwise,
                full="R" not in params and math.hypot(ea - sa, eb - sb) < 1e-9,
                turns=params.get("P", 1.0),
                chord_tol_mm=self.chord_tol,
            )
        except ArcError as exc:
            raise self._refuse(line, str(exc)) from None
        n = len(pts) - 1
        self.stats.arcs += 1
        self.stats.chords += n
        o = np.asarray(self.o)
        q = o + (pts[1:] - o) @ self.c_np.T
        if self.travel is not None:
            lo, hi = q.min(axis=0), q.max(axis=0)
            if any(lo[i] < self._box[i][0] or hi[i] > self._box[i][1] for i in range(3)):
                bad = next(
                    row
                    for row in q
                    if any(
                        not lo_ <= v <= hi_ for v, (lo_, hi_) in zip(row, self._box, strict=True)
                    )
                )
                self._check_travel(line, tuple(float(v) for v in bad))
        out: list[str] = []
        d = self.decimals
        if self.feed is None:
            out = [f"G1 X{x:.{d}f} Y{y:.{d}f} Z{z:.{d}f}" for x, y, z in q.tolist()]
        else:
            steps = np.diff(pts, axis=0)
            true_len = np.linalg.norm(steps, axis=1)
            if self.inverse_time:
                # the whole arc takes 1/F min; each chord its share of it
                feeds = self.feed * true_len.sum() / np.maximum(true_len, 1e-300)
            else:
                stage_len = np.linalg.norm(steps @ self.c_np.T, axis=1)
                feeds = self.feed * np.where(
                    true_len > 0, stage_len / np.maximum(true_len, 1e-300), 1.0
                )
            out = [
                f"G1 X{x:.{d}f} Y{y:.{d}f} Z{z:.{d}f} F{fr:.3f}"
                for (x, y, z), fr in zip(q.tolist(), feeds.tolist(), strict=True)
            ]
        self.pos = list(end)
        self.q = [float(v) for v in q[-1]]
        return out
