"""The daemon's view of run directories: one record per run, rebuilt from disk.

A run's id is its directory name under ``--runs-dir``. Its state after a
restart follows from its files alone: the last ``stop`` event of its last
attempt (``start`` or ``resume_run``) and whether results.json exists. A run
with no ``stop`` after its last start was active when the daemon died: it is
``failed`` (interrupted) and can be resumed.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import yaml

from orthod.config import trajectory_point_count
from orthod.documents.events import Stop
from orthod.store import read_run_events

INTERRUPTED_REASON = "interrupted: the daemon stopped during the run; resume it"


#: a run's state in the API: queued → running ⇄ paused → completed | failed | aborted
RunState = Literal["queued", "running", "paused", "completed", "failed", "aborted"]


@dataclass
class RunRecord:
    """One run as the API shows it. Mutated only under the daemon's lock."""

    id: str
    name: str
    created: str  # ISO 8601, UTC
    path: Path
    state: RunState
    done: int
    total: int
    reason: str = ""
    #: until: decided — ``total`` is the planned maximum; the run may end before it
    may_end_early: bool = False

    def progress(self) -> dict[str, Any]:
        """``{"done", "total"}``, and ``may_end_early: true`` for an until: decided run."""
        out: dict[str, Any] = {"done": self.done, "total": self.total}
        if self.may_end_early:
            out["may_end_early"] = True
        return out

    def to_json(self) -> dict[str, Any]:
        """The docs/reference.md §8 run object (plus ``reason`` for failed and aborted runs)."""
        return {
            "id": self.id,
            "state": self.state,
            "progress": self.progress(),
            "created": self.created,
            "name": self.name,
            "reason": self.reason,
        }


def created_from_dir_name(path: Path) -> str:
    """The run directory's UTC timestamp prefix as ISO 8601 (mtime if it has none)."""
    stamp = path.name[:20]  # 20261212T060102.123Z
    try:
        dt = datetime.strptime(stamp, "%Y%m%dT%H%M%S.%fZ").replace(tzinfo=UTC)
    except ValueError:
        dt = datetime.fromtimestamp(path.stat().st_mtime, UTC)
    return dt.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def count_sample_rows(samples_csv: Path) -> int:
    """Complete data rows of a samples.csv (a torn last line does not count)."""
    try:
        data = samples_csv.read_bytes()
    except FileNotFoundError:
        return 0
    return max(data.count(b"\n") - 1, 0)


def planned_points(campaign: dict[str, Any]) -> int:
    """Total points of a campaign mapping (its trajectories' ``points`` or ``positions_mm``)."""
    try:
        return sum(trajectory_point_count(t) for t in campaign["trajectories"])
    except (KeyError, TypeError, ValueError):
        return 0


def final_state(run_dir: Path) -> tuple[RunState, str]:
    """(state, reason) of a run that is not active in this daemon, from its files."""
    stop: Stop | None = None
    for ev in read_run_events(run_dir / "events.jsonl"):
        if ev.event in ("start", "resume_run"):
            stop = None
        elif isinstance(ev, Stop):
            stop = ev
        elif ev.event == "stop":  # one this orthod cannot read: no status
            stop = Stop(status="")
    if stop is None:
        return "failed", INTERRUPTED_REASON
    status, reason = stop.status, stop.reason
    if status == "completed":
        if (run_dir / "results.json").exists():
            return "completed", ""
        return "failed", "completed without results.json"
    if status == "aborted":
        return "aborted", reason
    if status == "failed":
        return "failed", reason
    if status == "interrupted":
        return "failed", f"interrupted: {reason}" if reason else "interrupted"
    return "failed", f"unknown stop status {status!r}"


def record_from_dir(run_dir: Path) -> RunRecord | None:
    """The record of one run directory; None if it is not one (no campaign.yaml)."""
    campaign_file = run_dir / "campaign.yaml"
    if not campaign_file.is_file():
        return None
    try:
        data = yaml.safe_load(campaign_file.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError):
        data = {}
    if not isinstance(data, dict):
        data = {}
    state, reason = final_state(run_dir)
    return RunRecord(
        id=run_dir.name,
        name=str(data.get("name", run_dir.name)),
        created=created_from_dir_name(run_dir),
        path=run_dir,
        state=state,
        done=count_sample_rows(run_dir / "samples.csv"),
        total=planned_points(data),
        reason=reason,
        may_end_early=ends_when_decided(data),
    )


def ends_when_decided(campaign: dict[str, Any]) -> bool:
    """Whether a run's campaign.yaml says ``acquisition.until: decided``."""
    acq = campaign.get("acquisition")
    return isinstance(acq, dict) and acq.get("until") == "decided"


def scan_runs(runs_dir: Path) -> dict[str, RunRecord]:
    """Every run directory under ``runs_dir``, oldest first."""
    out: dict[str, RunRecord] = {}
    if not runs_dir.is_dir():
        return out
    for child in sorted(runs_dir.iterdir()):
        if child.is_dir():
            rec = record_from_dir(child)
            if rec is not None:
                out[rec.id] = rec
    return out
