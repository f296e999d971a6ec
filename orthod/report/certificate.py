"""The certificate page of the report: the headline, the results a metrologist signs
(squareness, straightness against its noise floor), traceability and the
signature. The uncertainty budget and the scale factors' uncertainty, shown in
the details, are :mod:`orthod.report.uncertainty_sections`; the traceability
table is :mod:`orthod.report.traceability_section`.

Units of the trade beside the angles: squareness in µm/m (ISO 230-1: the
out-of-square per metre of travel, tan of the deviation; sign as the
deviation's, positive obtuse), straightness in µm. A straightness plane is
named by the line and the measurement axis (U, V, W) it contains besides
the line — the axis its deviations are read along.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from orthod.estimate.angles import pair_name
from orthod.estimate.results import (
    AngleRecord,
    LineRecord,
    Results,
    Straightness,
    StraightnessU,
)
from orthod.report.decision import decision_html, looks_html
from orthod.report.markup import e, fmt, table, verdict_cell
from orthod.report.run import RunData, plane_axis, trajectory_groups
from orthod.report.traceability_section import traceability_html
from orthod.report.uncertainty_sections import budget_html, calibration_html

# budget_html and calibration_html (the details' sections) stay importable from here
__all__ = [
    "budget_html",
    "calibration_html",
    "certificate_html",
    "headline_html",
    "plane_labels",
    "squareness_html",
    "straightness_html",
    "traceability_html",
    "worst_pair",
]

# the certificate page stays one A4 page: longer lists go to the details
MAX_CERT_PAIRS = 12
MAX_CERT_LINES = 6

_VERDICT_TEXT = {
    "orthogonal": "orthogonal",
    "non-orthogonal": "not orthogonal",
    "undecided": "undecided (the uncertainty straddles the threshold)",
}


def plane_labels(line_name: str, straightness: Straightness | None) -> dict[str, str]:
    """``{"e1": "x–V", "e2": "x–W"}``: each straightness plane by the axes it contains."""
    planes = (straightness.planes if straightness is not None else None) or {}
    out = {}
    for label in ("e1", "e2"):
        plane = planes.get(label)
        out[label] = (
            f"{line_name}–{plane_axis(plane.deviation_direction)}"
            if plane is not None
            else f"{line_name} ({label})"
        )
    return out


def worst_pair(
    results: Results, names: list[str] | None = None
) -> tuple[str, AngleRecord, float] | None:
    """The pair with the largest |deviation| (its record and deviation, deg), or None
    without a deviation.

    With trajectory groups (the paper's Table 4) only each group's own pairs
    count: a pair across groups measures no angle the campaign set out to.
    """
    angles = results.angles
    keys = _group_pairs(angles, names or []) or list(angles)
    best: tuple[str, AngleRecord, float] | None = None
    for pair in keys:
        a = angles[pair]
        dev = a.deviation_deg
        if dev is not None and (best is None or abs(dev) > abs(best[2])):
            best = (pair, a, dev)
    return best


def _bench(campaign: dict[str, Any]) -> dict[str, Any]:
    b = campaign.get("bench")
    return b if isinstance(b, dict) else {}


def stage_name(run: RunData) -> str:
    """The stage under test as the report names it: campaign meta, else bench, else campaign."""
    meta = run.campaign.get("meta") or {}  # campaign.yaml, as the run stored it
    bench = _bench(run.campaign)
    return str(meta.get("stage") or bench.get("name") or run.campaign.get("name") or "stage")


def headline_html(run: RunData, partial: list[str] | None) -> str:
    """The first heading: the stage, the date, orthogonal or not, the worst pair with its U."""
    results = run.results
    started = run.status.started or run.meta.run.started_utc
    date = str(started)[:10] if started else "date unknown"
    stage = stage_name(run)
    if run.campaign.get("name"):
        stage = f"{stage} ({run.campaign['name']})"  # the stage, then the campaign measured
    if results is None or not results.angles:
        status = run.status.status
        return (
            f'<h1 id="headline">{e(stage)}: no result — run {e(status)}, '
            f"{e(run.status.acquired)} points acquired — {e(date)}</h1>"
        )
    overall = overall_verdict(results)
    worst = worst_pair(results, run.names)
    if worst is None:
        return (
            f'<h1 id="headline">{e(stage)}: {e(overall)} — no deviation computed — {e(date)}</h1>'
        )
    pair, a, dev = worst
    k = a.k if a.k is not None else 2
    text = (
        f'{e(stage)}: <span class="verdict {e(overall)}">{e(_VERDICT_TEXT.get(overall, overall))}'
        f"</span> — worst pair {e(pair)}: {fmt(dev, '+.4f')}° ± "
        f"{fmt(a.U_deg, '.4f')}° (k = {e(k)}; {fmt(_um_per_m(a), '+.0f')}"
        f" ± {fmt(_U_um_per_m(a), '.0f')} µm/m) — {e(date)}"
    )
    if partial is not None:
        text += f' — <span class="partial">partial: lines {e(", ".join(partial))} only</span>'
    return f'<h1 id="headline" data-verdict="{e(overall)}" data-worst="{e(pair)}">{text}</h1>'


def overall_verdict(results: Results) -> str:
    """The stage's verdict; from ``orthogonal`` for a file older than ``verdict``."""
    if results.verdict:
        return results.verdict
    return "orthogonal" if results.orthogonal else "non-orthogonal"


def _um_per_m(a: AngleRecord) -> float | None:
    """The squareness in µm/m as results.json gives it, else from the deviation."""
    if a.deviation_um_per_m is not None:
        return a.deviation_um_per_m
    dev = a.deviation_deg
    return math.tan(math.radians(dev)) * 1e6 if dev is not None else None


def _U_um_per_m(a: AngleRecord) -> float | None:
    if a.U_um_per_m is not None:
        return a.U_um_per_m
    return math.radians(a.U_deg) * 1e6 if a.U_deg is not None else None


def _group_pairs(angles: Mapping[str, AngleRecord], names: list[str]) -> list[str]:
    """Each trajectory group's own pairs (empty without groups)."""
    return [
        p
        for members in trajectory_groups(names).values()
        for i, a in enumerate(members)
        for b in members[i + 1 :]
        if (p := pair_name(a, b)) in angles
    ]


def _certificate_pairs(results: Results, names: list[str]) -> tuple[list[str], str]:
    """The pairs the certificate page lists, and a note when some are left to the details."""
    angles = results.angles
    keys = list(angles)
    note = ""
    own = _group_pairs(angles, names)
    if own:
        note = f"each group's own pairs ({len(own)} of {len(keys)}); all pairs in the details"
        keys = own
    if len(keys) > MAX_CERT_PAIRS:
        n = len(keys)
        keys = sorted(keys, key=lambda p: -abs(angles[p].deviation_deg or 0.0))
        keys = keys[:MAX_CERT_PAIRS]
        note = (
            f"the {MAX_CERT_PAIRS} largest deviations of {n}"
            + (" group pairs" if own else " pairs")
            + "; all in the details"
        )
    return keys, note


def squareness_html(results: Results, names: list[str]) -> str:
    """The squareness table: each listed pair's angle, deviation in four units, U, verdict."""
    angles = results.angles
    keys, note = _certificate_pairs(results, names)
    head = [
        "pair",
        "angle / °",
        "deviation / °",
        "deviation / µm/m",
        "deviation / µrad",
        "deviation / ″",
        "U / °",
        "U / µm/m",
        "verdict",
    ]
    rows, attrs = [], []
    for pair in keys:
        a = angles[pair]
        rows.append(
            [
                e(pair),
                fmt(a.angle_deg, ".4f"),
                fmt(a.deviation_deg, "+.4f"),
                fmt(_um_per_m(a), "+.0f"),
                fmt(a.deviation_urad, "+.0f"),
                fmt(a.deviation_arcsec, "+.1f"),
                fmt(a.U_deg, ".4f"),
                fmt(_U_um_per_m(a), ".0f"),
                verdict_cell(a.verdict),
            ]
        )
        attrs.append(f'data-pair="{e(pair)}"')
    k = next((a.k for a in angles.values()), 2)
    thr = results.threshold_deg
    thr_um = math.radians(thr) * 1e6 if thr is not None else None
    return (
        table(head, rows, "certificate", attrs)
        + f'<p class="small">Deviation = included angle − 90°, <b>positive means obtuse</b>; '
        f"µm/m: out-of-square per metre of travel (ISO 230-1). U = k·u, k = {e(k)} "
        f"(about 95 %). Verdict against T = {e(fmt(thr, 'g'))}° ({fmt(thr_um, '.0f')} µm/m): "
        "orthogonal when |dev| + U ≤ T, not orthogonal when |dev| − U &gt; T, else undecided."
        + (f" Listed: {e(note)}." if note else "")
        + "</p>"
    )


def straightness_rows(results: Results) -> list[tuple[str, LineRecord, StraightnessU | None]]:
    """(name, line record, its ``straightness_u`` or None) of each line in results.json."""
    return [(name, ln, ln.straightness_u) for name, ln in results.lines.items()]


def _lsq_mm(ln: LineRecord) -> float | None:
    return ln.straightness_mm.lsq if ln.straightness_mm is not None else None


def straightness_html(results: Results) -> str:
    """Each line's straightness in µm with U, the noise floor, and whether noise dominates."""
    lines = straightness_rows(results)
    note = ""
    if len(lines) > MAX_CERT_LINES:
        lines = sorted(lines, key=lambda r: -(_lsq_mm(r[1]) or 0.0))[:MAX_CERT_LINES]
        note = f'<p class="small">The {MAX_CERT_LINES} largest; every line in the details.</p>'
    head = [
        "line",
        "straightness (LSQ) / µm",
        "U / µm",
        "noise floor / µm",
        "min zone / µm",
        "result",
    ]
    rows, attrs = [], []
    any_limited = False
    for name, ln, su in lines:
        st = ln.straightness_mm
        if su is None:
            result = "no uncertainty in results.json"
        elif su.noise_limited:
            any_limited = True
            result = '<span class="warn">noise-limited</span>'
        else:
            result = '<span class="ok">resolved above the noise</span>'
        rows.append(
            [
                e(name),
                fmt(_lsq_mm(ln), ".1f", 1000),
                fmt(su.U_lsq_mm if su is not None else None, ".1f", 1000),
                fmt(su.noise_floor_lsq_mm if su is not None else None, ".1f", 1000),
                fmt(st.min_zone if st is not None else None, ".1f", 1000),
                result,
            ]
        )
        attrs.append(
            f'data-line="{e(name)}" data-noise-limited="{e(su is not None and su.noise_limited)}"'
        )
    text = (
        "Straightness: the larger of the line's two planes, against its least-squares line. "
        "The noise floor is what the sensors' noise alone gives a perfectly straight line "
        "(the expected band of that many points)."
    )
    if any_limited:
        text += (
            " <b>Noise-limited</b>: the value is within the noise floor + U — the line's form "
            "is below what these readings resolve; read the figure as an upper bound, not as "
            "the axis's straightness."
        )
    return table(head, rows, "straightness", attrs) + f'<p class="small">{text}</p>' + note


def certificate_html(run: RunData, partial: list[str] | None) -> str:
    """The first page: headline, squareness, straightness, traceability, signature."""
    results = run.results
    parts = [headline_html(run, partial)]
    camp = run.campaign
    bench = _bench(camp)
    kind = "simulated" if isinstance(bench.get("sim"), dict) else "hardware"
    parts.append(
        f'<p class="sub">Squareness certificate · campaign {e(camp.get("name", "—"))} · bench '
        f"{e(bench.get('name', '—'))} ({kind}) · run {e(run.status.status)}, "
        f"{e(run.status.acquired)}"
        + (f" of {e(run.status.total_points)}" if run.status.total_points is not None else "")
        + " points</p>"
    )
    if partial is not None:
        parts.append(
            '<p class="partial">Partial result: the run did not complete. These angles are '
            f"from the trajectories measured to their last point ({e(', '.join(partial))}); "
            "a pair with an incomplete line has no angle.</p>"
        )
    if results is not None and results.angles:
        parts.append("<h2>Squareness</h2>" + squareness_html(results, run.names))
        if partial is None:
            # the bench file results.json records (none there: the advice says BENCH.yaml)
            bench_file = run.meta.bench.file if results.meta is not None else None
            parts.append(decision_html(results, run_dir=str(run.run_dir), bench_file=bench_file))
        looks = looks_html(results, run.events)
        if looks:
            parts.append("<h2>Looks</h2>" + looks)
        parts.append("<h2>Straightness</h2>" + straightness_html(results))
    parts.append("<h2>Traceability</h2>" + traceability_html(run))
    parts.append(
        '<table class="sign"><tr><td>measured by</td><td></td><td>checked and signed</td>'
        "<td></td><td>date</td><td></td></tr></table>"
    )
    return '<section id="certificate">' + "".join(parts) + "</section>"
