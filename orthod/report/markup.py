"""Small HTML pieces of the report: escaping, rounding, tables.

Every value from a file passes through :func:`e`; cells given to
:func:`table` are already-escaped HTML.
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterable


def e(v: object) -> str:
    """Escaped text of any value."""
    return html.escape(str(v), quote=True)


def fmt(v: float | None, spec: str, scale: float = 1.0) -> str:
    """A number rounded for reading (``spec`` as for format); "—" when there is none."""
    if v is None or not isinstance(v, int | float) or not math.isfinite(float(v)):
        return "—"
    return format(float(v) * scale, spec)


def table(
    head: list[str], rows: list[list[str]], cls: str = "", attrs: list[str] | None = None
) -> str:
    """Rows are already-escaped HTML cells."""
    h = "".join(f"<th>{c}</th>" for c in head)
    thead = f"<thead><tr>{h}</tr></thead>" if any(head) else ""
    body = []
    for k, row in enumerate(rows):
        a = f" {attrs[k]}" if attrs else ""
        body.append(f"<tr{a}>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>")
    c = f' class="{e(cls)}"' if cls else ""
    return f"<table{c}>{thead}<tbody>{''.join(body)}</tbody></table>"


def verdict_cell(v: str | None) -> str:
    cls = {"orthogonal": "ok", "non-orthogonal": "bad", "undecided": "warn"}.get(str(v), "")
    return f'<span class="{cls}">{e(v)}</span>'


def matrix(m: Iterable[Iterable[float]]) -> str:
    rows = "".join(
        "<tr>" + "".join(f"<td>{fmt(x, '+.9f')}</td>" for x in row) + "</tr>" for row in m
    )
    return f'<table class="matrix">{rows}</table>'
