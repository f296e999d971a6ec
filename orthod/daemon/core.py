"""The daemon's state machine: one bench, one active run at a time.

States (docs/reference.md §8). The daemon is ``idle``, ``running`` or ``paused`` (a run is
active from its 202 until its worker job returns — queued and paused
included), or ``error`` (idle, but the last hardware operation failed; the
next one that succeeds clears it). A run is ``queued`` until the worker
starts it, then ``running`` / ``paused``, and ends ``completed`` (only once
its results.json is written and the daemon is idle again — both change under
one lock), ``failed`` or ``aborted``.

Everything here is called from HTTP handlers and returns at once; device
access is queued to the :class:`~orthod.daemon.worker.BenchWorker`. The one
exception is an abort, which must not wait behind the run it stops: it calls
``RunControl.abort``, whose stage stop (feed hold + reset) the device
interface makes safe from any thread.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import Future
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

from drivers.base import Bench, FirmwareCompensation
from drivers.errors import DeviceError
from orthod.campaign import bench_access
from orthod.campaign.reanalysis import same_campaign
from orthod.campaign.runner import Compensation, build_report_safely, execute, plan_or_raise
from orthod.campaign.sequencer import Progress, RunControl
from orthod.config import (
    BenchConfig,
    LoadedCampaign,
    campaign_from_data,
    resolved_campaign_dict,
)
from orthod.daemon.errors import (
    Conflict,
    DaemonError,
    HardwareFailed,
    InsufficientStorage,
    Invalid,
    NotFound,
    Unavailable,
)
from orthod.daemon.feed import EventFeed
from orthod.daemon.intake import validate_submission
from orthod.daemon.moves import MovePlan, move_closed_loop, plan_move
from orthod.daemon.runs import RunRecord, count_sample_rows, created_from_dir_name, scan_runs
from orthod.daemon.worker import BenchWorker
from orthod.documents.events import Event, SampleNotice, WarningEvent
from orthod.errors import ConfigError, RunFailed, StorageError, UserInputError
from orthod.locks import BenchLock
from orthod.machine.firmware import FirmwareSkew, apply_to_controller, verification_skew
from orthod.machine.transform import RunCompensation, load_compensation
from orthod.store import atomic_write_text, campaign_text, new_run_dir, storage_error
from orthod.yamlio import load_yaml

log = logging.getLogger("orthod.daemon")

#: bound on reading the controller's skew correction for a submission, s (the
#: worker is idle then: a submission during a run is refused before it)
FIRMWARE_READ_TIMEOUT_S = 60.0


@dataclass
class ActiveRun:
    """The one run the daemon is executing (or about to)."""

    record: RunRecord
    loaded: LoadedCampaign
    control: RunControl
    feed: EventFeed
    resume: bool
    ignored_bench: bool
    started: bool = False
    finished: threading.Event = field(default_factory=threading.Event)
    compensation: Compensation | None = None  # a verification run's (docs/reference.md §4, §12)


def _utc_now() -> str:
    """Wall time stamp of a live sample event (µs: per-point timing under load)."""
    return datetime.now(UTC).isoformat(timespec="microseconds")


class Daemon:
    """One bench, its runs directory, and the one worker that touches the bench."""

    def __init__(self, bench_cfg: BenchConfig, bench: Bench, runs_dir: Path) -> None:
        self.bench_cfg = bench_cfg
        self.runs_dir = Path(runs_dir)
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self.worker = BenchWorker(bench)
        self._lock = threading.Lock()
        self._runs: dict[str, RunRecord] = scan_runs(self.runs_dir)
        self._active: ActiveRun | None = None
        self._error = ""
        self._shutting_down = False
        self._moving = False
        #: the bench's ownership lock (orthod.locks), released once the bench is closed
        self.bench_lock: BenchLock | None = None

    @property
    def bench(self) -> Bench:
        return self.worker.bench

    def start(self) -> None:
        self.worker.start()

    # -- reading state -------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """``GET /v1/status``."""
        with self._lock:
            active = self._active
            if active is not None:
                rec = active.record
                paused = active.control.paused and not active.control.aborted
                return {
                    "state": "paused" if paused else "running",
                    "run": rec.id,
                    "progress": rec.progress(),
                }
            doc: dict[str, Any] = {
                "state": "error" if self._error else "idle",
                "run": None,
                "progress": {"done": 0, "total": 0},
            }
            if self._error:
                doc["error"] = self._error
            return doc

    def list_runs(self) -> list[dict[str, Any]]:
        """``GET /v1/runs``: every run, oldest first."""
        with self._lock:
            return [r.to_json() for r in sorted(self._runs.values(), key=lambda r: r.id)]

    def get_run(self, run_id: str) -> dict[str, Any]:
        with self._lock:
            return self._record(run_id).to_json()

    def _record(self, run_id: str) -> RunRecord:
        rec = self._runs.get(run_id)
        if rec is None:
            # never the absolute runs directory: a client has no business knowing it
            raise NotFound(f"no run {run_id!r}")
        return rec

    def run_dir(self, run_id: str) -> Path:
        with self._lock:
            return self._record(run_id).path

    def results_path(self, run_id: str) -> Path:
        """results.json of a run; 404 until it exists."""
        path = self.run_dir(run_id) / "results.json"
        if not path.is_file():
            raise NotFound(f"run {run_id!r} has no results.json (yet)")
        return path

    def feed_for(self, run_id: str) -> tuple[EventFeed | None, dict[str, Any]]:
        """The live feed of a run if it is active (else None), and its record."""
        with self._lock:
            rec = self._record(run_id)
            active = self._active
            feed = active.feed if active is not None and active.record is rec else None
            return feed, rec.to_json()

    # -- runs ----------------------------------------------------------------
    def submit(self, data: Any) -> RunRecord:
        """``POST /v1/runs``: refuse if busy, validate and plan, reserve the run directory, queue.

        Called in a worker thread (validation and planning are CPU work on
        untrusted input). Busy is checked before any of it, so a flood of
        submissions during a run costs nothing but the 409s.
        """
        self.refuse_if_busy()
        data, comp = self.split_compensation(data)
        sub = validate_submission(
            data, self.bench_cfg, comp.command_for if comp is not None else None
        )
        campaign, loaded = sub.loaded.campaign, sub.loaded
        resolved = resolved_campaign_dict(loaded)
        with self._lock:
            self._refuse_if_busy()
            try:
                path = new_run_dir(self.runs_dir, campaign.name)
                # campaign.yaml first: a daemon that dies before the run starts leaves it resumable
                atomic_write_text(path / "campaign.yaml", campaign_text(resolved))
            except OSError as exc:
                why = str(storage_error(exc, self.runs_dir)).replace(
                    str(self.runs_dir), "--runs-dir"
                )
                raise InsufficientStorage(why) from None
            rec = RunRecord(
                id=path.name,
                name=campaign.name,
                created=created_from_dir_name(path),
                path=path,
                state="queued",
                done=0,
                total=sub.plan.total_points,
                may_end_early=campaign.acquisition.decided,
            )
            self._runs[rec.id] = rec
            active = self._activate(rec, loaded, resume=False, ignored_bench=sub.ignored_bench)
            active.compensation = comp
        self.worker.submit(lambda bench: self._execute(bench, active))
        return rec

    def refuse_if_busy(self) -> None:
        """409 while a run is active (503 when shutting down); cheap, any thread."""
        with self._lock:
            self._refuse_if_busy()

    def _refuse_if_busy(self) -> None:
        if self._shutting_down:
            raise Unavailable("the daemon is shutting down")
        if self._active is not None:
            raise Conflict(
                f"run {self._active.record.id!r} is active ({self._active.record.state}); "
                "one campaign at a time",
                run=self._active.record.id,
            )

    def _activate(
        self, rec: RunRecord, loaded: LoadedCampaign, *, resume: bool, ignored_bench: bool
    ) -> ActiveRun:
        active = ActiveRun(rec, loaded, RunControl(), EventFeed(), resume, ignored_bench)
        self._active = active
        active.feed.publish("state", rec.to_json())
        return active

    def resume_failed(self, run_id: str) -> RunRecord:
        """Continue a failed or aborted run in its own directory (execute(resume_dir=))."""
        with self._lock:
            rec = self._record(run_id)
            if rec.state not in ("failed", "aborted"):
                raise Conflict(
                    f"run {run_id!r} is {rec.state}; only a paused, failed or aborted run resumes"
                )
            path = rec.path
        stored_file = path / "campaign.yaml"
        try:
            stored = load_yaml(stored_file.read_text(encoding="utf-8"))[0]
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise Conflict(f"run {run_id!r}: cannot read its campaign.yaml: {exc}") from None
        if not isinstance(stored, dict):
            raise Conflict(f"run {run_id!r}: its campaign.yaml is not a campaign")
        try:
            campaign = campaign_from_data(
                {k: v for k, v in stored.items() if k != "bench"}, source=str(stored_file)
            )
        except ConfigError as exc:
            raise Conflict(f"run {run_id!r}: {exc}") from None
        loaded = LoadedCampaign(campaign=campaign, bench=self.bench_cfg, path=stored_file)
        if not same_campaign(resolved_campaign_dict(loaded), stored):
            raise Conflict(
                f"run {run_id!r} was made on a different bench than this daemon's "
                f"{self.bench_cfg.name!r}: it resumes only on its own bench"
            )
        try:
            plan_or_raise(loaded)
        except UserInputError as exc:
            raise Conflict(f"run {run_id!r}: {exc}") from None
        with self._lock:
            self._refuse_if_busy()
            if rec.state not in ("failed", "aborted"):
                raise Conflict(f"run {run_id!r} is {rec.state}")
            rec.state, rec.reason = "queued", ""
            active = self._activate(rec, loaded, resume=True, ignored_bench=False)
        self.worker.submit(lambda bench: self._execute(bench, active))
        return rec

    def _require_active(self, run_id: str) -> ActiveRun:
        rec = self._record(run_id)
        active = self._active
        if active is None or active.record is not rec:
            raise Conflict(f"run {run_id!r} is not active (it is {rec.state})")
        return active

    def pause(self, run_id: str) -> dict[str, Any]:
        """Pause at the next checkpoint (between points)."""
        with self._lock:
            active = self._require_active(run_id)
            if active.control.aborted:
                raise Conflict(f"run {run_id!r} is being aborted")
            active.control.pause()
            active.record.state = "paused"
            active.feed.publish("state", active.record.to_json())
            return active.record.to_json()

    def resume(self, run_id: str) -> dict[str, Any]:
        """Resume a paused run, or continue a failed / aborted one in its directory."""
        with self._lock:
            rec = self._record(run_id)
            active = self._active
            if active is not None and active.record is rec:
                if active.control.aborted:
                    raise Conflict(f"run {run_id!r} is being aborted")
                active.control.resume()
                rec.state = "running" if active.started else "queued"
                active.feed.publish("state", rec.to_json())
                return rec.to_json()
        return self.resume_failed(run_id).to_json()

    def abort(self, run_id: str, reason: str = "aborted by API") -> ActiveRun:
        """Abort the active run and stop the stage at once; the run ends ``aborted``."""
        with self._lock:
            active = self._require_active(run_id)
            active.record.state = "aborted"
            active.feed.publish("state", active.record.to_json())
        active.control.abort(reason)
        return active

    # -- the worker's run job -----------------------------------------------
    def _execute(self, bench: Bench, active: ActiveRun) -> None:
        rec = active.record
        feed = active.feed

        def listener(event: Event) -> None:
            if isinstance(event, SampleNotice):
                with self._lock:
                    rec.done = event.done
                feed.publish("sample", {"t": _utc_now(), **event.to_json()})
            else:
                feed.publish(event.event or "event", event.to_json())

        def on_store(store: Any) -> None:
            store.listeners.append(listener)
            if active.ignored_bench:
                store.event(
                    WarningEvent(
                        message="the campaign's bench key was ignored: the run uses the "
                        f"daemon's bench {self.bench_cfg.name!r}"
                    )
                )

        def progress(p: Progress) -> None:
            with self._lock:
                rec.done, rec.total = p.done, p.total
            feed.publish(
                "progress",
                {
                    "done": p.done,
                    "total": p.total,
                    "trajectory": p.trajectory,
                    "eta_s": p.eta_s,
                    "may_end_early": rec.may_end_early,
                },
            )

        with self._lock:
            active.started = True
            if rec.state == "queued":
                rec.state = "paused" if active.control.paused else "running"
                feed.publish("state", rec.to_json())
        error = ""
        try:
            outcome = execute(
                active.loaded,
                resume_dir=rec.path if active.resume else None,
                run_dir=None if active.resume else rec.path,
                control=active.control,
                progress=progress,
                on_store=on_store,
                bench=bench,
                interrupted_status="aborted",
                compensation=active.compensation,
            )
            state = outcome.status if outcome.status in ("completed", "aborted") else "failed"
            reason = outcome.reason
            if state == "failed":
                error = reason or "the run failed on hardware"
            if state == "completed":
                reason = _build_report(rec.path)
        except UserInputError as exc:
            state, reason = "failed", str(exc)
        except (RunFailed, DeviceError, StorageError) as exc:
            state, reason = "failed", str(exc)
            error = reason
        except Exception as exc:
            log.exception("run %s failed", rec.id)
            state, reason = "failed", f"internal error: {exc!r}"
            error = reason
        with self._lock:
            rec.state = state
            rec.reason = reason
            rec.done = count_sample_rows(rec.path / "samples.csv")
            self._error = error
            self._active = None
            feed.publish("state", rec.to_json())
        feed.close()
        active.finished.set()

    # -- hardware requests (queued to the worker) ----------------------------
    def _hardware_request(self, what: str) -> None:
        with self._lock:
            if self._shutting_down:
                raise Unavailable("the daemon is shutting down")
            if self._active is not None:
                raise Conflict(
                    f"{what} refused: run {self._active.record.id!r} is active",
                    run=self._active.record.id,
                )

    def _track(self, fut: Future[Any]) -> Future[Any]:
        """Record the hardware outcome of a request for ``status`` (``error``)."""

        def done(f: Future[Any]) -> None:
            exc = f.exception()
            with self._lock:
                if exc is None:
                    self._error = ""
                elif isinstance(exc, DeviceError):
                    self._error = str(exc)

        fut.add_done_callback(done)
        return fut

    def read(self) -> Future[dict[str, Any]]:
        """``GET /v1/readings``: one reading of everything (queued to the worker)."""
        self._hardware_request("a reading")
        return self._track(self.worker.submit(read_bench))

    def plan_move(
        self, to_mm: tuple[float, float, float], frame: str, compensation: str | None
    ) -> MovePlan:
        """The stage command for a target (:func:`orthod.daemon.moves.plan_move`)."""
        command_for = None
        if frame == "orthogonal" and compensation:
            command_for = self.compensation(compensation).command_for
        return plan_move(to_mm, frame, command_for, compensation, self.travel_mm())

    def travel_mm(self) -> dict[str, tuple[float, float]]:
        """The stage's travel, mm per axis: the bench file's, or (left to the
        controller) the stage's own box (``Stage.travel_mm``, read from it)."""
        travel = self.bench_cfg.travel_mm
        if travel is None and self.bench.stage is not None:
            travel = {
                a: (float(lo), float(hi)) for a, (lo, hi) in self.bench.stage.travel_mm.items()
            }
        if travel is None:
            raise ValueError(f"bench {self.bench_cfg.name!r} has no stage")
        return travel

    def split_compensation(self, data: Any) -> tuple[Any, Compensation | None]:
        """A submission's campaign, and the run compensation its ``compensation`` key
        names (``POST /v1/runs`` and ``/v1/check``). The key stands beside the
        campaign's (not a campaign key): a verification run through that run's C,
        as ``orthod run --compensation``."""
        if not (isinstance(data, dict) and "compensation" in data):
            return data, None
        run_id = data["compensation"]
        data = {k: v for k, v in data.items() if k != "compensation"}
        if not isinstance(run_id, str) or not run_id:
            raise Invalid(
                "compensation: expected the id of a run, or firmware", field="compensation"
            )
        if run_id == "firmware":
            return data, self.firmware_skew()
        return data, self.compensation(run_id)

    def firmware_skew(self) -> FirmwareSkew:
        """The skew correction the daemon's controller holds, for a verification run
        through it (a submission's ``compensation: firmware``, as ``orthod run
        --compensation firmware``); 422 when it holds none.

        Read on the bench worker, the hardware's one owner; nothing moves. The
        runner reads it again at the run's start and refuses the run if it changed.
        """
        what = "reading the controller's skew correction"
        self._hardware_request(what)

        def job(bench: Bench) -> tuple[FirmwareCompensation | None, str]:
            if bench.stage is None:
                raise Invalid(
                    "compensation: firmware: the daemon's bench has no stage", field="compensation"
                )
            return bench.stage.firmware_compensation(), bench.stage.controller_name

        try:
            held, controller = self._track(self.worker.submit(job)).result(FIRMWARE_READ_TIMEOUT_S)
        except DaemonError:
            raise
        except TimeoutError:
            raise HardwareFailed(f"{what}: no answer from the bench worker") from None
        except Exception as exc:
            raise HardwareFailed(f"{what} failed: {exc}") from None
        if held is None:
            raise Invalid(
                f"compensation: firmware: the {controller} of bench {self.bench_cfg.name!r} "
                "has no skew correction in force; put a run's there first "
                "(POST /v1/stage/compensation, or orthod apply)",
                field="compensation",
            )
        return verification_skew(held, self.runs_dir)

    def compensation(self, run_id: str) -> RunCompensation:
        """The compensation of a run under --runs-dir (its results.json), or 422."""
        try:
            return load_compensation(self.results_path(run_id).parent)
        except NotFound as exc:
            raise Invalid(f"compensation: {exc.detail}", field="compensation") from None
        except UserInputError as exc:
            # name the run, never where the runs directory is
            why = str(exc).replace(str(self.runs_dir.resolve()), "").replace(str(self.runs_dir), "")
            raise Invalid(f"compensation: run {run_id!r}: {why}", field="compensation") from None

    def apply_compensation(
        self, run_id: str, profile: str | None, save: bool
    ) -> Future[dict[str, Any]]:
        """``POST /v1/stage/compensation``: the run's skew factors into the bench's controller
        (``orthod apply``), read back; 422 for a controller that cannot hold them."""
        comp = self.compensation(run_id)
        stage_cfg = self.bench_cfg.stage
        controller = stage_cfg.driver if stage_cfg is not None else "simulated"
        self._hardware_request("applying a compensation")

        def job(bench: Bench) -> dict[str, Any]:
            if bench.stage is None:
                raise Invalid("the daemon's bench has no stage", field="run")
            try:
                done = apply_to_controller(
                    bench.stage, comp, controller=controller, profile=profile, save=save
                )
            except UserInputError as exc:
                field = "profile" if "--profile" in str(exc) else "run"
                raise Invalid(str(exc), field=field) from None
            return done.as_json()

        return self._track(self.worker.submit(job))

    def move(self, plan: MovePlan) -> Future[dict[str, Any]]:
        """``POST /v1/stage/move``: queue the checked move to the worker."""
        self._hardware_request("a move")

        def job(bench: Bench) -> dict[str, Any]:
            with self._lock:
                if self._shutting_down:
                    raise Unavailable("the daemon is shutting down")
                self._moving = True
            try:
                return move_closed_loop(bench, plan)
            finally:
                with self._lock:
                    self._moving = False

        return self._track(self.worker.submit(job))

    # -- shutdown ------------------------------------------------------------
    def begin_shutdown(self, reason: str) -> None:
        """Refuse new work, abort the active run (stage stopped), stop a move in progress.

        Safe from a signal handler: sets flags and events, and stops the stage.
        """
        with self._lock:
            self._shutting_down = True
            active = self._active
            moving = self._moving
        if active is not None:
            active.control.abort(reason)
        elif moving and self.bench.stage is not None:
            try:
                self.bench.stage.stop()
            except Exception:  # the move's own error reports it
                log.exception("stopping the stage at shutdown failed")

    def close(self, timeout: float = 60.0) -> None:
        """Let the worker end its job (the run's data and stop event are kept), close the bench."""
        self.begin_shutdown("daemon shutdown")
        ended = self.worker.stop(timeout)
        if not ended:
            log.error("the bench worker did not stop within %.0f s", timeout)
        self.bench.close()
        if self.bench_lock is not None:
            self.bench_lock.release()
            self.bench_lock = None


def _build_report(run_dir: Path) -> str:
    """report.html and figures, as ``orthod run`` writes them; "" or why not."""
    problem = build_report_safely(run_dir)
    if problem:  # data and results are safe; say so on the run
        log.warning("run %s: %s", run_dir.name, problem)
        return f"completed; {problem}"
    return ""


def read_bench(bench: Bench) -> dict[str, Any]:
    """``orthod devices read --json``'s document, with ``errors`` when a sensor is
    out of range."""
    doc, problems = bench_access.read_bench(bench)
    if problems:
        doc["errors"] = problems
    return doc
