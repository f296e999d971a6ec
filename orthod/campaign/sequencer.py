"""Acquisition: drive the planned points, read the devices, hand samples on.

One point is: (approach on a pass's first point) → move → closed-loop
correction on the encoders → settle → read the encoders and
``samples_per_point`` reads of the three sensors, each read starting at
least one conversion period of the sensors' module after the previous one
(else it would return the same conversion) → one samples.csv row, fsync'd.
With ``passes: 2`` each trajectory is then run back over its points in
reverse order (pass 1), from ``approach_mm`` beyond its last point so that
the return takes up backlash the other way, as the way out did. Between
points is the only place a run pauses or aborts (a checkpoint), except that
an abort or Ctrl-C stops a move at once.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from drivers.base import Bench, DisplacementSensors, Stage, vec3
from drivers.errors import DeviceError, StageAlarm
from orthod.campaign.plan import (
    Plan,
    PlannedPoint,
    PlannedTrajectory,
    approach_point,
    read_spacing_s,
)
from orthod.campaign.positioning import Positioner
from orthod.config import CampaignConfig
from orthod.documents.events import (
    Correction,
    Fault,
    Pause,
    Resume,
    SampleNotice,
    StageStopped,
    ToleranceNotMet,
    TrajectoryEnd,
    TrajectoryStart,
)
from orthod.errors import RunAborted
from orthod.store import RunStore, Sample


class RunControl:
    """Pause / resume / abort of a running campaign, from any thread.

    The CLI's signal handlers and the daemon's API use the same object.
    """

    def __init__(self) -> None:
        self._running = threading.Event()
        self._running.set()
        self._abort = threading.Event()
        self.abort_reason = ""
        self.stage_stop: Callable[[], None] | None = None

    @property
    def paused(self) -> bool:
        return not self._running.is_set()

    @property
    def aborted(self) -> bool:
        return self._abort.is_set()

    def pause(self) -> None:
        self._running.clear()

    def resume(self) -> None:
        self._running.set()

    def abort(self, reason: str = "aborted", *, stop_stage: bool = True) -> None:
        """Abort the run; stops the stage at once (feed hold + reset)."""
        self.abort_reason = self.abort_reason or reason
        self._abort.set()
        self._running.set()
        if stop_stage and self.stage_stop is not None:
            try:
                self.stage_stop()
            except Exception:  # stopping is best effort here; the sequencer stops again
                pass

    def wait_while_paused(
        self, on_pause: Callable[[], object], on_resume: Callable[[], object]
    ) -> None:
        if self._running.is_set():
            return
        on_pause()
        while not self._running.wait(0.05):
            pass
        if not self.aborted:
            on_resume()


#: how a sequence of points ended (a run adds "interrupted": an abort by signal)
SequenceStatus = Literal["completed", "aborted", "failed"]


@dataclass(frozen=True)
class Progress:
    done: int
    total: int
    trajectory: str
    eta_s: float


class Sequencer:
    """Runs one campaign's plan on one bench into one run store."""

    def __init__(
        self,
        bench: Bench,
        campaign: CampaignConfig,
        plan: Plan,
        store: RunStore,
        control: RunControl | None = None,
        *,
        done: set[tuple[str, int, int]] | None = None,
        progress: Callable[[Progress], None] | None = None,
        device_retries: int = 2,
        read_period_s: float = 0.0,
        time_offset_s: float = 0.0,
        rounds: list[list[PlannedTrajectory]] | None = None,
        on_round: Callable[[int], bool] | None = None,
    ) -> None:
        """``done``: the (trajectory, index, pass) already in samples.csv (a resume).
        ``read_period_s``: the sensors' conversion period, which spaces the reads
        of a point. ``time_offset_s``: ``time_s`` of the run's first point taken
        now (a resume goes on from the run's time, so that time_s stays monotonic).
        ``rounds`` (``until: decided``): the plan as rounds of partial trajectories
        (:mod:`orthod.campaign.rounds`), acquired in turn; after each,
        ``on_round(j)`` (0-based) is called, and the run ends when it returns True
        (every pair decided). Progress counts against the whole plan's points."""
        if bench.stage is None or bench.sensors is None:
            raise ValueError(f"bench {bench.name!r}: a campaign needs a stage and sensors")
        self.bench = bench
        self.stage: Stage = bench.stage
        self.sensors: DisplacementSensors = bench.sensors
        self.campaign = campaign
        self.plan = plan
        self.store = store
        self.control = control or RunControl()
        self.done = set(done or ())
        self.progress = progress
        self.device_retries = device_retries
        self.read_spacing_s = read_spacing_s(read_period_s)
        self.time_offset_s = time_offset_s
        self.failure: str = ""
        self.rounds = rounds
        self.on_round = on_round
        if bench.stage is not None:
            self.control.stage_stop = bench.stage.stop

    # -- helpers ---------------------------------------------------------------
    def _checkpoint(self) -> None:
        self.control.wait_while_paused(
            lambda: self.store.event(Pause()), lambda: self.store.event(Resume())
        )
        if self.control.aborted:
            raise RunAborted(self.control.abort_reason)

    def _read_encoders(self) -> np.ndarray | None:
        return self._positioner.read_encoders()

    def _abort_check(self) -> None:
        if self.control.aborted:
            raise RunAborted(self.control.abort_reason)

    def _move(self, p: PlannedPoint) -> np.ndarray | None:
        """Move to the target, then correct on the encoders until within tolerance."""
        acq = self.campaign.acquisition

        def logged(attempt: int, err: np.ndarray, command: np.ndarray) -> None:
            self.store.event(
                Correction(
                    trajectory=p.trajectory,
                    index=p.index,
                    attempt=attempt,
                    error_mm=err.tolist(),
                    command_mm=command.tolist(),
                ),
                durable=False,
            )

        self._positioner.on_correction = logged
        landing = self._positioner.move_to(np.asarray(p.target), correct=p.index >= 0)
        if p.index >= 0 and landing.error_mm is not None and not landing.in_position:
            self.store.event(
                ToleranceNotMet(
                    trajectory=p.trajectory,
                    index=p.index,
                    error_mm=landing.error_mm.tolist(),
                    tolerance_mm=acq.position_tolerance_mm,
                )
            )
        return landing.encoders_mm

    def _read_sensors(self, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        clock = self.bench.clock
        reads = np.empty((n, 3))
        last = 0.0
        for i in range(n):
            if i and self.read_spacing_s > 0:
                clock.sleep(last + self.read_spacing_s - clock.now())
            last = clock.now()
            r = self.sensors.read()
            reads[i] = (r["a"], r["b"], r["c"])
        mean = reads.mean(axis=0)
        sd = reads.std(axis=0, ddof=1) if n > 1 else None
        return mean, sd

    def _acquire(self, p: PlannedPoint) -> Sample:
        """One point, with device faults retried per policy."""
        acq = self.campaign.acquisition
        last: DeviceError | None = None
        for attempt in range(self.device_retries + 1):
            try:
                enc = self._move(p)
                self.bench.clock.sleep(acq.settle_s)
                enc_after = self._read_encoders()
                if enc_after is not None:
                    enc = enc_after
                mean, sd = self._read_sensors(acq.samples_per_point)
                return Sample(
                    trajectory=p.trajectory,
                    index=p.index,
                    time_s=self.time_offset_s + self.bench.clock.now() - self._t0,
                    cmd=p.target,
                    enc=None if enc is None else vec3(enc),
                    s=vec3(mean),
                    s_sd=None if sd is None else vec3(sd),
                    n=acq.samples_per_point,
                    pass_=p.pass_,
                )
            except DeviceError as exc:
                if self.control.aborted:
                    raise RunAborted(self.control.abort_reason) from None
                last = exc
                # An alarm is not retried: the controller is locked until a
                # recovery, and a retry would only meet the same latched alarm.
                retrying = attempt < self.device_retries and not isinstance(exc, StageAlarm)
                self.store.event(
                    Fault(
                        trajectory=p.trajectory,
                        index=p.index,
                        attempt=attempt + 1,
                        device=exc.device,
                        error=str(exc),
                        retrying=retrying,
                    )
                )
                if not retrying:
                    raise
        assert last is not None
        raise last

    # -- the run ---------------------------------------------------------------
    def run(self) -> SequenceStatus:
        """Acquire every point not yet done. Returns completed | aborted | failed."""
        self._t0 = self.bench.clock.now()
        acq = self.campaign.acquisition
        self._positioner = Positioner(
            self.stage,
            self.bench.encoders,
            tolerance_mm=acq.position_tolerance_mm,
            max_corrections=acq.max_corrections,
            approach_mm=acq.approach_mm,
            check=self._abort_check,
        )
        total = self.plan.total_points
        self._done_count = len(self.done)
        self._acquired = 0
        wall0 = time.monotonic()
        status: SequenceStatus = "completed"
        rounds = self.rounds if self.rounds is not None else [self.plan.trajectories]
        try:
            for j, trajectories in enumerate(rounds):
                for traj in trajectories:
                    self._trajectory(traj, j, total, wall0)
                if self.on_round is not None and self.on_round(j):
                    break
        except RunAborted as exc:
            status = "aborted"
            self.failure = str(exc)
            self._stop_stage()
        except DeviceError as exc:
            # a move cut short by our own stop surfaces as a device error
            status = "aborted" if self.control.aborted else "failed"
            self.failure = self.control.abort_reason if self.control.aborted else str(exc)
            self._stop_stage()
        except BaseException:
            self._stop_stage()
            raise
        return status

    def _trajectory(self, traj: PlannedTrajectory, round_: int, total: int, wall0: float) -> None:
        """One (partial) trajectory: its points out, then its returns, those not done yet."""
        for pass_, points in ((0, traj.points), (1, traj.returns)):
            todo = [p for p in points if p.key not in self.done]
            if not todo:
                continue
            self._checkpoint()
            tagged: dict[str, Any] = {"trajectory": traj.name, "pass": pass_}
            if self.rounds is not None:
                tagged["round"] = round_ + 1
            self.store.event(TrajectoryStart.model_validate({"points": len(todo), **tagged}))
            self._approach(traj.name, todo[0], traj.direction, pass_)
            for p in todo:
                self._checkpoint()
                sample = self._acquire(p)
                self.store.append_sample(sample)
                self.done.add(p.key)
                self._acquired += 1
                self._done_count += 1
                done = self._done_count
                self.store.notify(SampleNotice(sample=sample.as_dict(), done=done, total=total))
                if self.progress is not None:
                    rate = (time.monotonic() - wall0) / self._acquired
                    self.progress(Progress(done, total, traj.name, rate * (total - done)))
            self.store.event(TrajectoryEnd.model_validate(tagged))

    def _approach(
        self, name: str, first: PlannedPoint, direction: tuple[float, float, float], pass_: int
    ) -> None:
        """Start a pass from ``approach_mm`` before its first point, against the pass's
        direction of travel (beyond the last point on the way back), so that every
        point of the pass is approached travelling the same way."""
        approach_mm = self.campaign.acquisition.approach_mm
        if approach_mm <= 0:
            return
        self._move(approach_point(name, first.target, direction, approach_mm, pass_))
        travel = np.asarray(direction) * (-1.0 if pass_ else 1.0)
        self._positioner.approach_from(travel)

    def _stop_stage(self) -> None:
        if self.bench.stage is not None:
            try:
                self.bench.stage.stop()
                self.store.event(StageStopped(device=self.bench.stage.name))
            except Exception as exc:
                self.store.event(Fault(device=self.bench.stage.name, error=f"stop failed: {exc}"))
