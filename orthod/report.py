"""The report of one run (SPEC §5): ``report.html`` and its PNG figures.

``build_report(run_dir)`` reads what the run directory holds (campaign.yaml,
events.jsonl, samples.csv, results.json) and writes ``report.html`` with
every figure embedded as a base64 data URI, so that the one file opens
offline and can be mailed on its own; the same PNGs are saved beside it
(``fig-*.png``). A run without results.json (failed, aborted, killed) still
gets a report of what exists: status, reason, points acquired.

Figures (matplotlib, Agg, no pyplot state; same data → same bytes):

- ``points-3d``: measured points and fitted lines in 3-D, Q-UVW, mm (paper
  Fig. 7); one per trajectory group, or one for the whole run.
- ``polar``: residual σ (µm) against azimuth η about the line (paper
  Figs. 8–9); one per trajectory.
- ``straightness``: deviations from the fitted line (µm) along the line
  (mm), in its two orthogonal planes (d, e1) and (d, e2); one per trajectory.

Trajectory groups (the paper's Table 4: g1x, g1y, g1z, …, g6z) are found by
a common name prefix before a final axis letter; each group's own pairs are
tabulated against the angle between their commanded directions.

Residuals are taken from results.json where it has them
(``lines.*.residuals``, ``lines.*.straightness_mm``); where it does not they
are computed from samples.csv and the fitted line, with the readings
divided by ``calibration.scale_factors`` when the analysis applied them.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from orthod.errors import OrthodError, UserInputError
from orthod.estimate.analysis import TrajectorySamples
from orthod.estimate.straightness import plane_straightness, reference_axes
from orthod.store import atomic_write_text, read_events, read_samples, to_trajectories

REPORT_NAME = "report.html"
FIGURE_PREFIX = "fig-"
FIGURE_KINDS = ("points-3d", "polar", "straightness")
URAD_PER_DEG = math.pi / 180 * 1e6
ARCSEC_PER_DEG = 3600.0
_GROUP_RE = re.compile(r"^(?P<prefix>.+?)[-_.]?(?P<axis>[xyzXYZ])$")
_DPI = 100


# -- data ----------------------------------------------------------------------
@dataclass(frozen=True)
class LineResiduals:
    """One trajectory's points about its fitted line (Q-UVW, mm).

    ``along_mm`` is the coordinate of each point's foot along the line from
    its centroid; ``y1_mm``/``y2_mm`` the deviations in the planes (d, e1)
    and (d, e2); σ = √(y1² + y2²), η = atan2(y2, y1) in [0°, 360°).
    """

    name: str
    index: np.ndarray  # (N,) point index
    points_mm: np.ndarray  # (N, 3) readings as fitted (scale-corrected when calibrated)
    point_mm: np.ndarray  # (3,) line centroid
    direction: np.ndarray  # (3,) unit direction
    e1: np.ndarray
    e2: np.ndarray
    along_mm: np.ndarray
    y1_mm: np.ndarray
    y2_mm: np.ndarray
    sigma_mm: np.ndarray
    eta_deg: np.ndarray
    used: np.ndarray  # (N,) bool: kept by the gross-error rejection


@dataclass
class RunStatus:
    """What events.jsonl and samples.csv say about how the run went."""

    status: str = "unknown"
    reason: str = ""
    started: str | None = None
    ended: str | None = None
    wall_s: float | None = None
    bench_clock_s: float | None = None  # last sample's time_s (simulated time on a sim bench)
    total_points: int | None = None
    acquired: int = 0
    estimated_s: float | None = None
    counts: dict[str, int] = field(default_factory=dict)
    resumes: int = 0
    faults: list[dict] = field(default_factory=list)


def line_residuals(
    traj: TrajectorySamples, line: dict, scale_factors: np.ndarray | None = None
) -> LineResiduals:
    """Residuals of one trajectory's samples about its fitted line in results.json."""
    pts = np.asarray(traj.s, dtype=float)
    if scale_factors is not None:
        pts = pts / scale_factors
    point = np.asarray(line["point_mm"], dtype=float)
    d = np.asarray(line["direction"], dtype=float)
    d = d / np.linalg.norm(d)
    rel = pts - point
    along = rel @ d
    perp = rel - np.outer(along, d)
    planes = (line.get("straightness_mm") or {}).get("planes") or {}
    try:
        e1 = np.asarray(planes["e1"]["deviation_direction"], dtype=float)
        e2 = np.asarray(planes["e2"]["deviation_direction"], dtype=float)
    except (KeyError, TypeError):
        e1, e2 = reference_axes(d)
    y1, y2 = perp @ e1, perp @ e2
    sigma = np.hypot(y1, y2)
    eta = np.degrees(np.arctan2(y2, y1)) % 360.0
    res = line.get("residuals") or {}
    if "sigma_mm" in res and "eta_deg" in res:
        # the estimator's own σ, η win; matched by point index
        by_index = dict(
            zip(
                res.get("index", traj.index.tolist()),
                zip(res["sigma_mm"], res["eta_deg"], strict=True),
                strict=True,
            )
        )
        if all(int(i) in by_index for i in traj.index):
            sigma = np.array([by_index[int(i)][0] for i in traj.index], dtype=float)
            eta = np.array([by_index[int(i)][1] for i in traj.index], dtype=float)
            y1 = sigma * np.cos(np.radians(eta))
            y2 = sigma * np.sin(np.radians(eta))
    rejected = {int(i) for i in line.get("rejected", [])}
    used = np.array([int(i) not in rejected for i in traj.index], dtype=bool)
    return LineResiduals(
        name=traj.name,
        index=np.asarray(traj.index),
        points_mm=pts,
        point_mm=point,
        direction=d,
        e1=e1,
        e2=e2,
        along_mm=along,
        y1_mm=y1,
        y2_mm=y2,
        sigma_mm=sigma,
        eta_deg=eta,
        used=used,
    )


