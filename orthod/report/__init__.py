"""The report of one run: ``report.html`` and its PNG figures.

``build_report(run_dir)`` reads what the run directory holds (campaign.yaml,
events.jsonl, samples.csv, results.json) and writes ``report.html`` with
every figure embedded as a base64 data URI, so that the one file opens
offline and can be mailed on its own; the same PNGs are saved beside it
(``fig-*.png``). A run without results.json (failed, aborted, killed) still
gets a report of what exists: status, reason, points acquired.

Modules, one job each:

- :mod:`orthod.report.run` — reading the run directory: status from
  events.jsonl, samples, results, residuals about the fitted lines;
- :mod:`orthod.report.figures` — the PNG figures;
- :mod:`orthod.report.render` — the HTML sections and the page.

Trajectory groups (the paper's Table 4: g1x, g1y, g1z, …, g6z) are found by
a common name prefix before a final axis letter; each group's own pairs are
tabulated against the angle between their commanded directions.

It may import ``orthod.machine`` (the axes of a simulated bench's angles),
``orthod.estimate`` (the typed results document, a partial analysis) and
the shared ground (``config``, ``errors``, ``store``, ``traceability``);
never ``orthod.campaign``, ``orthod.study``, ``orthod.daemon``,
``orthod.cli`` or ``sim_backends``.
"""

from __future__ import annotations

from pathlib import Path

from orthod.report.figures import FIGURE_KINDS, FigureFile, build_figures, write_figures
from orthod.report.render import render_html
from orthod.report.run import (
    LineResiduals,
    RunData,
    RunStatus,
    line_residuals,
    load_run,
    run_status,
    trajectory_groups,
)
from orthod.store import atomic_write_text, storage_error

REPORT_NAME = "report.html"


def build_report(run_dir: Path) -> Path:
    """Write ``report.html`` (figures embedded) and ``fig-*.png`` in ``run_dir``; return its path.

    Works on any run directory, complete or not: without results.json the
    report shows status, reason and the points acquired.
    """
    run = load_run(Path(run_dir))
    figs = build_figures(run)
    out = run.run_dir / REPORT_NAME
    html = render_html(run, figs)
    try:
        write_figures(run.run_dir, figs)
        atomic_write_text(out, html)
    except OSError as exc:  # read-only, full, or a directory where report.html goes
        raise storage_error(exc, out) from None
    return out


__all__ = [
    "FIGURE_KINDS",
    "REPORT_NAME",
    "FigureFile",
    "LineResiduals",
    "RunData",
    "RunStatus",
    "build_report",
    "line_residuals",
    "load_run",
    "run_status",
    "trajectory_groups",
]
