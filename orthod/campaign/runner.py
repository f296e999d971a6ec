"""One campaign run, end to end: check, open the bench, acquire, analyse.

Shared by ``orthod run`` and the daemon so that both produce the same run
directory and the same results.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from drivers.base import Bench, EventSink, Stage
from drivers.errors import DeviceError, SensorOutOfRange
from orthod.campaign.bench_access import open_bench
from orthod.campaign.check import check_campaign
from orthod.campaign.looks import SequentialLooks
from orthod.campaign.nominal import nominal_bench, range_problems
from orthod.campaign.plan import (
    Plan,
    check_resolvable,
    sensor_half_ranges_mm,
    work_centre,
)
from orthod.campaign.problems import Problem, messages, problems_error
from orthod.campaign.reanalysis import (
    APPLIED_FILE,
    CAMPAIGN_FILE,
    read_applied,
    read_run_campaign,
    same_campaign,
)
from orthod.campaign.rounds import in_rounds, round_of
from orthod.campaign.sequencer import Progress, RunControl, Sequencer
from orthod.config import BenchConfig, LoadedCampaign, resolved_campaign_dict
from orthod.documents.events import (
    Fault,
    PreflightOutOfRange,
    PreflightReading,
    StageStopped,
    Start,
    Stop,
    WarningEvent,
    parse_event,
)
from orthod.errors import EstimationError, RunFailed, StorageError, UserInputError
from orthod.estimate.analysis import analyze
from orthod.estimate.results import CompensationApplied, Results, RunRef, ToDecide
from orthod.locks import BenchLock, bench_keys, lock_bench
from orthod.machine.firmware import FirmwareSkew, from_applied
from orthod.machine.transform import RunCompensation
from orthod.store import (
    RunStore,
    Sample,
    atomic_write_text,
    campaign_text,
    dumps_json,
    read_run_events,
    read_samples,
    to_trajectories,
)
from orthod.traceability import file_record, start_event_fields, traceability

#: how a run ended: results.json's and events.jsonl's ``stop`` status
RunStatus = Literal["completed", "aborted", "interrupted", "failed"]


@dataclass
class RunOutcome:
    status: RunStatus
    run_dir: Path
    results: Results | None
    reason: str = ""


def resumed_time_s(store: RunStore, rows: list[Sample], *, simulated: bool) -> float:
    """Where a resumed run's ``time_s`` goes on from, s: past its last row, and on
    hardware the real time since the run's start (the bench drifted meanwhile).

    A simulated bench's clock is its own; its time resumes at the last row's.
    """
    last = max((r.time_s for r in rows), default=0.0)
    if simulated:
        return last
    for event in read_run_events(store.events_path):
        if event.event == "start":
            try:
                started = datetime.fromisoformat(event.t or "")
            except ValueError:
                break
            return max(last, (datetime.now(UTC) - started).total_seconds())
    return last


def plan_or_raise(loaded: LoadedCampaign, compensation: Compensation | None = None) -> Plan:
    command_for = compensation.command_for if compensation is not None else None
    plan = check_campaign(loaded.campaign, loaded.bench, command_for)
    # a measurement (not a simulation study) needs lines the sensors can resolve
    plan.problems.extend(check_resolvable(loaded.campaign, loaded.bench))
    if plan.problems:
        raise problems_error(
            loaded, plan.problems, "the campaign cannot run as planned; nothing was moved"
        )
    return plan


#: a verification run's compensation: another run's C, or the controller's own skew
Compensation = RunCompensation | FirmwareSkew


def compensation_applied(comp: Compensation) -> dict[str, Any]:
    """results.json's record of a verification run's compensation (docs/reference.md §4, §12)."""
    if isinstance(comp, FirmwareSkew):
        return comp.applied()
    return {"run": comp.run, "matrix": comp.matrix.tolist()}


def resumed_compensation(resume_dir: Path, given: Compensation | None) -> Compensation | None:
    """The compensation a resumed run continues with: the one it started with.

    A --compensation that differs from it, or one given to resume a run that
    was not a verification run, is refused (exit 2): the points would not
    belong to one set of axes.
    """
    applied = read_applied(resume_dir)
    if applied is None:
        if given is not None:
            raise UserInputError(
                f"--resume {resume_dir}: the run was not a verification run; "
                "resume it without --compensation"
            )
        return None
    firmware = from_applied(applied)
    if firmware is not None or isinstance(given, FirmwareSkew):
        if firmware is None or not isinstance(given, FirmwareSkew):
            raise UserInputError(
                f"--resume {resume_dir}: resume it with the --compensation it started with "
                f"({'firmware' if firmware is not None else applied.get('run')})"
            )
        if not firmware.same_as(given.factors):
            raise UserInputError(
                f"--resume {resume_dir}: the run started with the firmware skew "
                f"{firmware.describe()}; the controller now has {given.describe()}"
            )
        return firmware
    matrix = np.asarray(applied["matrix"], dtype=float)
    if isinstance(given, RunCompensation) and (
        given.run != applied["run"] or not np.array_equal(given.matrix, matrix)
    ):
        raise UserInputError(
            f"--resume {resume_dir}: the run started with the compensation of run "
            f"{applied['run']!r}; --compensation {given.run!r} differs"
        )
    return given or RunCompensation(
        run=applied["run"],
        source=Path(resume_dir) / APPLIED_FILE,
        matrix=matrix,
        axes=np.linalg.inv(matrix),
        travel_mm=None,
        bench=None,
        axis_u_deg=None,
        axis_U_deg=None,
    )


def _preflight_hardware(
    bench: Bench, bench_cfg: BenchConfig, plan: Plan, store: RunStore
) -> list[Problem]:
    """Predict every point's sensor readings from a first reading at the first point.

    The bench's nominal geometry (:mod:`orthod.campaign.nominal`) with its zero
    found from that reading: sensor a follows x, b y, c z, one mm per mm, each
    reading growing as the stage moves + (the bench file's per-channel
    ``sign`` makes it so; it is also what keeps Q-UVW right-handed). The
    real readings are still checked at every point: a sensor that leaves
    its range fails the run safely.
    """
    if bench.stage is None or bench.sensors is None:
        raise ValueError(f"bench {bench.name!r}: a campaign needs a stage and sensors")
    first = plan.trajectories[0].points[0]
    bench.stage.move_to(first.target)
    r0 = bench.sensors.read()
    base = [r0["a"], r0["b"], r0["c"]]
    store.event(PreflightReading(readings_mm=base, at_mm=list(first.target)))
    nominal = nominal_bench(bench_cfg, centre_mm=work_centre(plan)).zeroed_at(first.target, base)
    return range_problems(plan, nominal)


def _run_meta(resolved: dict[str, Any], loaded: LoadedCampaign, store: RunStore) -> dict[str, Any]:
    """results.json ``meta``: versions, file hashes, devices, conditions, start and end."""
    started = next(
        (ev.t for ev in read_run_events(store.events_path) if ev.event == "start"),
        None,
    )
    return traceability(
        resolved,
        campaign_file=file_record(loaded.path),
        bench_file=file_record(loaded.bench_path),
        started_utc=started,
        ended_utc=datetime.now(UTC).isoformat(timespec="milliseconds"),
    )


def _stop_stage(bench: Bench, store: RunStore) -> None:
    if bench.stage is None:
        return
    try:
        bench.stage.stop()
        store.event(StageStopped(device=bench.stage.name))
    except Exception as exc:  # best effort: the error that got us here is what counts
        store.event(Fault(device="stage", error=f"stop failed: {exc}"))


def _out_of_range_message(
    exc: SensorOutOfRange, bench_cfg: BenchConfig, at: tuple[float, float, float]
) -> str:
    """Each sensor's pre-flight reading, and what to adjust for the ones out of range."""
    half = sensor_half_ranges_mm(bench_cfg)
    readings = exc.readings or {exc.sensor: None}
    lines = [
        "pre-flight: with the stage at the first point "
        f"({', '.join(f'{v:.4f}' for v in at)}) mm a sensor is out of range; "
        "nothing else was moved:"
    ]
    for name in sorted(half):
        value = readings.get(name)
        if name not in readings:
            lines.append(f"sensor {name}: not read")
        elif value is None:
            lines.append(
                f"sensor {name}: out of range (no reading; its range is ±{half[name]:g} mm "
                "about mid-range): move the sensor along its beam, or the gauge block, "
                "until it reads near 0 at this point; check its wiring and channel if it "
                "still reads nothing"
            )
        else:
            lines.append(f"sensor {name}: {value:+.4f} mm (range ±{half[name]:g} mm)")
    return "\n  ".join(lines)