def _parse_time(t: Any) -> datetime | None:
    try:
        return datetime.fromisoformat(str(t))
    except ValueError:
        return None


def run_status(events: list[dict], samples_count: int, last_time_s: float | None) -> RunStatus:
    """Status, reason, timing and event counts of a run."""
    st = RunStatus(acquired=samples_count, bench_clock_s=last_time_s)
    for ev in events:
        kind = str(ev.get("event", ""))
        st.counts[kind] = st.counts.get(kind, 0) + 1
        if kind in ("start", "resume_run"):
            if st.started is None:
                st.started = ev.get("t")
            if ev.get("total_points") is not None:
                st.total_points = int(ev["total_points"])
            if ev.get("estimated_duration_s") is not None and st.estimated_s is None:
                st.estimated_s = float(ev["estimated_duration_s"])
            if kind == "resume_run":
                st.resumes += 1
        elif kind == "stop":
            st.status = str(ev.get("status", "unknown"))
            st.reason = str(ev.get("reason", "") or "")
            st.ended = ev.get("t")
        elif kind == "fault":
            st.faults.append(ev)
    if events and not any(ev.get("event") == "stop" for ev in events):
        st.status = "incomplete"
        st.reason = "no stop event: the run was killed or is still running"
    if st.started and st.ended:
        t0, t1 = _parse_time(st.started), _parse_time(st.ended)
        if t0 is not None and t1 is not None:
            st.wall_s = (t1 - t0).total_seconds()
    return st


def trajectory_groups(names: list[str]) -> dict[str, list[str]]:
    """Groups of trajectories sharing a name prefix before a final axis letter.

    ``g1x, g1y, g1z, g2x, …`` → ``{"g1": [...], "g2": [...]}``; only groups
    of two or more; ``x, y, z`` (no prefix) has none.
    """
    groups: dict[str, list[str]] = {}
    for n in names:
        m = _GROUP_RE.match(n)
        if m:
            groups.setdefault(m.group("prefix"), []).append(n)
    return {k: v for k, v in groups.items() if len(v) >= 2}


def _angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b))))


def _stage_directions(results: dict | None, campaign: dict) -> dict[str, np.ndarray]:
    """Commanded unit direction of each trajectory, stage coordinates."""
    out: dict[str, np.ndarray] = {}
    axes = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
    for t in campaign.get("trajectories") or []:
        try:
            d = t["direction"]
            v = np.asarray(axes[d] if isinstance(d, str) else d, dtype=float)
            out[str(t["name"])] = v / np.linalg.norm(v)
        except (KeyError, TypeError, ValueError):
            continue
    for name, line in ((results or {}).get("lines") or {}).items():
        if line.get("stage_direction") is not None:
            out[name] = np.asarray(line["stage_direction"], dtype=float)
    return out


