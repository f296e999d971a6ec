"""The report's uncertainty sections: each pair's budget, and the scale factors' uncertainty.

``budget_html``: one ISO/IEC Guide 98-3 table per pair from results.json's
``uncertainty_budget`` (:mod:`orthod.estimate.budget`); ``calibration_html``:
the scale factors k with u(k), U(k) and the beam tilt each implies, as an
interval. Inputs in the units results.json gives (mm shown in µm).
"""

from __future__ import annotations

import math

from orthod.estimate.results import Results
from orthod.report.markup import e, fmt, table


def _fmt_input(u: float | dict[str, float] | None, unit: str) -> str:
    if isinstance(u, dict):
        if unit == "mm":
            return ", ".join(f"{e(k)} {fmt(v, '.2f', 1000)} µm" for k, v in u.items())
        return ", ".join(f"{e(k)} {fmt(v, '.2e')}" for k, v in u.items())
    if unit == "mm":
        return f"{fmt(u, '.3g', 1000)} µm"
    if unit == "deg":
        return f"{fmt(u, '.3g')}°"
    return fmt(u, ".3g")


def budget_html(results: Results) -> str:
    """One ISO/IEC Guide 98-3 budget table per pair."""
    budget = results.uncertainty_budget
    if budget is None:
        return "<p>No uncertainty budget in results.json (analysed by an older orthod).</p>"
    angles = results.angles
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
        f"<p>{e(budget.method)}. c<sub>i</sub> is given where the input is one "
        "number; a Type-B input the analysis file does not give is listed as not included. "
        "Its rows' quadrature sum is the angle's u.</p>"
    ]
    pairs = list(budget.pairs.items())
    tables = []
    for pair, b in pairs:
        rows = []
        for r in b.components:
            rows.append(
                [
                    e(r.name),
                    e(r.type),
                    e(r.input)
                    + (f'<br><span class="small">{e(r.notes)}</span>' if r.notes else ""),
                    _fmt_input(r.u_input, r.unit),
                    e(r.distribution),
                    fmt(r.sensitivity_deg_per_unit, ".3g"),
                    fmt(r.u_deg, ".5f"),
                    fmt(r.u_deg, ".1f", math.pi / 180 * 1e6),
                    fmt(r.share, ".2%"),
                ]
            )
        k = budget.k
        rows.append(
            [
                "<b>combined standard uncertainty u</b>",
                "",
                "",
                "",
                "",
                "",
                f"<b>{fmt(b.u_deg, '.5f')}</b>",
                fmt(b.u_deg, ".1f", math.pi / 180 * 1e6),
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
                f"<b>{fmt(b.U_deg, '.5f')}</b>",
                fmt(b.U_deg, ".1f", math.pi / 180 * 1e6),
                "",
            ]
        )
        angle = angles.get(pair)
        reported = angle.u_deg if angle is not None else None
        extra = ""
        if reported is not None and abs(reported - b.u_deg) > 0.01 * max(reported, 1e-300):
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


def calibration_html(results: Results) -> str:
    """Scale factors with their uncertainty, and the tilt each implies, as an interval."""
    cal = results.calibration
    note = results.method.scale_calibration_note if results.method is not None else None
    if cal is None or not cal.scale_factors:
        return f"<p>No scale calibration was applied{': ' + e(note) if note else ''}.</p>"
    k = cal.scale_factors
    u = cal.scale_factor_u or {}
    big = cal.scale_factor_U or {}
    intervals = cal.tilt_interval_deg or {}
    bounds = cal.tilt_upper_bound_deg or {}
    below = set(cal.below_one or [])
    kk = cal.k if cal.k is not None else 2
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
        f"<p>Encoder-referenced scale calibration ({e(cal.source if cal.source is not None else '')}): each reading "
        "was divided by its sensor's factor k before the lines were fitted. A beam tilted "
        "from its face's normal reads k = 1/cos(tilt) ≥ 1; the tilt is given as the interval "
        f"k ± U maps to (U = k·u, k = {e(kk)}), and only where that interval excludes 0°.</p>"
        + table(
            ["sensor", "scale factor k", "u(k)", "U(k)", "implied beam tilt"], rows, "scale", attrs
        )
    )
