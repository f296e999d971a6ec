"""What a run directory holds, read once for the report: status, data, residuals.

:func:`load_run` reads campaign.yaml, events.jsonl, samples.csv and
results.json; anything missing or unreadable becomes a note, never an
exception, so that a failed, aborted or killed run still gets a report.

Residuals of each trajectory's points about its fitted line are taken from
results.json where it has them (``lines.*.residuals``); otherwise they are
computed by :func:`orthod.estimate.straightness.line_deviations` from
samples.csv and the fitted line, with the readings divided by
``calibration.scale_factors`` when the analysis applied them.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from orthod.documents.events import Event, Fault, OtherEvent, Start, Stop
from orthod.errors import OrthodError, UserInputError
from orthod.estimate.analysis import TrajectorySamples, analyze
from orthod.estimate.angles import included_angle_deg, pairs
from orthod.estimate.results import (
    LineRecord,
    Results,
    Straightness,
    StraightnessPlane,
    read_results,
)
from orthod.estimate.straightness import line_deviations, plane_straightness
from orthod.safe_read import UnreadableFile, read_text
from orthod.safe_read import exists as safe_exists
from orthod.store import Sample, read_run_events, read_samples, to_trajectories
from orthod.traceability import RunMeta, parse_meta, traceability

_GROUP_RE = re.compile(r"^(?P<prefix>.+?)[-_.]?(?P<axis>[xyzXYZ])$")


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
    #: the fault records (one this orthod cannot read as an OtherEvent, every key kept)
    faults: list[Fault | OtherEvent] = field(default_factory=list)


def line_residuals(
    traj: TrajectorySamples, line: LineRecord, scale_factors: np.ndarray | None = None
) -> LineResiduals:
    """Residuals of one trajectory's samples about its fitted line in results.json.

    KeyError (naming the field) when the line record has no centroid or direction.
    """
    pts = np.asarray(traj.s, dtype=float)
    if scale_factors is not None:
        pts = pts / scale_factors
    if line.point_mm is None:
        raise KeyError("point_mm")
    point = np.asarray(line.point_mm, dtype=float)
    planes = line.straightness_mm.planes if line.straightness_mm is not None else None
    axes: tuple[np.ndarray, np.ndarray] | None = None
    if planes is not None and "e1" in planes and "e2" in planes:
        axes = (
            np.asarray(planes["e1"].deviation_direction, dtype=float),
            np.asarray(planes["e2"].deviation_direction, dtype=float),
        )
    if line.direction is None:
        raise KeyError("direction")
    dev = line_deviations(pts, point, np.asarray(line.direction, dtype=float), axes)
    y1, y2 = dev.y1_mm, dev.y2_mm
    sigma, eta = dev.sigma_mm, dev.eta_deg
    res = line.residuals
    if res is not None:
        # the estimator's own σ, η win; matched by point index
        by_index = dict(
            zip(
                res.index,
                zip(res.sigma_mm, res.eta_deg, strict=True),
                strict=True,
            )
        )
        if all(int(i) in by_index for i in traj.index):
            sigma = np.array([by_index[int(i)][0] for i in traj.index], dtype=float)
            eta = np.array([by_index[int(i)][1] for i in traj.index], dtype=float)
            y1 = sigma * np.cos(np.radians(eta))
            y2 = sigma * np.sin(np.radians(eta))
    rejected = {int(i) for i in line.rejected}
    used = np.array([int(i) not in rejected for i in traj.index], dtype=bool)
    return LineResiduals(
        name=traj.name,
        index=np.asarray(traj.index),
        points_mm=pts,
        point_mm=point,
        direction=dev.direction,
        e1=dev.e1,
        e2=dev.e2,
        along_mm=dev.along_mm,
        y1_mm=y1,
        y2_mm=y2,
        sigma_mm=sigma,
        eta_deg=eta,
        used=used,
    )


def plane_axis(e_vec: Sequence[float] | np.ndarray) -> str:
    """The measurement axis (U, V or W) a deviation direction lies along."""
    v = np.abs(np.asarray(e_vec, dtype=float))
    return "UVW"[int(np.argmax(v))]


def straightness_record(line: LineRecord, r: LineResiduals | None) -> Straightness | None:
    """results.json's straightness_mm, or the same computed from the residuals
    (None without either)."""
    if line.straightness_mm is not None:
        return line.straightness_mm
    if r is None or not r.used.any():
        return None
    planes = {}
    for label, y, ev in (("e1", r.y1_mm, r.e1), ("e2", r.y2_mm, r.e2)):
        ps = plane_straightness(r.along_mm[r.used], y[r.used])
        planes[label] = StraightnessPlane(
            lsq=ps.lsq_mm, min_zone=ps.min_zone_mm, deviation_direction=ev.tolist()
        )
    return Straightness(
        lsq=max(p.lsq for p in planes.values()),
        min_zone=max(p.min_zone for p in planes.values()),
        planes=planes,
    )


def parse_time(t: object) -> datetime | None:
    try:
        return datetime.fromisoformat(str(t))
    except ValueError:
        return None


def _number(ev: Event, key: str) -> int | float | None:
    """A number among the keys of a record its model does not name (None: absent or not one)."""
    v = (ev.model_extra or {}).get(key)
    return v if isinstance(v, int | float) and not isinstance(v, bool) else None


def run_status(events: list[Event], samples_count: int, last_time_s: float | None) -> RunStatus:
    """Status, reason, timing and event counts of a run.

    A ``stop`` this orthod cannot read (an :class:`OtherEvent`) still ends the
    run, with the status "unknown" where it has none (as the daemon's
    :func:`orthod.daemon.runs.final_state`); a ``start`` or a ``fault`` it cannot
    read still counts, with what it says of itself.
    """
    st = RunStatus(acquired=samples_count, bench_clock_s=last_time_s)
    for ev in events:
        kind = ev.event or ""
        st.counts[kind] = st.counts.get(kind, 0) + 1
        if kind in ("start", "resume_run"):
            if st.started is None:
                st.started = ev.t
            total: int | float | None
            estimated: int | float | None
            if isinstance(ev, Start):
                total, estimated = ev.total_points, ev.estimated_duration_s
            else:  # one this orthod cannot read: what it says of itself
                total = _number(ev, "total_points")
                estimated = _number(ev, "estimated_duration_s")
            if total is not None:
                st.total_points = int(total)
            if estimated is not None and st.estimated_s is None:
                st.estimated_s = float(estimated)
            if kind == "resume_run":
                st.resumes += 1
        elif kind == "stop":
            if isinstance(ev, Stop):
                st.status, st.reason = ev.status, ev.reason
            else:  # one this orthod cannot read: whatever it says of itself
                extra = ev.model_extra or {}
                st.status = str(extra.get("status", "unknown"))
                st.reason = str(extra.get("reason", "") or "")
            st.ended = ev.t
        elif kind == "fault" and isinstance(ev, Fault | OtherEvent):
            st.faults.append(ev)
    if events and not any(ev.event == "stop" for ev in events):
        st.status = "incomplete"
        st.reason = "no stop event: the run was killed or is still running"
    if st.started and st.ended:
        t0, t1 = parse_time(st.started), parse_time(st.ended)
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


def stage_directions(results: Results | None, campaign: dict[str, Any]) -> dict[str, np.ndarray]:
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
    for name, line in (results.lines if results is not None else {}).items():
        if line.stage_direction is not None:
            out[name] = np.asarray(line.stage_direction, dtype=float)
    return out


def sim_axes(campaign: dict[str, Any]) -> np.ndarray | None:
    """True stage axes (columns) of a simulated bench, for the true angles of virtual lines."""
    sim = (campaign.get("bench") or {}).get("sim") if isinstance(campaign, dict) else None
    if not isinstance(sim, dict):
        return None
    try:
        # orthod's own geometry of three axis angles, not the simulator's (a backend)
        from orthod.machine.transform import axes_from_angles

        a = (sim.get("stage") or {}).get("angles_deg") or {}
        return axes_from_angles(np.radians([float(a.get(p, 90.0)) for p in ("xy", "xz", "yz")]))
    except Exception:
        return None


def reference_angles(
    results: Results, names: list[str], campaign: dict[str, Any]
) -> tuple[dict[str, float], dict[str, float]]:
    """(commanded, true) included angle of each pair, deg.

    Commanded: between the commanded stage directions (exact on an orthogonal
    stage); true: the same directions through a simulated bench's true axes
    (empty on hardware).
    """
    angles = results.angles
    dirs = stage_directions(results, campaign)
    axes = sim_axes(campaign)
    truth: dict[str, float] = {}
    commanded: dict[str, float] = {}
    for i, j, pair in pairs(names):
        a, b = names[i], names[j]
        if pair in angles and a in dirs and b in dirs:
            commanded[pair] = included_angle_deg(dirs[a], dirs[b])
            if axes is not None:
                truth[pair] = included_angle_deg(axes @ dirs[a], axes @ dirs[b])
    return commanded, truth


def load_results(path: Path) -> tuple[Results | None, str]:
    """The run's results.json as :class:`Results`, or (None, why) when the run wrote none.

    One that is there but cannot be read, is cut short or has fields of the
    wrong type is bad input (exit 2 naming the file and field): a report
    built over it would show a run that did not happen. Read by the model's
    own loader (:func:`orthod.estimate.results.read_results`: bounded, every
    field checked), which takes older files (fields added since are optional).
    """
    if not safe_exists(path):
        return None, "no results.json: the run did not complete an analysis"
    return read_results(path), ""


def load_campaign(path: Path) -> tuple[dict[str, Any], str]:
    if not safe_exists(path):
        return {}, "no campaign.yaml in the run directory"
    try:
        data = yaml.safe_load(read_text(path, "settings")) or {}
    except (UnreadableFile, yaml.YAMLError) as exc:
        return {}, f"campaign.yaml cannot be read: {exc}"
    return (data if isinstance(data, dict) else {}), ""


@dataclass
class RunData:
    """Everything the report shows, read from one run directory."""

    run_dir: Path
    campaign: dict[str, Any]
    results: Results | None  # None: no usable results.json
    samples: list[Sample]
    events: list[Event]
    trajectories: list[TrajectorySamples]
    status: RunStatus
    residuals: dict[str, LineResiduals]
    notes: list[str]
    meta: RunMeta  # results.json's meta, or the same rebuilt (:func:`run_meta`)
    partial: list[str] | None = None  # results computed by the report from these complete lines

    @property
    def names(self) -> list[str]:
        """Trajectory names in campaign order (those with samples, else results' lines)."""
        return [t.name for t in self.trajectories] or list(self.lines)

    @property
    def lines(self) -> dict[str, LineRecord]:
        return self.results.lines if self.results is not None else {}


def _start_field(start: Event | None, key: str) -> dict[str, Any] | None:
    """The run's start's ``campaign_file`` or ``bench_file`` (None: no start, or none)."""
    if isinstance(start, Start):
        return start.campaign_file if key == "campaign_file" else start.bench_file
    v = (start.model_extra or {}).get(key) if start is not None else None
    return v if isinstance(v, dict) else None


def run_meta(
    run_dir: Path,
    results: Results | None,
    campaign: dict[str, Any],
    events: list[Event],
    st: RunStatus,
) -> RunMeta:
    """results.json's ``meta``, or the same rebuilt from campaign.yaml and events.jsonl
    (a run analysed before it was recorded, or without results).

    A results.json whose meta has a field of the wrong type is bad input, as any
    other of its fields (:func:`load_results`).
    """
    if results is not None and results.meta is not None:
        try:
            return parse_meta(results.meta, f"{run_dir / 'results.json'}: meta")
        except ValueError as exc:
            raise UserInputError(str(exc)) from None
    start = next((ev for ev in events if ev.event == "start"), None)
    rebuilt = traceability(
        campaign,
        campaign_file=_start_field(start, "campaign_file"),
        bench_file=_start_field(start, "bench_file"),
        started_utc=st.started,
        ended_utc=st.ended,
    )
    try:
        return parse_meta(rebuilt)
    except ValueError:  # campaign.yaml's meta not as orthod writes it: shown without
        return parse_meta({**rebuilt, "conditions": {}})


def load_run(run_dir: Path) -> RunData:
    """Read a run directory, complete or not (see module)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UserInputError(f"{run_dir}: no such run directory")
    notes: list[str] = []
    campaign, note = load_campaign(run_dir / "campaign.yaml")
    if note:
        notes.append(note)
    results, note = load_results(run_dir / "results.json")
    if note:
        notes.append(note)
    if results is not None and "angles" not in results.model_fields_set:
        notes.append("results.json has no angles table")
        results = None
    try:
        samples = read_samples(run_dir / "samples.csv")
    except OrthodError as exc:
        samples = []
        notes.append(str(exc))
    skipped: list[int] = []
    events = read_run_events(run_dir / "events.jsonl", skipped)
    if skipped:
        notes.append(
            f"events.jsonl: {len(skipped)} line(s) that are not events ignored (line "
            + ", ".join(str(n) for n in skipped[:5])
            + (" …" if len(skipped) > 5 else "")
            + ")"
        )
    trajs = to_trajectories(samples, _campaign_order(campaign))
    st = run_status(events, len(samples), max((s.time_s for s in samples), default=None))

    partial = None
    if results is None and trajs:
        results, partial, note = partial_results(campaign, samples, trajs)
        if note:
            notes.append(note)
    lines = results.lines if results is not None else {}
    factors = None
    cal = results.calibration if results is not None else None
    if cal is not None:
        k = cal.scale_factors
        factors = np.array([k["u"], k["v"], k["w"]], dtype=float)
    residuals: dict[str, LineResiduals] = {}
    for t in trajs:
        if t.name in lines:
            try:
                residuals[t.name] = line_residuals(t, lines[t.name], factors)
            except (KeyError, TypeError, ValueError) as exc:
                notes.append(f"line {t.name}: residuals not computed ({exc})")
    return RunData(
        run_dir=run_dir,
        campaign=campaign,
        results=results,
        samples=samples,
        events=events,
        trajectories=trajs,
        status=st,
        residuals=residuals,
        notes=notes,
        meta=run_meta(run_dir, results, campaign, events, st),
        partial=partial,
    )


def _campaign_order(campaign: dict[str, Any]) -> list[str] | None:
    """The campaign's trajectory names in its order, when it lists every row's."""
    names = [t.get("name") for t in campaign.get("trajectories") or [] if isinstance(t, dict)]
    return [str(n) for n in names] or None


def complete_trajectories(campaign: dict[str, Any], samples: list[Sample]) -> list[str]:
    """Names of the trajectories that have every planned point (all passes)."""
    from orthod.config import trajectory_point_count

    passes = int((campaign.get("acquisition") or {}).get("passes", 1) or 1)
    count: dict[str, int] = {}
    for s in samples:
        count[s.trajectory] = count.get(s.trajectory, 0) + 1
    out = []
    for t in campaign.get("trajectories") or []:
        try:
            name, planned = str(t["name"]), trajectory_point_count(t) * passes
        except (KeyError, TypeError, ValueError):
            continue
        if count.get(name, 0) >= planned:
            out.append(name)
    return out


def partial_results(
    campaign: dict[str, Any], samples: list[Sample], trajs: list[TrajectorySamples]
) -> tuple[Results | None, list[str] | None, str]:
    """A run without results.json: the analysis of its complete lines, when there are two.

    Returns (results, the lines used, a note); (None, None, note) when fewer
    than two lines are complete or the analysis fails. Not written to the
    run directory: results.json stays the record of a completed run.
    """
    done = set(complete_trajectories(campaign, samples))
    use = [t for t in trajs if t.name in done]
    if len(use) < 2:
        return None, None, ""
    from orthod.config import BenchConfig
    from orthod.estimate.settings import AnalysisConfig

    try:
        cfg = AnalysisConfig.model_validate(campaign.get("analysis") or {})
        bench = campaign.get("bench")
        resolution = (
            BenchConfig.model_validate(bench).sensor_resolution_mm()
            if isinstance(bench, dict)
            else 0.0
        )
        results = analyze(use, cfg, resolution_mm=resolution)
    except (OrthodError, ValueError) as exc:
        return None, None, f"the complete lines could not be analysed: {exc}"
    names = [t.name for t in use]
    return results, names, ""
