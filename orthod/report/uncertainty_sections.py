"""The report's uncertainty sections: each pair's budget, and the scale factors' uncertainty.

``budget_html``: one ISO/IEC Guide 98-3 table per pair from results.json's
``uncertainty_budget`` (:mod:`orthod.estimate.budget`); ``calibration_html``:
the scale factors k with u(k), U(k) and the beam tilt each implies, as an
interval. Inputs in the units results.json gives (mm shown in µm).
"""

from __future__ import annotations

import math
from typing import Any

from orthod.report.markup import e, fmt, table


def _fmt_input(u: Any, unit: str) -> str:
    if isinstance(u, dict):
        if unit == "mm":
            return ", ".join(f"{e(k)} {fmt(v, '.2f', 1000)} µm" for k, v in u.items())
        return ", ".join(f"{e(k)} {fmt(v, '.2e')}" for k, v in u.items())
    if unit == "mm":
        return f"{fmt(u, '.3g', 1000)} µm"
    if unit == "deg":
        return f"{fmt(u, '.3g')}°"
    return fmt(u, ".3g")


def budget_html(results: dict) -> str:
    """One ISO/IEC Guide 98-3 budget table per pair."""
    budget = results.get("uncertainty_budget")
    if not isinstance(budget, dict) or not isinstance(budget.get("pairs"), dict):
        return "<p>No uncertainty budget in results.json (analysed by an older orthod).</p>"
    angles = results.get("angles") or {}
    head = [
        "component",
        "type",
        "input quantity",
        "u(x<sub>i</sub>)",
        "distribution",
        "c<sub>i</sub> / ° per unit",
        "u<sub>i</sub>(θ) / °",
        "u<sub>i</sub> / µm/m",
        "share of u²",
    ]
    out = [
        f"<p>{e(budget.get('method', ''))}. c<sub>i</sub> is given where the input is one "
        "number; a Type-B input the analysis file does not give is listed as not included. "
        "Its rows' quadrature sum is the angle's u.</p>"
    ]
    pairs = list(budget["pairs"].items())
    tables = []
    for pair, b in pairs:
        rows = []
        for r in b.get("components") or []:
            rows.append(
                [
                    e(r.get("name")),
                    e(r.get("type")),
                    e(r.get("input"))
                    + (f'<br><span class="small">{e(r["notes"])}</span>' if r.get("notes") else ""),
                    _fmt_input(r.get("u_input"), str(r.get("unit"))),
                    e(r.get("distribution")),
                    fmt(r.get("sensitivity_deg_per_unit"), ".3g"),
                    fmt(r.get("u_deg"), ".5f"),
                    fmt(r.get("u_deg"), ".1f", math.pi / 180 * 1e6),
                    fmt(r.get("share"), ".2%"),
                ]
            )
        k = budget.get("k", 2)
        rows.append(
            [
                "<b>combined standard uncertainty u</b>",
                "",
                "",
                "",
                "",
                "",
                f"<b>{fmt(b.get('u_deg'), '.5f')}</b>",
                fmt(b.get("u_deg"), ".1f", math.pi / 180 * 1e6),
                "100 %",
            ]
        )
        rows.append(
            [
                f"<b>expanded uncertainty U = k·u, k = {e(k)}</b>",
                "",
                "",
                "",
                "",
                "",
                f"<b>{fmt(b.get('U_deg'), '.5f')}</b>",
                fmt(b.get("U_deg"), ".1f", math.pi / 180 * 1e6),
                "",
            ]
        )
        reported = (angles.get(pair) or {}).get("u_deg")
        extra = ""
        if (
            isinstance(reported, int | float)
            and isinstance(b.get("u_deg"), int | float)
            and abs(reported - b["u_deg"]) > 0.01 * max(reported, 1e-300)
        ):
            extra = (
                f'<p class="small">The reported u of {e(pair)} ({fmt(reported, ".5f")}°) is '
                "the Monte Carlo one; the budget is the closed form's.</p>"
            )
        tables.append(
            f'<h3 id="budget-{e(pair)}">Pair {e(pair)}</h3>'
            + table(head, rows, "budget", [f'data-pair="{e(pair)}"'] * len(rows))
            + extra
        )
    if len(tables) > 15:
        out.append(
            f"<details><summary>Budgets of all {len(tables)} pairs</summary>{''.join(tables)}</details>"
        )
    else:
        out.extend(tables)
    return "".join(out)


def calibration_html(results: dict) -> str:
    """Scale factors with their uncertainty, and the tilt each implies, as an interval."""
    cal = results.get("calibration")
    note = (results.get("method") or {}).get("scale_calibration_note")
    if not isinstance(cal, dict) or not cal.get("scale_factors"):
        return f"<p>No scale calibration was applied{': ' + e(note) if note else ''}.</p>"
    k = cal["scale_factors"]
    u = cal.get("scale_factor_u") or {}
    big = cal.get("scale_factor_U") or {}
    intervals = cal.get("tilt_interval_deg") or {}
    bounds = cal.get("tilt_upper_bound_deg") or {}
    below = set(cal.get("below_one") or [])
    kk = cal.get("k", 2)
    rows, attrs = [], []
    for ax in ("u", "v", "w"):
        if ax in intervals:
            lo, hi = intervals[ax]
            tilt = f"{fmt(lo, '.2f')}° to {fmt(hi, '.2f')}°"
        elif ax in bounds:
            tilt = f"not resolved: k is 1 within U (tilt ≤ {fmt(bounds[ax], '.2f')}°)"
        elif ax in below:
            tilt = "none: k is below 1 beyond U — not a tilt (a gain error of the analog chain)"
        elif not u:
            tilt = "— (no uncertainty in results.json)"
        else:
            tilt = "—"
        rows.append(
            [
                e(ax),
                fmt(k.get(ax), ".6f"),
                fmt(u.get(ax), ".6f"),
                fmt(big.get(ax), ".6f"),
                tilt,
            ]
        )
        attrs.append(f'data-sensor="{e(ax)}"')
    return (
        f"<p>Encoder-referenced scale calibration ({e(cal.get('source', ''))}): each reading "
        "was divided by its sensor's factor k before the lines were fitted. A beam tilted "
        "from its face's normal reads k = 1/cos(tilt) ≥ 1; the tilt is given as the interval "
        f"k ± U maps to (U = k·u, k = {e(kk)}), and only where that interval excludes 0°.</p>"
        + table(
            ["sensor", "scale factor k", "u(k)", "U(k)", "implied beam tilt"], rows, "scale", attrs
        )
    )