def _lost_in_events(store: RunStore) -> bool:
    """Whether the run's own events say the stage position was lost and not re-homed since."""
    lost = False
    for event in read_run_events(store.events_path):
        if event.event == "position_lost":
            lost = True
        elif event.event == "homed":
            lost = False
    return lost


def _prepare_hardware(
    bench: Bench,
    loaded: LoadedCampaign,
    plan: Plan,
    store: RunStore,
    control: RunControl,
    *,
    first_run: bool,
) -> tuple[RunStatus, str] | None:
    """Connect the stage, check its controller's limits, run the pre-flight.

    The same stop and fault path as a point: a device error stops the stage and
    ends the run ``failed`` (exit 1, report built); Ctrl-C ends it
    ``interrupted`` with the stage stopped; a sensor out of range at the
    pre-flight, or a campaign the controller cannot follow, is a setup error
    (UserInputError, exit 2). Returns (status, reason) when the run ends here.
    """
    from orthod.campaign.stage_limits import check_stage_limits, limits_of_stage

    try:
        if control.aborted:
            return "interrupted", control.abort_reason
        if bench.stage is not None:
            if not first_run and _lost_in_events(store):
                # a resumed run whose stop had to reset in motion: home before moving
                bench.stage.mark_position_lost(
                    "an earlier session of this run reset the stage during motion"
                )
            bench.stage.connect()
            limits = limits_of_stage(bench.stage)
            problems, warnings = check_stage_limits(loaded.campaign, plan, loaded.bench, limits)
            for warning in warnings:
                store.event(WarningEvent(message=warning.message))
            if problems:
                texts = messages(problems)
                store.event(Stop(status="failed", reason="; ".join(texts)))
                raise UserInputError(
                    f"{loaded.path}: the controller cannot run this campaign; nothing "
                    "was moved:\n  " + "\n  ".join(texts)
                )
        if first_run:
            problems = _preflight_hardware(bench, loaded.bench, plan, store)
            if problems:
                store.event(Stop(status="failed", reason="sensor range check failed"))
                raise UserInputError(
                    "sensor range check failed:\n  " + "\n  ".join(messages(problems))
                )
    except SensorOutOfRange as exc:
        if control.aborted:
            _stop_stage(bench, store)
            return "interrupted", control.abort_reason
        message = _out_of_range_message(exc, loaded.bench, plan.trajectories[0].points[0].target)
        store.event(PreflightOutOfRange(readings_mm=exc.readings, error=str(exc)))
        store.event(Stop(status="failed", reason=message))
        raise UserInputError(message) from None
    except DeviceError as exc:
        _stop_stage(bench, store)
        if control.aborted:
            return "interrupted", control.abort_reason
        return "failed", f"pre-flight: {exc}"
    return None


