"""report.html: the sections of the report as HTML text.

Every value from a file is escaped (:func:`e`); numbers are rounded here,
for reading only (files keep full precision). Figures are embedded as
base64 data URIs so that the one file opens offline and can be mailed.
"""

from __future__ import annotations

import base64
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from orthod.documents.events import Fault, OtherEvent
from orthod.estimate.angles import pairs
from orthod.estimate.results import Results
from orthod.report.certificate import certificate_html, overall_verdict, plane_labels
from orthod.report.figures import FigureFile
from orthod.report.markup import e
from orthod.report.markup import fmt as _f
from orthod.report.markup import matrix as _matrix
from orthod.report.markup import table as _table
from orthod.report.markup import verdict_cell as _verdict_cell
from orthod.report.run import (
    LineResiduals,
    RunData,
    RunStatus,
    reference_angles,
    stage_directions,
    straightness_record,
    trajectory_groups,
)
from orthod.report.uncertainty_sections import budget_html, calibration_html
from orthod.report.verification import verification_html


def _img(fig: FigureFile) -> str:
    data = base64.b64encode(fig.png).decode("ascii")
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{e(fig.title)}" '
        f'data-kind="{e(fig.kind)}" data-subject="{e(fig.subject)}" '
        f'data-file="{e(fig.filename)}">'
        f"<figcaption>{e(fig.title)} — also saved as {e(fig.filename)}</figcaption></figure>"
    )


_CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:1.5em auto;max-width:1100px;color:#222;padding:0 1em}
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccc;padding:.2em .5em;
text-align:right;font-variant-numeric:tabular-nums}th{background:#f3f3f3}
td:first-child,th:first-child{text-align:left}table.kv td{text-align:left}
table.matrix td{border:none;padding:.1em .6em}table.matrix{border-left:2px solid #444;
border-right:2px solid #444}.ok{color:#17702a;font-weight:600}.bad{color:#b00020;font-weight:600}
.warn{color:#9a6700;font-weight:600}.note{color:#555}figure{display:inline-block;margin:.4em}
figcaption{font-size:12px;color:#555;max-width:600px}details{margin:.6em 0}code{background:#f5f5f5}
#headline{font-size:1.45em;line-height:1.3;margin:.2em 0 .3em}
#headline .verdict{text-transform:uppercase;letter-spacing:.02em}
#headline .non-orthogonal{color:#b00020}#headline .orthogonal{color:#17702a}
#headline .undecided{color:#9a6700}.sub{color:#444;margin:.2em 0 .8em}
.partial{color:#9a6700;font-weight:600}.small{font-size:12px;color:#555}
#certificate{border:1px solid #bbb;padding:.6em 1.2em 1em;border-radius:4px}
#certificate h2{font-size:1.1em;margin-top:1em}table.budget td:nth-child(3){text-align:left}
table.traceability td:first-child{white-space:nowrap}code{word-break:break-all;font-size:11px}
table.sign{width:100%;margin-top:1.2em}table.sign td{border:none;border-bottom:1px solid #999;
height:2.2em;text-align:left;vertical-align:bottom;color:#555;font-size:12px}
table.sign td:nth-child(odd){border-bottom:none;width:1%;white-space:nowrap}
@page{size:A4;margin:12mm}
@media print{
body{font-size:9pt;line-height:1.3;margin:0;max-width:none;padding:0;color:#000}
#certificate{border:none;padding:0;break-after:page;page-break-after:always}
#headline{font-size:14pt}h2{font-size:11pt;margin-top:.9em}h3{font-size:10pt}
td,th{padding:.1em .35em}code{font-size:7pt}
figure{break-inside:avoid}img{max-width:100%;height:auto}tr{break-inside:avoid}
details>summary{display:none}details{display:block}
}
"""


def _identity_html(run_dir: Path, campaign: dict[str, Any], results: Results | None) -> str:
    bench = campaign.get("bench") if isinstance(campaign.get("bench"), dict) else {}
    sim = bench.get("sim") if isinstance(bench, dict) else None
    if isinstance(sim, dict):
        s = sim.get("sensors") or {}
        a = (sim.get("stage") or {}).get("angles_deg") or {}
        kind = (
            f"simulated (seed {e(sim.get('seed'))}; sensors {e(s.get('model'))}, "
            f"noise {e(s.get('noise_sd_mm'))} mm; true axis angles xy {e(a.get('xy'))}°, "
            f"xz {e(a.get('xz'))}°, yz {e(a.get('yz'))}°)"
        )
    elif bench:
        parts = [
            f"{sec}: {e((bench.get(sec) or {}).get('driver'))}"
            for sec in ("sensors", "encoders", "stage")
            if bench.get(sec)
        ]
        kind = "hardware (" + ", ".join(parts) + ")"
    else:
        kind = "—"
    rows = [
        [
            "campaign",
            e(
                campaign.get(
                    "name", results.run.name if results is not None and results.run else "—"
                )
            ),
        ],
        ["bench", e(bench.get("name", "—") if bench else "—")],
        ["bench kind", kind],
        ["run directory", e(run_dir.name)],
    ]
    trajs = campaign.get("trajectories") or []
    acq = campaign.get("acquisition") or {}
    if trajs:
        rows.append(
            ["trajectories", e(f"{len(trajs)}: " + ", ".join(str(t.get("name")) for t in trajs))]
        )
    if acq:
        rows.append(
            [
                "acquisition",
                e(
                    f"{acq.get('samples_per_point')} reads per point, settle {acq.get('settle_s')} s, "
                    f"approach {acq.get('approach_mm')} mm, tolerance {acq.get('position_tolerance_mm')} mm"
                ),
            ]
        )
    return _table(["", ""], rows, "kv")


def _status_html(st: RunStatus) -> str:
    cls = {"completed": "ok", "failed": "bad", "aborted": "warn", "interrupted": "warn"}.get(
        st.status, "warn"
    )
    pts = f"{st.acquired}" + (f" of {st.total_points}" if st.total_points is not None else "")
    rows = [
        ["status", f'<span class="{cls}">{e(st.status)}</span>'],
        ["reason", e(st.reason or "—")],
        ["points acquired", e(pts)],
        ["started (UTC)", e(st.started or "—")],
        ["ended (UTC)", e(st.ended or "—")],
        ["wall time", e(_f(st.wall_s, ".1f") + " s")],
        [
            "bench clock at last point",
            e(_f(st.bench_clock_s, ".1f") + " s (simulated time on a simulated bench)"),
        ],
        ["planned duration", e(_f(st.estimated_s, ".1f") + " s")],
        ["resumed", e(f"{st.resumes} time(s)")],
    ]
    counted = ("correction", "tolerance_not_met", "retry", "fault", "pause", "resume")
    rows.append(["events", e(", ".join(f"{k}: {st.counts.get(k, 0)}" for k in counted))])
    out = _table(["", ""], rows, "kv")
    if st.faults:
        frows = [_fault_row(f) for f in st.faults[:50]]
        out += "<h3>Faults</h3>" + _table(["time", "device", "point", "error"], frows)
    return out


def _fault_row(f: Fault | OtherEvent) -> list[str]:
    """A fault's time, device, point and error ("" where the record has none)."""
    if isinstance(f, Fault):
        fields: tuple[object, ...] = (f.t, f.device, f.trajectory, f.index, f.error)
        t, device, trajectory, index, error = ("" if v is None else v for v in fields)
    else:  # one this orthod cannot read: its keys as written
        x = f.model_extra or {}
        t = "" if f.t is None else f.t
        device, trajectory = x.get("device", ""), x.get("trajectory", "")
        index, error = x.get("index", ""), x.get("error", "")
    return [e(t), e(device), e(f"{trajectory} {index}"), e(error)]


def _angle_rows(
    results: Results, keys: list[str], truth: dict[str, float]
) -> tuple[list[list[str]], list[str]]:
    rows, attrs = [], []
    for pair in keys:
        a = results.angles[pair]
        row = [
            e(pair),
            _f(a.angle_deg, ".5f"),
            _f(a.deviation_deg, "+.5f"),
            _f(a.deviation_urad, "+.1f"),
            _f(a.deviation_arcsec, "+.2f"),
            _f(a.U_deg, ".5f"),
            e(a.k if a.k is not None else ""),
            _verdict_cell(a.verdict),
        ]
        if truth:
            t = truth.get(pair)
            row += [_f(t, ".5f"), _f(None if t is None else a.angle_deg - t, "+.5f")]
        rows.append(row)
        attrs.append(f'data-pair="{e(pair)}"')
    return rows, attrs


def _angles_html(results: Results, names: list[str], campaign: dict[str, Any]) -> str:
    angles = results.angles
    thr = results.threshold_deg
    dirs = stage_directions(results, campaign)
    commanded, truth = reference_angles(results, names, campaign)
    head = ["pair", "angle / °", "dev. / °", "dev. / µrad", "dev. / ″", "U / °", "k", "verdict"]
    if truth:
        head += ["true (sim) / °", "error / °"]
    overall = overall_verdict(results)
    intro = (
        f"<p>Deviation = included angle − 90°: <b>positive means obtuse</b>. U is the expanded "
        f"uncertainty (U = k·u). Verdict against the threshold T = {e(_f(thr, 'g'))}° "
        f"(paper Table 1, with U folded in: orthogonal when |dev| + U ≤ T, non-orthogonal "
        f"when |dev| − U &gt; T, else undecided). Overall: {_verdict_cell(overall)}.</p>"
    )
    if any(not np.allclose(np.abs(d), np.round(np.abs(d))) for d in dirs.values()):
        intro += (
            '<p class="note">The campaign has virtual trajectories: the verdicts classify the '
            "included angles of the trajectories, not of the stage axes.</p>"
        )
    groups = trajectory_groups(names)
    out = intro
    if groups:
        out += _groups_html(results, groups, names, commanded, truth)
    keys = [p for _, _, p in pairs(names) if p in angles]
    keys += [p for p in angles if p not in keys]
    rows, attrs = _angle_rows(results, keys, truth)
    table = _table(head, rows, "angles", attrs)
    if groups or len(keys) > 15:
        out += f"<details><summary>All {len(keys)} pairs</summary>{table}</details>"
    else:
        out += table
    return out


def _groups_html(
    results: Results,
    groups: dict[str, list[str]],
    names: list[str],
    commanded: dict[str, float],
    truth: dict[str, float],
) -> str:
    """Each group's own pairs against the angle of their commanded directions (Table 4)."""
    angles = results.angles
    ref = truth or commanded
    ref_label = "true θ (simulation)" if truth else "true θ (commanded)"
    head = [
        "group",
        "pair",
        ref_label,
        "measured / °",
        "error / °",
        "rel. error / %",
        "U / °",
        "|error| ≤ U",
    ]
    rows, attrs, summary = [], [], []
    for g, members in groups.items():
        errs = []
        for i, j, pair in pairs(members):
            a, b = members[i], members[j]
            if pair not in angles:
                continue
            m = angles[pair].angle_deg
            t = ref.get(pair)
            err = None if t is None else m - t
            U = angles[pair].U_deg
            rel = None if err is None or not t else abs(err) / t * 100
            within = "—" if err is None or U is None else ("yes" if abs(err) <= U else "no")
            rows.append(
                [
                    e(g),
                    e(f"{a}–{b}"),
                    _f(t, ".3f"),
                    _f(m, ".3f"),
                    _f(err, "+.3f"),
                    _f(rel, ".3f"),
                    _f(U, ".3f"),
                    e(within),
                ]
            )
            attrs.append(f'data-group="{e(g)}" data-pair="{e(pair)}"')
            if err is not None:
                errs.append(abs(err))
        summary.append([e(g), e(", ".join(members)), _f(max(errs) if errs else None, ".3f")])
    return (
        f"<h3>Trajectory groups</h3><p>{len(groups)} groups found by name prefix; each group's "
        f"own pairs (as in the paper's Table 4). The true value is the angle between the "
        f"commanded directions{' through the simulated stage axes' if truth else ' (exact on an orthogonal stage)'}; "
        f"error = measured − true.</p>"
        + _table(head, rows, "groups", attrs)
        + _table(["group", "trajectories", "max |error| / °"], summary, "group-summary")
    )


def _lines_html(results: Results, residuals: dict[str, LineResiduals]) -> str:
    head = [
        "line",
        "points",
        "used",
        "rejected indices",
        "rms residual / µm",
        "travel / mm",
        "LSQ / µm",
        "min zone / µm",
        "U (LSQ) / µm",
        "noise floor / µm",
        "noise-limited",
        "each plane: LSQ / min zone / µm",
        "angle to U, V, W / °",
    ]
    rows = []
    for name, ln in results.lines.items():
        st = straightness_record(ln, residuals.get(name))
        su = ln.straightness_u
        p = (st.planes if st is not None else None) or {}
        labels = plane_labels(name, st)
        per_plane = "; ".join(
            f"{e(labels[k])}: {_f(p[k].lsq, '.2f', 1000)} / {_f(p[k].min_zone, '.2f', 1000)}"
            for k in ("e1", "e2")
            if k in p
        )
        limited = su.noise_limited if su is not None else None
        rows.append(
            [
                e(name),
                e(ln.points if ln.points is not None else ""),
                e(ln.used if ln.used is not None else ""),
                e(", ".join(str(i) for i in ln.rejected) or "none"),
                _f(ln.rms_residual_mm, ".2f", 1000),
                _f(ln.travel_mm, ".3f"),
                _f(st.lsq if st is not None else None, ".2f", 1000),
                _f(st.min_zone if st is not None else None, ".2f", 1000),
                _f(su.U_lsq_mm if su is not None else None, ".2f", 1000),
                _f(su.noise_floor_lsq_mm if su is not None else None, ".2f", 1000),
                "—" if limited is None else ("yes" if limited else "no"),
                per_plane or "—",
                e(", ".join(_f(c, ".3f") for c in ln.direction_angles_deg or [])),
            ]
        )
    return (
        "<p>Straightness is evaluated in the two planes that contain each fitted line, each "
        "named by the line and the measurement axis its deviations are read along (x–V: the "
        "plane of line x and axis V), against the least-squares line (LSQ band) and the minimum "
        "zone (min zone ≤ LSQ). The LSQ and min zone columns give the larger of the two planes. "
        "The noise floor is the LSQ straightness the readings' noise alone gives a straight line; "
        "U is the noise's spread of the value (k = 2).</p>" + _table(head, rows, "lines")
    )


def _compensation_html(results: Results) -> str:
    comp = results.compensation
    if comp is None or comp.matrix is None or comp.axes is None:
        reason = comp.reason if comp is not None and comp.reason is not None else "not computed"
        return f"<p>No compensation: {e(reason)}.</p>"
    m = np.asarray(comp.axes, dtype=float)
    c = np.asarray(comp.matrix, dtype=float)
    resid = float(np.abs(m @ c - np.eye(3)).max())
    return (
        "<p>O-XGH is the orthogonal frame that shares X with the stage and contains the stage's "
        "XY plane (Y on the +G side, Z on the +H side). <b>To reach a point r = (x, g, h) given in "
        "O-XGH (mm), command the stage to C·r.</b> The columns of M are the stage's X, Y, Z unit "
        f"vectors expressed in O-XGH; C = M⁻¹ (here max |M·C − I| = {resid:.1e}).</p>"
        f'<div style="display:flex;gap:3em;flex-wrap:wrap"><div><b>C</b> (compensation matrix)'
        f"{_matrix(c)}</div><div><b>M</b> (stage axes){_matrix(m)}</div></div>"
    )


def _settings_text(record: BaseModel) -> str:
    """``name = value, …`` of a settings record's scalar fields, as results.json gives them."""
    fields = record.model_dump(by_alias=True, exclude_unset=True)
    return ", ".join(f"{k} = {v}" for k, v in fields.items() if not isinstance(v, dict))


def _method_html(results: Results) -> str:
    m = results.method
    if m is None:  # a results.json older than the method block
        rows = [
            ["analysis", "—"],
            ["line fit", "— (centroid + first right singular vector)"],
            ["gross errors", "—"],
            ["scale calibration", "—"],
            ["uncertainty", ""],
            ["reading resolution", e(_f(None, ".3g") + " mm")],
        ]
    else:
        out = m.outliers
        if out.method == "robust":
            rej = (
                f"robust: drop the worst point beyond k·s = {e(out.k)}·s (s the robust RMS "
                f"distance √(median d²/ln 2)), refit, at most {e(out.max_fraction)} of a line's points"
            )
        elif out.method == "fixed":
            rej = f"fixed threshold {e(out.threshold_mm)} mm (the paper's rule), at most {e(out.max_fraction)} of a line's points"
        else:
            rej = e(out.method)
        note = m.scale_calibration_note
        rows = [
            ["analysis", e(m.analysis)],
            ["line fit", e(m.line_fit) + " (centroid + first right singular vector)"],
            ["gross errors", rej],
            ["scale calibration", e(m.scale_calibration) + (f" — {e(note)}" if note else "")],
            ["uncertainty", e(_settings_text(m.uncertainty))],
            ["reading resolution", e(_f(m.resolution_mm, ".3g") + " mm")],
        ]
    sign = results.deviation_sign
    rows += [
        [
            "angles",
            "included angle of the oriented fitted directions, atan2(|a×b|, a·b), in (0°, 180°)",
        ],
        [
            "sign",
            e(sign if sign is not None else "deviation = angle − 90°; positive means obtuse"),
        ],
    ]
    if m is not None and m.type_b is not None:
        rows.append(["type-B inputs", e(_settings_text(m.type_b))])
    return _table(["", ""], rows, "kv")


def _figures_html(figs: list[FigureFile], kind: str) -> str:
    return "".join(_img(f) for f in figs if f.kind == kind)


def render_html(run: RunData, figs: list[FigureFile]) -> str:
    """The whole report.html text of a run and its figures.

    The certificate first (its headline is the page's first heading; printed,
    it is page one), then the details: budget, calibration, run, all angles,
    lines, compensation, figures, method.
    """
    campaign, results, run_dir = run.campaign, run.results, run.run_dir
    title = f"orthod report — {campaign.get('name', run_dir.name)}"
    parts = [
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>'
        f"<style>{_CSS}</style></head><body>",
        certificate_html(run, run.partial),
    ]
    if run.notes:
        parts.append('<ul class="note">' + "".join(f"<li>{e(n)}</li>" for n in run.notes) + "</ul>")
    parts.append('<section id="details">')
    if results is not None:
        parts.append(
            '<h2 id="budget">Uncertainty budget (ISO/IEC Guide 98-3)</h2>' + budget_html(results)
        )
        parts.append("<h2>Scale calibration</h2>" + calibration_html(results))
    parts.append("<h2>Campaign and bench</h2>" + _identity_html(run_dir, campaign, results))
    parts.append("<h2>Run</h2>" + _status_html(run.status))
    if results is not None:
        parts.append(
            '<h2 id="angles">Included angles</h2>' + _angles_html(results, run.names, campaign)
        )
        parts.append("<h2>Lines</h2>" + _lines_html(results, run.residuals))
        parts.append("<h2>Compensation</h2>" + _compensation_html(results))
        if results.compensation_applied is not None:
            parts.append(
                '<h2 id="verification">Verification: before and after</h2>'
                + verification_html(run_dir, results)
            )
    if results is None or run.partial is not None:
        per: dict[str, int] = {}
        for s in run.samples:
            per[s.trajectory] = per.get(s.trajectory, 0) + 1
        rows = [[e(k), e(v)] for k, v in per.items()]
        head = "<h2>Points acquired</h2><p>"
        head += (
            "No analysis: the run has no results. "
            if results is None
            else "The run has no results.json; the angles above are from its complete lines. "
        )
        parts.append(
            head + "Completed points are kept in samples.csv; a run that stopped can be "
            "completed with <code>orthod run CAMPAIGN.yaml --resume RUN_DIR</code>.</p>"
            + (_table(["trajectory", "points"], rows, "acquired") if rows else "<p>none</p>")
        )
    if figs:
        parts.append("<h2>Figures</h2>")
        parts.append(
            "<h3>Measured points and fitted lines (paper Fig. 7)</h3>"
            + _figures_html(figs, "points-3d")
        )
        if any(f.kind == "polar" for f in figs):
            parts.append(
                "<h3>Residuals σ against azimuth η (paper Figs. 8–9)</h3><p>σ is a point's distance "
                "to its fitted line, η its azimuth about the line from e1 towards e2 = d × e1 "
                "(e1: the U/V/W axis least aligned with the line, made ⟂ it). Rejected points: ×.</p>"
                + _figures_html(figs, "polar")
            )
            parts.append(
                "<h3>Straightness residuals along travel</h3><p>Deviation from the fitted line in "
                "each of the two planes containing it; dashed: the LSQ band of the points used.</p>"
                + _figures_html(figs, "straightness")
            )
    if results is not None:
        parts.append("<h2>Method</h2>" + _method_html(results))
    parts.append(
        f'<p class="note">Generated by orthod from {e(run_dir.name)}; numbers in files are at '
        "full precision, rounded here for reading.</p></section></body></html>"
    )
    return "\n".join(parts) + "\n"