def _sim_axes(campaign: dict) -> np.ndarray | None:
    """True stage axes (columns) of a simulated bench, for the true angles of virtual lines."""
    sim = (campaign.get("bench") or {}).get("sim") if isinstance(campaign, dict) else None
    if not isinstance(sim, dict):
        return None
    try:
        from sim_backends.bench import axes_from_angles

        a = (sim.get("stage") or {}).get("angles_deg") or {}
        return axes_from_angles(
            float(a.get("xy", 90.0)), float(a.get("xz", 90.0)), float(a.get("yz", 90.0))
        )
    except Exception:
        return None


# -- figures -------------------------------------------------------------------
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


def _new_figure(w_in: float, h_in: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _png(fig: Any) -> bytes:
    """The figure as a 64-colour palette PNG.

    A quarter of the size of matplotlib's RGBA PNG (a Table 4 report of 42
    figures stays under a megabyte or so, small enough to mail) and no
    Software/time metadata: the same data gives the same bytes.
    """
    from PIL import Image

    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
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
    ax = fig.add_subplot(projection="polar")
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


def figure_straightness(r: LineResiduals, record: dict) -> bytes:
    """Deviation from the fitted line (µm) along it (mm) in both orthogonal planes."""
    fig = _new_figure(6.0, 4.6)
    order = np.argsort(r.along_mm)
    planes = record.get("planes") or {}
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
        p = planes.get(label) or {}
        txt = f"plane (d, {label}), {label} = ({e[0]:+.3f}, {e[1]:+.3f}, {e[2]:+.3f})"
        if p.get("lsq") is not None:
            txt += f": LSQ {p['lsq'] * 1000:.2f} µm"
        if p.get("min_zone") is not None:
            txt += f", min zone {p['min_zone'] * 1000:.2f} µm"
        ax.set_title(txt, fontsize=8)
        ax.set_ylabel("dev. / µm", fontsize=8)
        ax.tick_params(labelsize=7)
        if k == 1:
            ax.set_xlabel("along the fitted line / mm", fontsize=8)
    fig.suptitle(f"{r.name}: straightness residuals", fontsize=10)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.11, top=0.88, hspace=0.55)
    return _png(fig)


# -- HTML helpers --------------------------------------------------------------
def e(v: Any) -> str:
    """Escaped text of any value."""
    return html.escape(str(v), quote=True)


def _f(v: Any, fmt: str, scale: float = 1.0) -> str:
    if v is None or not isinstance(v, int | float) or not math.isfinite(float(v)):
        return "—"
    return format(float(v) * scale, fmt)