def _open_store(
    loaded: LoadedCampaign,
    resolved: dict[str, Any],
    *,
    resume_dir: Path | None,
    output_dir: Path | None,
    run_dir: Path | None,
    plan: Plan,
) -> tuple[RunStore, set[tuple[str, int, int]], float]:
    """The run's store: the resumed directory (its points done and the bench time it
    reached), the caller's reserved ``run_dir``, or a new directory under the output."""
    campaign = loaded.campaign
    done: set[tuple[str, int, int]] = set()
    time_offset_s = 0.0
    if resume_dir is not None:
        resume_dir = Path(resume_dir)
        if not (resume_dir / CAMPAIGN_FILE).exists():
            raise UserInputError(f"{resume_dir}: not a run directory (no campaign.yaml)")
        stored, _ = read_run_campaign(resume_dir)
        if not same_campaign(resolved, stored):
            raise UserInputError(
                f"--resume {resume_dir}: the campaign differs from the run's own campaign.yaml"
            )
        planned = {p.key for t in plan.trajectories for p in (*t.points, *t.returns)}

        def in_plan(sample: Sample) -> str | None:
            if sample.key in planned:
                return None
            # adopting it would analyse a point the campaign never asked for
            return (
                f"point (trajectory {sample.trajectory!r}, index {sample.index}, pass "
                f"{sample.pass_}) is not in the campaign's plan: --resume continues only "
                "the points the campaign plans; restore the run's samples.csv"
            )

        # checked before the store truncates anything: a refused resume changes no file
        read_samples(resume_dir / "samples.csv", in_plan)
        store = RunStore(resume_dir)
        store.open(truncate_to_rows=0)
        rows = read_samples(store.samples_path)
        done = {s.key for s in rows}
        time_offset_s = resumed_time_s(store, rows, simulated=loaded.bench.sim is not None)
    elif run_dir is not None:
        store = RunStore(Path(run_dir))
        atomic_write_text(store.path / CAMPAIGN_FILE, campaign_text(resolved))
        store.open(truncate_to_rows=None)
    else:
        out = output_dir if output_dir is not None else Path(campaign.output.dir)
        store = RunStore.create(out, campaign.name, resolved)
    return store, done, time_offset_s


