"""Time to a decision, as the report and ``orthod run`` state it (SPEC §11).

Each pair's test uncertainty ratio TUR = T/U (decision-rule practice,
ILAC-G8 and ANSI/NCSL Z540.3, asks for ≥ 4); for each pair undecided
because its U straddles the threshold, the U that would decide it and the
campaign that reaches it (the planner, from this run's own noise, drift and
time per point); and for a run with ``until: decided``, its looks.
"""

from __future__ import annotations

import math

from orthod.documents.events import Event, Look
from orthod.estimate.results import AngleRecord, Results
from orthod.report.markup import e, fmt, table, verdict_cell

#: the TUR decision-rule practice asks for, and the planner's default
TUR_GOAL = 4.0


def tur(a: AngleRecord, threshold_deg: float) -> float | None:
    """T/U of one pair (U at the analysis' k); None without a finite, positive U."""
    big_u = a.U_deg
    if big_u is None or not math.isfinite(big_u) or big_u <= 0:
        return None
    return threshold_deg / float(big_u)


def _verdict_u(a: AngleRecord) -> float | None:
    """The U the pair's verdict used: the look's k·u in a sequential run, else U."""
    if a.decision is not None and a.u_deg is not None:
        return a.decision.k_look * a.u_deg
    return a.U_deg


def plan_command(
    bench_file: str | None, run_dir: str, tur_needed: float, pairs: list[str] | None = None
) -> str:
    """The planner's command line that designs, from this run, the campaign that decides
    (``pairs``: the pairs to decide, when not all three)."""
    bench = bench_file or "BENCH.yaml"
    extra = f" --tur {tur_needed:.1f}" if tur_needed > TUR_GOAL else ""
    if pairs is not None and sorted(pairs) != ["xy", "xz", "yz"]:
        extra += f" --pairs {','.join(pairs)}"
    return f"orthod plan {bench} --from {run_dir}{extra}"


def undecided_by_u(results: Results) -> dict[str, float]:
    """Pairs undecided because U straddles T, each with the TUR that would decide it
    (T/|T − |dev||, at least 4); a pair at the threshold itself, or undecided for
    another reason, is not listed."""
    if results.threshold_deg is None:
        return {}
    thr = float(results.threshold_deg)
    out = {}
    for pair, a in results.angles.items():
        big_u = _verdict_u(a)
        if a.verdict != "undecided" or a.deviation_deg is None or big_u is None:
            continue
        dev = abs(float(a.deviation_deg))
        gap = abs(thr - dev)
        if dev + big_u <= thr or dev - big_u > thr or gap < 1e-3 * thr:
            continue
        out[pair] = max(TUR_GOAL, thr / gap)
    return out


def planner_answer_text(results: Results, command: str) -> str | None:
    """The planner's answer from this run (results.json ``to_decide``), in words."""
    ans = results.to_decide
    if ans is None or results.threshold_deg is None:
        return None
    if ans.error:
        return f"the planner could not plan from this run ({ans.error}); try: {command}"
    worst = max((float(v) for v in (ans.U_deg or {}).values()), default=float("nan"))
    minutes = float(ans.duration_s if ans.duration_s is not None else float("nan")) / 60.0
    what = (
        f"{ans.passes or 1}-pass campaign reaching U = {worst:.4f}° "
        f"(TUR {float(results.threshold_deg) / worst:.1f}) on {', '.join(ans.pairs)} "
        f"in about {minutes:.1f} min"
    )
    if ans.reachable:
        return (
            f"the planner's answer from this run: a {what}; write it with: "
            f"{command} -o CAMPAIGN.yaml"
        )
    return (
        "the planner's answer from this run: out of reach within "
        f"{float(ans.max_time_min or 120):g} min; the best is a {what}; "
        f"{ans.limiting or ''}; see: {command}"
    )


