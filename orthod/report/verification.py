"""The report's verification section: a run made through another run's compensation.

A verification run (``orthod run --compensation RUN_DIR``, docs/reference.md §4) records
``compensation_applied: {run, matrix}``. When the earlier run sits beside
this one (the same runs directory), its angles are shown next to these:
before (the stage as it is) and after (the compensated axes).
"""

from __future__ import annotations

import json
from pathlib import Path

from orthod.estimate.results import AngleRecord, Results, parse_results
from orthod.report.markup import e, fmt, table, verdict_cell


def _load_before(run_dir: Path, run_id: str) -> tuple[Results | None, str]:
    path = run_dir.parent / run_id / "results.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None, f"the earlier run {run_id} is not beside this one ({path} not readable)"
    if not isinstance(doc, dict) or not isinstance(doc.get("angles"), dict):
        return None, f"{path} has no angles table"
    try:
        return parse_results(doc, str(path)), ""
    except ValueError as exc:  # angles there, but not a results document
        return None, str(exc)


def _cell(a: AngleRecord | None) -> list[str]:
    """An angle ± U and its verdict, or dashes where the run has no such pair."""
    if a is None:
        return ["—", "—"]
    return [
        e(f"{fmt(a.angle_deg, '.5f')} ± {fmt(a.U_deg, '.5f')}"),
        verdict_cell(a.verdict if a.verdict is not None else "—"),
    ]


def verification_html(run_dir: Path, results: Results) -> str:
    """HTML of the section ("" when ``results`` is not of a verification run)."""
    applied = results.compensation_applied
    if applied is None:
        return ""
    run_id = applied.run or ""
    firmware = applied.firmware
    before: Results | None
    if firmware is not None:
        # through the controller's own skew correction (docs/reference.md §12)
        if run_id:
            before, note = _load_before(Path(run_dir), run_id)
        else:
            before, note = None, "no run beside this one records applying these factors"
        profile = applied.profile or ""
        factors = "".join(
            f"<li>{e(p)} = {e(f'{f:+.9f}')}</li>"
            for p, f in (("xy", firmware.xy), ("xz", firmware.xz), ("yz", firmware.yz))
        )
        head = (
            "<p>This is a verification run through the firmware's skew correction: every "
            "planned target t (O-XGH, origin at machine zero) was sent to the controller as "
            "the G-code position t, and the controller's own transform moved the axes. The "
            "factors in force during the run"
            + (f" (profile <b>{e(profile)}</b>)" if profile else "")
            + f":</p><ul>{factors}</ul>"
            + (
                f"<p>They were measured in run <b>{e(run_id)}</b> (before, below); "
                if run_id
                else "<p>"
            )
            + "the angles after are those of the compensated axes; a square machine reads "
            "90° within U.</p>"
        )
    else:
        before, note = _load_before(Path(run_dir), run_id)
        head = (
            f"<p>This is a verification run: every planned target t (O-XGH, origin at machine "
            f"zero) was commanded as C·t with the compensation of run <b>{e(run_id)}</b>, so "
            "the angles below are those of the compensated axes; a square machine reads 90° "
            "within U.</p>"
        )

    rows = []
    for pair, after in results.angles.items():
        prev = before.angles.get(pair) if before is not None else None
        rows.append([e(pair), *_cell(prev), *_cell(after)])
    cols = ["pair", "before / °  (± U)", "verdict", "after / °  (± U)", "verdict"]
    rows.append(
        [
            "<b>stage</b>",
            "",
            verdict_cell(before.verdict or "—") if before is not None else "—",
            "",
            verdict_cell(results.verdict or "—"),
        ]
    )
    out = head + table(cols, rows, "verification")
    if note:
        out += f'<p class="note">Before: {e(note)}.</p>'
    return out