def execute(
    loaded: LoadedCampaign,
    *,
    resume_dir: Path | None = None,
    output_dir: Path | None = None,
    control: RunControl | None = None,
    progress: Callable[[Progress], None] | None = None,
    on_store: Callable[[RunStore], None] | None = None,
    wire_log: str | None = None,
    bench: Bench | None = None,
    interrupted_status: RunStatus = "interrupted",
    run_dir: Path | None = None,
    compensation: Compensation | None = None,
) -> RunOutcome:
    """Run (or resume) a campaign. Raises UserInputError before anything moves.

    ``run_dir``: a new, empty directory the caller reserved (the daemon names a
    run before it starts); used instead of creating one under ``output_dir``.
    ``compensation``: a verification run (docs/reference.md §4): every planned target t is a
    position in O-XGH, commanded as C·t; a resumed verification run keeps the
    compensation it started with.
    """
    campaign = loaded.campaign
    if resume_dir is not None:
        compensation = resumed_compensation(Path(resume_dir), compensation)
    plan = plan_or_raise(loaded, compensation)
    resolved = resolved_campaign_dict(loaded)
    owns_bench = bench is None
    # One owner per bench (not while a daemon or another run drives it), taken before
    # anything is written: a refused run leaves no run directory behind.
    bench_lock: BenchLock | None = None
    if owns_bench:
        bench_lock = lock_bench(
            loaded.bench.name, bench_keys(loaded.bench, loaded.bench_path, loaded.path)
        )
    try:
        store, done, time_offset_s = _open_store(
            loaded,
            resolved,
            resume_dir=resume_dir,
            output_dir=output_dir,
            run_dir=run_dir,
            plan=plan,
        )
        if compensation is not None and resume_dir is None:
            atomic_write_text(
                store.path / APPLIED_FILE, dumps_json(compensation_applied(compensation)) + "\n"
            )
        if on_store is not None:
            on_store(store)
    except BaseException:
        if bench_lock is not None:
            bench_lock.release()
        raise
    control = control or RunControl()
    status: RunStatus = "failed"
    reason = ""
    refused = False  # refused before anything moved: a directory made here goes again
    hooked = False
    previous_sink: EventSink | None = None
    try:
        try:
            if bench is None:
                bench = open_bench(
                    loaded.bench,
                    wire_log=wire_log,
                    on_retry=lambda info: store.event(parse_event(info)),
                    work_centre_mm=work_centre(plan),
                )
        except DeviceError as exc:
            store.event(Stop(status="failed", reason=str(exc)))
            raise RunFailed(f"cannot open the bench: {exc}") from exc
        if not owns_bench:
            # a long-lived bench (the daemon's): centred for this campaign, as
            # check_campaign assumed (a simulated operator does it on a sim bench)
            bench.centre_sensors_at(work_centre(plan))
        if time_offset_s > 0:
            # the bench went on living while the run was stopped: a simulated one's
            # time goes on from the run's, so it drifts on and draws fresh noise
            bench.resume_at(time_offset_s)
        stage = bench.stage
        if stage is not None:
            try:
                refusal = firmware_refusal(stage, compensation)
            except DeviceError as exc:
                store.event(Stop(status="failed", reason=str(exc)))
                raise RunFailed(f"cannot read the controller's skew correction: {exc}") from exc
            if refusal:
                store.event(Stop(status="failed", reason=refusal))
                refused = True
                raise UserInputError(refusal)
            # Ctrl-C or an abort stops the stage from the first move on (pre-flight included)
            control.stage_stop = stage.stop

            # the stage's own events (recoveries, lost positions, stops) go to the run's
            def to_run_events(info: dict[str, Any]) -> None:
                store.event(parse_event(info))

            previous_sink = stage.set_event_sink(to_run_events)
            hooked = True
        extra: dict[str, Any] = {}
        if isinstance(compensation, FirmwareSkew):
            extra = {"compensation": "firmware", "firmware": compensation.applied()["firmware"]}
        elif compensation is not None:
            extra = {"compensation": compensation.run}
        store.event(
            Start.model_validate(
                {
                    "event": "start" if resume_dir is None else "resume_run",
                    "campaign": campaign.name,
                    "bench": loaded.bench.name,
                    "total_points": plan.total_points,
                    "already_done": len(done),
                    "estimated_duration_s": plan.duration_s,
                    **extra,
                    **start_event_fields(loaded.path, loaded.bench_path),
                }
            )
        )
        for warning in plan.warnings:
            store.event(WarningEvent(message=warning.message))
        if loaded.bench.sim is None:
            ended = _prepare_hardware(bench, loaded, plan, store, control, first_run=not done)
            if ended is not None:
                status, reason = ended
                if status == "interrupted":
                    status = interrupted_status
                store.event(Stop(status=status, reason=reason))
                return RunOutcome(status, store.path, None, reason)
        acq = campaign.acquisition
        looks: SequentialLooks | None = None
        rounds = None
        if acq.decided:
            rounds = in_rounds(plan, acq.looks_planned, acq.approach_mm)
            looks = SequentialLooks(
                campaign, store, rounds, resolution_mm=bench.sensor_resolution_mm
            )
        seq = Sequencer(
            bench,
            campaign,
            plan,
            store,
            control,
            done=done,
            progress=progress,
            read_period_s=loaded.bench.sample_period_s,
            time_offset_s=time_offset_s,
            rounds=rounds,
            on_round=looks,
        )
        status = seq.run()
        reason = seq.failure
        if status == "aborted" and control.abort_reason.startswith("interrupted"):
            status = interrupted_status
        results = None
        if status == "completed":
            rows = read_samples(store.samples_path)
            if looks is not None:
                # the rounds looked at (a decided run's rows are all of them)
                rows = [r for r in rows if round_of(r.index, acq.looks_planned) < looks.looks_used]
            try:
                results = analyze(
                    to_trajectories(rows, [t.name for t in campaign.trajectories]),
                    campaign.analysis,
                    resolution_mm=bench.sensor_resolution_mm,
                )
            except EstimationError as exc:
                store.event(Stop(status="failed", reason=f"analysis: {exc}"))
                raise
            if looks is not None:
                results = looks.final_results(results)
            results.run = RunRef(name=campaign.name, dir=store.path.name)
            if compensation is not None:
                results.compensation_applied = CompensationApplied.model_validate(
                    compensation_applied(compensation)
                )
            results.meta = _run_meta(resolved, loaded, store)
            store.write_results(results.to_json())
            answer = planner_answer(results, loaded, store.path, bench)
            if answer is not None:
                results.to_decide = ToDecide.model_validate(answer)
                store.write_results(results.to_json())
        store.event(Stop(status=status, reason=reason))
        return RunOutcome(status, store.path, results, reason)
    except StorageError as exc:
        # the disk, not the bench: stop event (the reserve makes room for it), exit 1
        store.stop_after_storage_failure(str(exc))
        raise
    finally:
        if bench is not None and bench.stage is not None and hooked:
            bench.stage.set_event_sink(previous_sink)
        store.close()
        if owns_bench and bench is not None:
            bench.close()
        if refused and resume_dir is None and run_dir is None:
            shutil.rmtree(store.path, ignore_errors=True)
        if bench_lock is not None:
            bench_lock.release()


