"""How a line of G-code is read: comments, checksums, words, and the tables of codes.

The tables say, for every G and M code :mod:`orthod.machine.gcode_rewriter`
meets, what it is: a motion, a plane, a modal group member, a code that passes
through unchanged, or one refused with the reason (see
:mod:`orthod.machine.gcode` for why each refusal).
"""

from __future__ import annotations

import re
from typing import Literal, NamedTuple

WORD = re.compile(r"([A-Za-z])\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+))")
EXTENDED = re.compile(r"^\s*[A-Za-z_][A-Za-z_]+")  # Klipper/RRF named commands
TEXT_M = frozenset({23, 28, 29, 30, 32, 36, 98, 117, 118, 291, 292, 550, 587, 589, 701, 703})
RRF_META = frozenset(
    {"if", "elif", "else", "while", "break", "continue", "var", "set", "global", "echo", "abort"}
)
AFTER_MOTION_M = frozenset({0, 1, 2, 30, 60})
#: M codes that run another program (a subprogram, macro or SD file) whose moves
#: orthod cannot see: RS274/Fanuc M98 call / M99 return, RepRapFirmware
#: ``M98 P"file.g"``, Marlin/RRF M24 (start or resume an SD print) and M32
#: (select and start one)
CALL_M = frozenset({24, 32, 98, 99})
#: G codes that call a macro (Fanuc custom macro B G65, non-modal)
CALL_G = frozenset({"65"})
#: an O-word (``O100 sub``, ``o<park> call``, ``O1000``): subprogram flow control
O_WORD = re.compile(r"^[Oo]\s*(?:\d|<)")

MOTION = {"0": 0, "1": 1, "2": 2, "3": 3}
PLANES = {"17": (0, 1, 2), "18": (2, 0, 1), "19": (1, 2, 0)}  # (a, b, normal) axes
PASS_G = frozenset({"4", "40", "49", "54", "61", "61.1", "64", "80", "93", "94", "95", "28.1"})
PASS_G |= {"30.1", "11", "29", "50", "69", "15"}
REFUSED_G = {
    **dict.fromkeys(
        ("73", "76", "81", "82", "83", "84", "85", "86", "87", "88", "89"), "a canned cycle"
    ),
    **dict.fromkeys(("38.2", "38.3", "38.4", "38.5"), "a probing move"),
    **dict.fromkeys(("41", "42", "41.1", "42.1"), "cutter radius compensation"),
    **dict.fromkeys(("43", "43.1", "43.2"), "a tool length offset (applied along the skewed Z)"),
    **dict.fromkeys(
        ("55", "56", "57", "58", "59", "59.1", "59.2", "59.3", "54.1"),
        "a work offset orthod does not know",
    ),
    **dict.fromkeys(("33", "33.1", "76"), "threading"),
    **dict.fromkeys(("16",), "polar coordinates"),
    **dict.fromkeys(("68",), "a coordinate rotation"),
    **dict.fromkeys(("51",), "scaling"),
    **dict.fromkeys(("5", "5.1", "5.2", "5.3"), "a spline"),
    **dict.fromkeys(("7", "8"), "lathe diameter mode"),
    **dict.fromkeys(("17.1", "18.1", "19.1"), "a plane orthod does not know"),
    **dict.fromkeys(("92.2", "92.3"), "a G92 offset orthod cannot see"),
    **dict.fromkeys(("66", "66.1"), "a modal macro call (every later move calls a macro)"),
}
GROUPS = {
    "motion": {"0", "1", "2", "3", "80"},
    "plane": set(PLANES),
    "distance": {"90", "91"},
    "arc distance": {"90.1", "91.1"},
    "units": {"20", "21"},
    "feed mode": {"93", "94", "95"},
}


def code_key(value: str) -> str:
    """G/M number as a canonical key: G01 → "1", G90.1 → "90.1"."""
    v = float(value)
    return str(int(v)) if v.is_integer() else f"{v:g}"


def split_comments(text: str) -> tuple[str, str]:
    """(code, comments) of a line: ``( … )`` and ``; …`` comments, in order."""
    if "(" not in text:
        i = text.find(";")
        return (text, "") if i < 0 else (text[:i], text[i:])
    code, comments, i, n = [], [], 0, len(text)
    while i < n:
        ch = text[i]
        if ch == "(":
            j = text.find(")", i)
            if j < 0:
                raise ValueError("an unclosed ( comment")
            comments.append(text[i : j + 1])
            i = j + 1
        elif ch == ";":
            comments.append(text[i:])
            break
        else:
            code.append(ch)
            i += 1
    return "".join(code), " ".join(comments)


def strip_checksum(code: str) -> tuple[str, bool]:
    """(code without ``*checksum``, whether it had one); ValueError on a bad checksum.

    The checksum is the XOR of the line's bytes before the ``*`` (Marlin/RepRap).
    """
    star = code.find("*")
    if star < 0:
        return code, False
    want = code[star + 1 :].strip()
    if not want.isdigit():
        raise ValueError("a '*' that is not a checksum")
    got = 0
    for ch in code[:star].encode("ascii", "replace"):
        got ^= ch
    if got != int(want):
        raise ValueError(f"checksum {want} does not match the line ({got})")
    return code[:star], True


class Block(NamedTuple):
    """One line's code (comments and checksum gone), read."""

    #: "words": G/M codes and axis words to execute; "text": an M code whose
    #: arguments are text (M117 message, M23 file name), no motion; "moves-unseen":
    #: a GRBL ``$`` command, a named (Klipper/RRF) command, a subprogram or
    #: macro call (M98, M99, G65, an O-word, M24/M32), passed as written: the
    #: position is unknown after it
    kind: Literal["words", "text", "moves-unseen"]
    words: list[tuple[str, str]]  # (letter, number) after the line number
    label: str  # "N10" when the line starts with a line number, else ""
    #: for "moves-unseen": what the line is (for the messages about the unknown position)
    what: str = ""


def read_block(body: str) -> Block:
    """What one non-empty line of code is; ValueError saying what cannot be read."""
    if body.startswith("$"):
        return Block("moves-unseen", [], "", "a GRBL '$' command")
    if O_WORD.match(body):
        return Block("moves-unseen", [], "", "an O-word: subprogram flow")
    if body.startswith("/"):
        raise ValueError("block delete '/': the output would depend on a switch")
    m = EXTENDED.match(body)
    if m:
        if m.group(0).strip().lower() in RRF_META:
            raise ValueError("control flow is not interpreted")
        return Block("moves-unseen", [], "", f"the named command {m.group(0).strip()}")
    if "#" in body or "[" in body or "{" in body:
        raise ValueError("parameters and expressions are not interpreted")
    words = WORD.findall(body)
    if not words:
        raise ValueError("not a G-code line")
    label = ""
    if words[0][0] in "Nn":
        label = f"N{words[0][1]}"
        words = words[1:]
    for letter, value in words:
        n = float(value)
        if letter in "Mm" and n.is_integer() and int(n) in CALL_M:
            return Block("moves-unseen", words, label, f"M{int(n)} runs another program")
        if letter in "Gg" and code_key(value) in CALL_G:
            return Block("moves-unseen", words, label, f"G{code_key(value)} calls a macro")
    first = words[0] if words else None
    if (
        first
        and first[0] in "Mm"
        and float(first[1]).is_integer()
        and int(float(first[1])) in TEXT_M
    ):
        return Block("text", words, label)
    leftover = WORD.sub("", body)
    if leftover.strip():
        raise ValueError(f"cannot read {leftover.strip()!r}")
    return Block("words", words, label)
