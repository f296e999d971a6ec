"""The report's PNG figures (matplotlib, Agg, no pyplot state; same data → same bytes).

- ``points-3d``: measured points and fitted lines in 3-D, Q-UVW, mm (paper
  Fig. 7); one per trajectory group, or one for the whole run.
- ``polar``: residual σ (µm) against azimuth η about the line (paper
  Figs. 8–9); one per trajectory.
- ``straightness``: deviations from the fitted line (µm) along the line
  (mm), in its two orthogonal planes; one per trajectory.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from orthod.estimate.analysis import TrajectorySamples
from orthod.estimate.results import Straightness, StraightnessU
from orthod.report.run import (
    LineResiduals,
    RunData,
    plane_axis,
    straightness_record,
    trajectory_groups,
)

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with the report
    from matplotlib.figure import Figure

FIGURE_PREFIX = "fig-"
FIGURE_KINDS = ("points-3d", "polar", "straightness")
_DPI = 100


@dataclass(frozen=True)
class FigureFile:
    """One PNG figure: its kind, what it shows, its file name and bytes."""

    kind: str  # one of FIGURE_KINDS
    subject: str  # trajectory name, group name, or "all"
    title: str
    filename: str
    png: bytes


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name) or "_"


def _new_figure(w_in: float, h_in: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Figure) -> bytes:
    """The figure as a 64-colour palette PNG.

    A quarter of the size of matplotlib's RGBA PNG (a Table 4 report of 42
    figures stays under a megabyte or so, small enough to mail) and no
    Software/time metadata: the same data gives the same bytes.
    """
    from PIL import Image

    raw = io.BytesIO()
    fig.savefig(raw, format="rgba", dpi=_DPI)  # the Agg canvas's pixels, row by row
    w, h = fig.canvas.get_width_height()
    rgb = np.frombuffer(raw.getvalue(), dtype=np.uint8).reshape(h, w, 4)[..., :3]
    img = Image.fromarray(np.ascontiguousarray(rgb)).quantize(
        colors=64, method=Image.Quantize.FASTOCTREE
    )
    buf = io.BytesIO()
    img.save(buf, format="png")
    return buf.getvalue()


_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b")


def figure_points_3d(
    residuals: list[LineResiduals], raw: list[TrajectorySamples], title: str
) -> bytes:
    """Measured points (Q-UVW, mm) and, where fitted, each line across its points (Fig. 7)."""
    fig = _new_figure(6.0, 5.2)
    ax = fig.add_subplot(projection="3d")
    fitted = {r.name: r for r in residuals}
    for k, t in enumerate(raw):
        c = _COLOURS[k % len(_COLOURS)]
        r = fitted.get(t.name)
        pts = r.points_mm if r is not None else np.asarray(t.s, dtype=float)
        used = r.used if r is not None else np.ones(len(pts), dtype=bool)
        ax.scatter(*pts[used].T, s=9, color=c, depthshade=False, label=f"{t.name} points")
        if (~used).any():
            ax.scatter(*pts[~used].T, s=30, color="k", marker="x", depthshade=False)
        if r is not None:
            lo, hi = float(r.along_mm.min()), float(r.along_mm.max())
            ends = r.point_mm + np.outer([lo, hi], r.direction)
            ax.plot(*ends.T, color=c, linewidth=1.2, label=f"{t.name} fitted line")
    ax.set_xlabel("u / mm")
    ax.set_ylabel("v / mm")
    ax.set_zlabel("w / mm")
    allp = np.vstack([np.asarray(t.s, dtype=float) for t in raw])
    mid = (allp.max(axis=0) + allp.min(axis=0)) / 2
    half = max(float(np.ptp(allp, axis=0).max()) / 2, 1e-3) * 1.05
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_title(title, fontsize=10)
    if len(raw) <= 6:
        ax.legend(fontsize=7, loc="upper left")
    fig.subplots_adjust(left=0.02, right=0.95, bottom=0.04, top=0.92)
    return _png(fig)


def figure_polar(r: LineResiduals) -> bytes:
    """σ (µm, radius) against η (deg, angle) of every point of one line (paper Fig. 9)."""
    fig = _new_figure(4.4, 4.2)
    from matplotlib.projections.polar import PolarAxes

    ax = fig.add_subplot(projection="polar")
    assert isinstance(ax, PolarAxes)
    th = np.radians(r.eta_deg)
    s_um = r.sigma_mm * 1000.0
    ax.scatter(th[r.used], s_um[r.used], s=14, color=_COLOURS[0], label="used")
    if (~r.used).any():
        ax.scatter(th[~r.used], s_um[~r.used], s=36, color="#d62728", marker="x", label="rejected")
        ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(-0.15, -0.12))
    ax.set_rlim(0, max(float(s_um.max()) * 1.1, 1e-3))
    ax.set_title(f"{r.name}: residual σ / µm against azimuth η", fontsize=10)
    ax.tick_params(labelsize=7)
    fig.subplots_adjust(left=0.1, right=0.9, bottom=0.08, top=0.86)
    return _png(fig)


def figure_straightness(
    r: LineResiduals, record: Straightness | None, noise: StraightnessU | None = None
) -> bytes:
    """Deviation from the fitted line (µm) along it (mm) in both orthogonal planes.

    ``noise`` (results.json's ``straightness_u``): each plane's noise floor is
    drawn as a grey band of that width about the line — what noise alone spans.
    """
    noise_planes = (noise.planes if noise is not None else None) or {}
    fig = _new_figure(6.0, 4.6)
    order = np.argsort(r.along_mm)
    planes = (record.planes if record is not None else None) or {}
    for k, (label, y, e) in enumerate((("e1", r.y1_mm, r.e1), ("e2", r.y2_mm, r.e2))):
        ax = fig.add_subplot(2, 1, k + 1)
        y_um = y * 1000.0
        keep = r.used[order]
        ax.axhline(0.0, color="0.5", linewidth=0.8)
        ax.plot(r.along_mm[order][keep], y_um[order][keep], "o-", ms=3, lw=0.8, color=_COLOURS[k])
        if (~r.used).any():
            ax.plot(r.along_mm[~r.used], y_um[~r.used], "x", ms=6, color="#d62728")
        if r.used.any():
            for v in (y_um[r.used].max(), y_um[r.used].min()):
                ax.axhline(float(v), color=_COLOURS[k], linestyle="--", linewidth=0.7)
        noise_plane = noise_planes.get(label)
        floor = noise_plane.noise_floor_lsq_mm if noise_plane is not None else None
        if floor is not None and floor > 0:
            ax.axhspan(-floor * 500.0, floor * 500.0, color="0.85", zorder=0, linewidth=0)
        p = planes.get(label)
        axis = plane_axis(e)
        txt = f"plane {r.name}–{axis} (deviation along {axis})"
        if p is not None:
            txt += f": LSQ {p.lsq * 1000:.2f} µm, min zone {p.min_zone * 1000:.2f} µm"
        if floor is not None:
            txt += f"; noise floor {floor * 1000:.1f} µm (grey)"
        ax.set_title(txt, fontsize=8)
        ax.set_ylabel("dev. / µm", fontsize=8)
        ax.tick_params(labelsize=7)
        if k == 1:
            ax.set_xlabel("along the fitted line / mm", fontsize=8)
    fig.suptitle(f"{r.name}: straightness residuals", fontsize=10)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.11, top=0.88, hspace=0.55)
    return _png(fig)


def build_figures(run: RunData) -> list[FigureFile]:
    """Every figure of a run: 3-D points per group (or all), then polar and
    straightness per fitted trajectory, in campaign order."""
    trajs, residuals = run.trajectories, run.residuals
    figs: list[FigureFile] = []
    if not trajs:
        return figs
    groups = trajectory_groups([t.name for t in trajs])
    subsets = (
        [(g, [t for t in trajs if t.name in m]) for g, m in groups.items()]
        if groups
        else [("all", trajs)]
    )
    for g, sub in subsets:
        title = (
            f"group {g}: measured points and fitted lines (Q-UVW)"
            if groups
            else "all trajectories: measured points and fitted lines (Q-UVW)"
        )
        if not residuals:
            title = title.replace(" and fitted lines", "")
        png = figure_points_3d([residuals[t.name] for t in sub if t.name in residuals], sub, title)
        figs.append(FigureFile("points-3d", g, title, f"{FIGURE_PREFIX}3d-{_safe(g)}.png", png))
    for t in trajs:
        r = residuals.get(t.name)
        if r is None:
            continue
        figs.append(
            FigureFile(
                "polar",
                t.name,
                f"{t.name}: residual σ against azimuth η (paper Fig. 9)",
                f"{FIGURE_PREFIX}polar-{_safe(t.name)}.png",
                figure_polar(r),
            )
        )
        rec = straightness_record(run.lines[t.name], r)
        figs.append(
            FigureFile(
                "straightness",
                t.name,
                f"{t.name}: straightness residuals in both planes",
                f"{FIGURE_PREFIX}straightness-{_safe(t.name)}.png",
                figure_straightness(r, rec, run.lines[t.name].straightness_u),
            )
        )
    return figs


def write_figures(run_dir: Path, figs: list[FigureFile]) -> None:
    """Save the figures beside the report, removing figures of an earlier build."""
    keep = {f.filename for f in figs}
    for old in run_dir.glob(f"{FIGURE_PREFIX}*.png"):
        if old.name not in keep:
            old.unlink()
    for f in figs:
        (run_dir / f.filename).write_bytes(f.png)