#: the planner's TUR option's largest value (orthod plan --tur)
MAX_PLANNER_TUR = 100.0


def planner_answer(
    results: Results, loaded: LoadedCampaign, run_dir: Path, bench: Bench
) -> dict[str, Any] | None:
    """results.json's ``to_decide``: the planner's campaign, from this run's own noise,
    drift and time per point (``orthod plan BENCH --from RUN_DIR``), that would decide
    the pairs U left undecided; None when every pair is decided (or none can be).

    Never raises: the run's data and results are on disk already; a plan that
    cannot be made is recorded as ``error`` and the command is still given.
    """
    from orthod.report.decision import undecided_by_u

    needed = undecided_by_u(results)
    if not needed or results.threshold_deg is None:
        return None
    tur = min(MAX_PLANNER_TUR, max(needed.values()))
    # planned from this run (results.json's run.dir): nothing here names it, so that
    # two runs of one seed keep identical results
    answer: dict[str, Any] = {"pairs": list(needed), "tur": tur}
    try:
        from orthod.campaign.planner import (
            inputs_from_run,
            inputs_of_bench,
            plan_campaign,
            summary,
        )
        from orthod.campaign.stage_limits import limits_of_stage

        limits = None
        if loaded.bench.sim is None and bench.stage is not None:
            limits = limits_of_stage(bench.stage)
        ref = str(loaded.bench_path) if loaded.bench_path is not None else loaded.bench
        inputs = inputs_from_run(inputs_of_bench(loaded.bench, ref, limits=limits), run_dir)
        max_time_min = 120.0
        doc = summary(
            plan_campaign(
                inputs,
                threshold_deg=float(results.threshold_deg),
                tur=tur,
                pairs=list(needed),
                max_time_min=max_time_min,
            )
        )
    except Exception as exc:  # the planner's refusal is advice lost, not a failed run
        answer["error"] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return answer
    answer.update(
        {
            "reachable": doc["reachable"],
            "U_deg": {p: v["U_deg"] for p, v in doc["pairs"].items()},
            "duration_s": doc["duration_s"],
            "passes": doc["passes"],
            "limiting": doc["limiting"],
            "max_time_min": max_time_min,
        }
    )
    return answer


