"""The report's verification section: a run made through another run's compensation.

A verification run (``orthod run --compensation RUN_DIR``, docs/reference.md §4) records
``compensation_applied: {run, matrix}``. When the earlier run sits beside
this one (the same runs directory), its angles are shown next to these:
before (the stage as it is) and after (the compensated axes).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def _load_before(run_dir: Path, run_id: str) -> tuple[dict | None, str]:
    path = run_dir.parent / run_id / "results.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None, f"the earlier run {run_id} is not beside this one ({path} not readable)"
    if not isinstance(doc, dict) or not isinstance(doc.get("angles"), dict):
        return None, f"{path} has no angles table"
    return doc, ""


def verification_html(run_dir: Path, results: dict, table: Any, e: Any, verdict: Any) -> str:
    """HTML of the section; ``table``, ``e`` and ``verdict`` are the report's own
    helpers (rows of escaped cells, escaping, a verdict cell)."""
    applied = results.get("compensation_applied")
    if not isinstance(applied, dict):
        return ""
    run_id = str(applied.get("run") or "")
    firmware = applied.get("firmware")
    if isinstance(firmware, dict):
        # through the controller's own skew correction (docs/reference.md §12)
        if run_id:
            before, note = _load_before(Path(run_dir), run_id)
        else:
            before, note = None, "no run beside this one records applying these factors"
        profile = str(applied.get("profile") or "")
        factors = "".join(
            f"<li>{e(p)} = {e(f'{float(firmware[p]):+.9f}')}</li>"
            for p in ("xy", "xz", "yz")
            if p in firmware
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

    def cell(a: dict | None) -> list[str]:
        if not isinstance(a, dict):
            return ["—", "—"]
        return [
            e(f"{a['angle_deg']:.5f} ± {a['U_deg']:.5f}"),
            verdict(a.get("verdict", "—")),
        ]

    rows = []
    for pair, after in (results.get("angles") or {}).items():
        prev = (before or {}).get("angles", {}).get(pair) if before else None
        rows.append([e(pair), *cell(prev), *cell(after)])
    cols = ["pair", "before / °  (± U)", "verdict", "after / °  (± U)", "verdict"]
    rows.append(
        [
            "<b>stage</b>",
            "",
            verdict(before.get("verdict", "—")) if before else "—",
            "",
            verdict(results.get("verdict", "—")),
        ]
    )
    out = head + table(cols, rows, "verification")
    if note:
        out += f'<p class="note">Before: {e(note)}.</p>'
    return out