def _table(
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


def _verdict_cell(v: Any) -> str:
    cls = {"orthogonal": "ok", "non-orthogonal": "bad", "undecided": "warn"}.get(str(v), "")
    return f'<span class="{cls}">{e(v)}</span>'


def _matrix(m: Any) -> str:
    rows = "".join(
        "<tr>" + "".join(f"<td>{_f(x, '+.9f')}</td>" for x in row) + "</tr>" for row in m
    )
    return f'<table class="matrix">{rows}</table>'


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
"""


# -- the report ----------------------------------------------------------------
def _load_json(path: Path) -> tuple[dict | None, str]:
    if not path.exists():
        return None, "no results.json: the run did not complete an analysis"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return None, f"results.json cannot be read: {exc}"
    if not isinstance(data, dict):
        return None, "results.json is not a JSON object"
    return data, ""


def _load_campaign(path: Path) -> tuple[dict, str]:
    if not path.exists():
        return {}, "no campaign.yaml in the run directory"
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        return {}, f"campaign.yaml cannot be read: {exc}"
    return (data if isinstance(data, dict) else {}), ""


def _identity_html(run_dir: Path, campaign: dict, results: dict | None) -> str:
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
        ["campaign", e(campaign.get("name", (results or {}).get("run", {}).get("name", "—")))],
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
        frows = [
            [
                e(f.get("t", "")),
                e(f.get("device", "")),
                e(f"{f.get('trajectory', '')} {f.get('index', '')}"),
                e(f.get("error", "")),
            ]
            for f in st.faults[:50]
        ]
        out += "<h3>Faults</h3>" + _table(["time", "device", "point", "error"], frows)
    return out


def _angle_rows(results: dict, keys: list[str], truth: dict[str, float]) -> tuple[list, list]:
    rows, attrs = [], []
    for pair in keys:
        a = results["angles"][pair]
        row = [
            e(pair),
            _f(a.get("angle_deg"), ".5f"),
            _f(a.get("deviation_deg"), "+.5f"),
            _f(a.get("deviation_urad"), "+.1f"),
            _f(a.get("deviation_arcsec"), "+.2f"),
            _f(a.get("U_deg"), ".5f"),
            e(a.get("k", "")),
            _verdict_cell(a.get("verdict")),
        ]
        if truth:
            t = truth.get(pair)
            row += [_f(t, ".5f"), _f(None if t is None else a["angle_deg"] - t, "+.5f")]
        rows.append(row)
        attrs.append(f'data-pair="{e(pair)}"')
    return rows, attrs


def _pair_names(names: list[str]) -> list[tuple[str, str, str]]:
    return [
        (names[i], names[j], names[i] + names[j])
        for i in range(len(names))
        for j in range(i + 1, len(names))
    ]


def _angles_html(results: dict, names: list[str], campaign: dict) -> str:
    angles = results.get("angles") or {}
    thr = results.get("threshold_deg")
    dirs = _stage_directions(results, campaign)
    axes = _sim_axes(campaign)
    truth: dict[str, float] = {}
    commanded: dict[str, float] = {}
    for a, b, pair in _pair_names(names):
        if pair in angles and a in dirs and b in dirs:
            commanded[pair] = _angle_between_deg(dirs[a], dirs[b])
            if axes is not None:
                truth[pair] = _angle_between_deg(axes @ dirs[a], axes @ dirs[b])
    head = ["pair", "angle / °", "dev. / °", "dev. / µrad", "dev. / ″", "U / °", "k", "verdict"]
    if truth:
        head += ["true (sim) / °", "error / °"]
    overall = results.get("verdict") or (
        "orthogonal" if results.get("orthogonal") else "non-orthogonal"
    )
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
    keys = [p for _, _, p in _pair_names(names) if p in angles]
    keys += [p for p in angles if p not in keys]
    rows, attrs = _angle_rows(results, keys, truth)
    table = _table(head, rows, "angles", attrs)
    if groups or len(keys) > 15:
        out += f"<details><summary>All {len(keys)} pairs</summary>{table}</details>"
    else:
        out += table
    return out


def _groups_html(
    results: dict,
    groups: dict[str, list[str]],
    names: list[str],
    commanded: dict[str, float],
    truth: dict[str, float],
) -> str:
    """Each group's own pairs against the angle of their commanded directions (Table 4)."""
    angles = results["angles"]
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
        for a, b, pair in _pair_names(members):
            if pair not in angles:
                continue
            m = angles[pair].get("angle_deg")
            t = ref.get(pair)
            err = None if (t is None or m is None) else m - t
            U = angles[pair].get("U_deg")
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


def _lines_html(results: dict, residuals: dict[str, LineResiduals]) -> str:
    head = [
        "line",
        "points",
        "used",
        "rejected indices",
        "rms residual / µm",
        "travel / mm",
        "LSQ / µm",
        "min zone / µm",
        "LSQ e1 / e2 / µm",
        "min zone e1 / e2 / µm",
        "direction (u, v, w)",
    ]
    rows = []
    for name, ln in (results.get("lines") or {}).items():
        st = _straightness_record(ln, residuals.get(name))
        p = st.get("planes") or {}
        p1, p2 = p.get("e1") or {}, p.get("e2") or {}
        d = ln.get("direction") or []
        rows.append(
            [
                e(name),
                e(ln.get("points", "")),
                e(ln.get("used", "")),
                e(", ".join(str(i) for i in ln.get("rejected", [])) or "none"),
                _f(ln.get("rms_residual_mm"), ".2f", 1000),
                _f(ln.get("travel_mm"), ".3f"),
                _f(st.get("lsq"), ".2f", 1000),
                _f(st.get("min_zone"), ".2f", 1000),
                f"{_f(p1.get('lsq'), '.2f', 1000)} / {_f(p2.get('lsq'), '.2f', 1000)}",
                f"{_f(p1.get('min_zone'), '.2f', 1000)} / {_f(p2.get('min_zone'), '.2f', 1000)}",
                e(", ".join(_f(c, "+.6f") for c in d)),
            ]
        )
    return (
        "<p>Straightness is evaluated in the two planes containing each fitted line, (d, e1) and "
        "(d, e2), against the least-squares line (LSQ band) and the minimum zone "
        "(min zone ≤ LSQ). The LSQ and min zone columns give the larger of the two planes; "
        "e1/e2 give each plane (η reference e1 as in the figures).</p>"
        + _table(head, rows, "lines")
    )


def _straightness_record(line: dict, r: LineResiduals | None) -> dict:
    """results.json's straightness_mm, or the same computed from the residuals."""
    st = line.get("straightness_mm")
    if isinstance(st, dict) and st.get("lsq") is not None:
        return st
    if r is None or not r.used.any():
        return {}
    planes = {}
    for label, y in (("e1", r.y1_mm), ("e2", r.y2_mm)):
        ps = plane_straightness(r.along_mm[r.used], y[r.used])
        planes[label] = {"lsq": ps.lsq_mm, "min_zone": ps.min_zone_mm}
    return {
        "lsq": max(p["lsq"] for p in planes.values()),
        "min_zone": max(p["min_zone"] for p in planes.values()),
        "planes": planes,
    }


def _calibration_html(results: dict) -> str:
    cal = results.get("calibration")
    note = (results.get("method") or {}).get("scale_calibration_note")
    if not isinstance(cal, dict) or not cal.get("scale_factors"):
        return f"<p>No scale calibration was applied{': ' + e(note) if note else ''}.</p>"
    k = cal["scale_factors"]
    tilt = cal.get("tilt_deg") or {}
    rows = [
        [
            e(ax),
            _f(k.get(ax), ".6f"),
            _f(tilt.get(ax), ".3f") if ax in tilt else "— (k &lt; 1: a gain error)",
        ]
        for ax in ("u", "v", "w")
    ]
    return (
        f"<p>Encoder-referenced scale calibration ({e(cal.get('source', ''))}): each reading was "
        "divided by its sensor's factor k before the lines were fitted. A factor k ≥ 1 implies a "
        "beam tilt arccos(1/k) from its face's normal.</p>"
        + _table(["sensor", "scale factor k", "implied tilt / °"], rows)
    )


def _compensation_html(results: dict) -> str:
    comp = results.get("compensation") or {}
    if comp.get("matrix") is None or comp.get("axes") is None:
        return f"<p>No compensation: {e(comp.get('reason', 'not computed'))}.</p>"
    m = np.asarray(comp["axes"], dtype=float)
    c = np.asarray(comp["matrix"], dtype=float)
    resid = float(np.abs(m @ c - np.eye(3)).max())
    return (
        "<p>O-XGH is the orthogonal frame that shares X with the stage and contains the stage's "
        "XY plane (Y on the +G side, Z on the +H side). <b>To reach a point r = (x, g, h) given in "
        "O-XGH (mm), command the stage to C·r.</b> The columns of M are the stage's X, Y, Z unit "
        f"vectors expressed in O-XGH; C = M⁻¹ (here max |M·C − I| = {resid:.1e}).</p>"
        f'<div style="display:flex;gap:3em;flex-wrap:wrap"><div><b>C</b> (compensation matrix)'
        f"{_matrix(c)}</div><div><b>M</b> (stage axes){_matrix(m)}</div></div>"
    )


def _method_html(results: dict) -> str:
    m = results.get("method") or {}
    out = m.get("outliers") or {}
    unc = m.get("uncertainty") or {}
    if out.get("method") == "robust":
        rej = (
            f"robust: drop the worst point beyond k·s = {e(out.get('k'))}·s (s the robust RMS "
            f"distance √(median d²/ln 2)), refit, at most {e(out.get('max_fraction'))} of a line's points"
        )
    elif out.get("method") == "fixed":
        rej = f"fixed threshold {e(out.get('threshold_mm'))} mm (the paper's rule), at most {e(out.get('max_fraction'))} of a line's points"
    else:
        rej = e(out.get("method", "—"))
    rows = [
        ["analysis", e(m.get("analysis", "—"))],
        ["line fit", e(m.get("line_fit", "—")) + " (centroid + first right singular vector)"],
        ["gross errors", rej],
        [
            "scale calibration",
            e(m.get("scale_calibration", "—"))
            + (f" — {e(m['scale_calibration_note'])}" if m.get("scale_calibration_note") else ""),
        ],
        [
            "uncertainty",
            e(", ".join(f"{k} = {v}" for k, v in unc.items() if not isinstance(v, dict))),
        ],
        ["reading resolution", e(_f(m.get("resolution_mm"), ".3g") + " mm")],
        [
            "angles",
            "included angle of the oriented fitted directions, atan2(|a×b|, a·b), in (0°, 180°)",
        ],
        [
            "sign",
            e(results.get("deviation_sign", "deviation = angle − 90°; positive means obtuse")),
        ],
    ]
    tb = m.get("type_b")
    if isinstance(tb, dict):
        rows.append(["type-B inputs", e(", ".join(f"{k} = {v}" for k, v in tb.items()))])
    return _table(["", ""], rows, "kv")


def _figures_html(figs: list[FigureFile], kind: str) -> str:
    return "".join(_img(f) for f in figs if f.kind == kind)


def build_report(run_dir: Path) -> Path:
    """Write ``report.html`` (figures embedded) and ``fig-*.png`` in ``run_dir``; return its path.

    Works on any run directory, complete or not: without results.json the
    report shows status, reason and the points acquired.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserInputError(f"{run_dir}: no such run directory")
    notes: list[str] = []
    campaign, note = _load_campaign(run_dir / "campaign.yaml")
    if note:
        notes.append(note)
    results, note = _load_json(run_dir / "results.json")
    if note:
        notes.append(note)
    if results is not None and not isinstance(results.get("angles"), dict):
        notes.append("results.json has no angles table")
        results = None
    try:
        samples = read_samples(run_dir / "samples.csv")
    except OrthodError as exc:
        samples = []
        notes.append(str(exc))
    events = read_events(run_dir / "events.jsonl")
    trajs = to_trajectories(samples)
    st = run_status(events, len(samples), max((s.time_s for s in samples), default=None))

    lines = (results or {}).get("lines") or {}
    factors = None
    cal = (results or {}).get("calibration")
    if isinstance(cal, dict) and isinstance(cal.get("scale_factors"), dict):
        k = cal["scale_factors"]
        factors = np.array([k["u"], k["v"], k["w"]], dtype=float)
    residuals: dict[str, LineResiduals] = {}
    for t in trajs:
        if t.name in lines:
            try:
                residuals[t.name] = line_residuals(t, lines[t.name], factors)
            except (KeyError, TypeError, ValueError) as exc:
                notes.append(f"line {t.name}: residuals not computed ({exc})")

    names = [t.name for t in trajs] or list(lines)
    figs: list[FigureFile] = []
    if trajs:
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
            png = figure_points_3d(
                [residuals[t.name] for t in sub if t.name in residuals], sub, title
            )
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
            rec = _straightness_record(lines[t.name], r)
            figs.append(
                FigureFile(
                    "straightness",
                    t.name,
                    f"{t.name}: straightness residuals in both planes",
                    f"{FIGURE_PREFIX}straightness-{_safe(t.name)}.png",
                    figure_straightness(r, rec),
                )
            )

    keep = {f.filename for f in figs}
    for old in run_dir.glob(f"{FIGURE_PREFIX}*.png"):
        if old.name not in keep:
            old.unlink()
    for f in figs:
        (run_dir / f.filename).write_bytes(f.png)

    title = f"orthod report — {campaign.get('name', run_dir.name)}"
    parts = [
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{e(title)}</title>'
        f"<style>{_CSS}</style></head><body><h1>{e(title)}</h1>",
    ]
    if notes:
        parts.append('<ul class="note">' + "".join(f"<li>{e(n)}</li>" for n in notes) + "</ul>")
    parts.append("<h2>Campaign and bench</h2>" + _identity_html(run_dir, campaign, results))
    parts.append("<h2>Run</h2>" + _status_html(st))
    if results is not None:
        parts.append(
            '<h2 id="angles">Included angles</h2>' + _angles_html(results, names, campaign)
        )
        parts.append("<h2>Lines</h2>" + _lines_html(results, residuals))
        parts.append("<h2>Scale calibration</h2>" + _calibration_html(results))
        parts.append("<h2>Compensation</h2>" + _compensation_html(results))
    else:
        per = {}
        for s in samples:
            per[s.trajectory] = per.get(s.trajectory, 0) + 1
        rows = [[e(k), e(v)] for k, v in per.items()]
        parts.append(
            "<h2>Points acquired</h2><p>No analysis: the run has no results. Completed points "
            "are kept in samples.csv; a run that stopped can be completed with "
            "<code>orthod run CAMPAIGN.yaml --resume RUN_DIR</code>.</p>"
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
        "full precision, rounded here for reading.</p></body></html>"
    )
    out = run_dir / REPORT_NAME
    atomic_write_text(out, "\n".join(parts) + "\n")
    return out


__all__ = [
    "FIGURE_KINDS",
    "REPORT_NAME",
    "FigureFile",
    "LineResiduals",
    "RunStatus",
    "build_report",
    "line_residuals",
    "run_status",
    "trajectory_groups",
]