def firmware_in_force(loaded: LoadedCampaign, runs_dir: Path | None = None) -> FirmwareSkew:
    """The skew correction the campaign's controller has in force, for a verification run
    through it (``--compensation firmware``); exit 2 when there is none.

    Opens the bench under its lock, reads, closes: nothing moves. ``runs_dir``
    (default the campaign's output) is searched for the run the factors came
    from (:func:`orthod.machine.firmware.measured_run_of`).
    """
    from orthod.machine.firmware import verification_skew

    lock = lock_bench(loaded.bench.name, bench_keys(loaded.bench, loaded.bench_path, loaded.path))
    try:
        try:
            bench = open_bench(loaded.bench)
        except DeviceError as exc:
            raise RunFailed(f"cannot open the bench: {exc}") from exc
        try:
            if bench.stage is None:
                raise UserInputError(f"{loaded.path}: bench: --compensation firmware needs a stage")
            try:
                held = bench.stage.firmware_compensation()
            except DeviceError as exc:
                raise RunFailed(f"cannot read the controller's skew correction: {exc}") from exc
            controller = bench.stage.controller_name
        finally:
            bench.close()
    finally:
        lock.release()
    if held is None:
        raise UserInputError(
            f"--compensation firmware: the {controller} of bench {loaded.bench.name!r} has no "
            "skew correction in force; put a run's there first: orthod apply RUN_DIR BENCH.yaml"
        )
    where = runs_dir if runs_dir is not None else Path(loaded.campaign.output.dir)
    return verification_skew(held, where)


def firmware_refusal(stage: Stage, compensation: Compensation | None) -> str:
    """Why a run cannot start with the skew correction the controller has in force
    ("" when it can), docs/reference.md §12.

    A measurement must see the raw machine, so a skew in force is refused
    unless this is the verification run through it (``--compensation
    firmware``), which in turn needs the very factors it planned with.
    """
    in_force = stage.firmware_compensation()
    if isinstance(compensation, FirmwareSkew):
        if in_force is None:
            return (
                f"--compensation firmware: the {stage.controller_name} has no skew correction "
                "in force; put one there first (orthod apply RUN_DIR BENCH.yaml)"
            )
        if not compensation.same_as(in_force.factors()):
            return (
                f"--compensation firmware: the skew in force changed since the run was "
                f"planned (planned {compensation.describe()})"
            )
        return ""
    if in_force is None:
        return ""
    held = FirmwareSkew(in_force.factors(), profile=in_force.profile)
    return (
        f"the {stage.controller_name} has a skew correction in force ({held.describe()}): "
        "a measurement must see the raw machine. Clear it with "
        f"{in_force.clear_hint or 'the controller'}, then run again; or measure through it "
        "(the verification run): orthod run CAMPAIGN.yaml --compensation firmware"
    )


def build_report_safely(run_dir: Path) -> str:
    """report.html and figures of a run that just ended, complete or not; "" when
    built, else why not. Never raises: the samples and results are on disk
    already, and a report that fails to draw must not turn a run into a failure."""
    try:
        from orthod import report

        report.build_report(run_dir)
    except Exception as exc:
        return f"report not built: {exc}"
    return ""