def undecided_advice(results: Results, *, run_dir: str, bench_file: str | None) -> list[str]:
    """One sentence per pair undecided because its U is too large (none else).

    A pair is undecided when |dev| − U ≤ T < |dev| + U: its U would have to
    fall below the deviation's distance from the threshold, |T − |dev||, to
    decide it (if the deviation stays where it is); that U is T/R with
    R = T/|T − |dev||, the TUR to ask the planner for (at least 4).
    """
    if results.threshold_deg is None:
        return []
    thr = float(results.threshold_deg)
    out = []
    for pair, a in results.angles.items():
        big_u = _verdict_u(a)
        if a.verdict != "undecided" or a.deviation_deg is None or big_u is None:
            continue
        dev = abs(float(a.deviation_deg))
        if dev + big_u <= thr or dev - big_u > thr:
            continue  # undecided for another reason (a line too short to trust)
        gap = abs(thr - dev)
        ratio = tur(a, thr)
        now = f"TUR {ratio:.1f}" if ratio is not None else "no TUR"
        if gap < 1e-3 * thr:
            out.append(
                f"{pair}: undecided: its deviation {dev:.4f}° is at the threshold T = {thr:g}°; "
                "no campaign can decide it (a smaller T, or compensate the stage)"
            )
            continue
        needed = max(TUR_GOAL, thr / gap)
        why = "U ≥ T: it can never be orthogonal; " if big_u >= thr else ""
        out.append(
            f"{pair}: undecided: U = {big_u:.4f}° ({now}) straddles T = {thr:g}° ({why}its "
            f"deviation is {gap:.4f}° from T); a campaign reaching U < {gap:.4f}° "
            f"(TUR ≥ {needed:.1f}) would decide it: " + plan_command(bench_file, run_dir, needed)
        )
    needed_all = undecided_by_u(results)
    if needed_all:
        text = planner_answer_text(
            results,
            plan_command(bench_file, run_dir, max(needed_all.values()), list(needed_all)),
        )
        if text is not None:
            out.append(text)
    return out


def tur_line(results: Results) -> str:
    """ "TUR (T/U): xy 4.3, xz 3.9, yz 4.1 (≥ 4 asked)"."""
    thr = float(results.threshold_deg or 0.0)
    parts = []
    for pair, a in results.angles.items():
        r = tur(a, thr)
        parts.append(f"{pair} {r:.1f}" if r is not None else f"{pair} —")
    return f"TUR = T/U: {', '.join(parts)} (decision rules ask for ≥ {TUR_GOAL:g})"


def decision_line(results: Results) -> str | None:
    """How a run with until: decided stopped, in one sentence; None for other runs."""
    dec = results.decision
    if dec is None:
        return None
    used, planned = dec.looks_used, dec.looks_planned
    if dec.stopped == "decided":
        how = f"stopped after look {used} of {planned}: every pair decided"
    else:
        how = f"all {planned} looks taken (the whole plan)"
    at = ", ".join(
        f"{pair} at look {a.decision.look}"
        for pair, a in results.angles.items()
        if a.decision is not None and a.decision.final
    )
    return f"until decided: {how}" + (f"; decided: {at}" if at else "")


def looks_html(results: Results, events: list[Event]) -> str:
    """The looks of a sequential run: each look's points, boundary and pair verdicts
    (a ``look`` line this orthod cannot read is left out)."""
    dec = results.decision
    looks = [ev for ev in events if isinstance(ev, Look)]
    if dec is None and not looks:
        return ""
    pairs = list(results.angles)
    head = ["look", "points", "k", *[f"{e(p)}: dev ± k·u / °, verdict" for p in pairs]]
    rows = []
    for ev in looks:
        cells = [e(ev.look), e(ev.points), fmt(ev.k_look, ".3f")]
        for p in pairs:
            rec = ev.pairs.get(p)
            if rec is None:
                cells.append(e("—" if ev.error is None else ev.error))
                continue
            mark = " (final)" if rec.final else ""
            cells.append(
                f"{fmt(rec.deviation_deg, '+.4f')} ± {fmt(rec.U_look_deg, '.4f')} "
                f"{verdict_cell(rec.verdict)}{e(mark)}"
            )
        rows.append(cells)
    line = decision_line(results) or "the run did not end: the looks taken so far"
    rule = dec.rule if dec is not None else "see docs/estimator.md"
    return (
        table(head, rows, "looks")
        + f'<p class="small">{e(line)}. Each look analyses every point acquired so far; '
        "a pair's verdict uses that look's k (wider at the early looks, so that looking "
        "several times gives no more wrong verdicts than one look at the end with k = 2); a "
        "pair decided at a look is final; the angles above are from all the points. "
        f"Rule: {e(rule)}</p>"
    )


def decision_html(results: Results, *, run_dir: str, bench_file: str | None) -> str:
    """The TUR line and the advice for pairs U leaves undecided."""
    advice = undecided_advice(results, run_dir=run_dir, bench_file=bench_file)
    items = "".join(f"<li>{e(a)}</li>" for a in advice)
    return f'<p id="tur">{e(tur_line(results))}</p>' + (
        f'<ul id="undecided-advice">{items}</ul>' if items else ""
    )
