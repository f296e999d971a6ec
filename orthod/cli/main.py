"""The ``orthod`` command line (docs/reference.md §4).

Exit codes: 0 success; 1 the run failed on hardware (data kept); 2 bad
input; 130 interrupted. With ``--json`` only JSON goes to stdout; logs,
progress and messages go to stderr.
"""

from __future__ import annotations

import json
import signal
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Annotated, Any

import typer
from typer.core import TyperGroup

from orthod.errors import OrthodError, UserInputError

if TYPE_CHECKING:
    from pydantic import BaseModel

    from orthod.campaign.sequencer import Progress
    from orthod.estimate.results import Results

# Sub-commands that live in their own modules, imported only when one is run
# (or listed by --help): `orthod --version` or `check` loads no daemon, no
# FastAPI, no driver it does not use.
LAZY_COMMANDS: dict[str, tuple[str, str]] = {
    "devices": ("orthod.cli.devices", "devices_app"),
    "simulate": ("orthod.cli.simulate", "simulate"),
    "simbench": ("orthod.cli.simbench", "simbench"),
    "plan": ("orthod.cli.plan", "plan"),
    "serve": ("orthod.cli.daemon_client", "serve"),
    "submit": ("orthod.cli.daemon_client", "submit"),
    "status": ("orthod.cli.daemon_client", "status"),
    "abort": ("orthod.cli.daemon_client", "abort"),
    "export": ("orthod.cli.compensation", "export"),
    "compensate": ("orthod.cli.compensation", "compensate"),
    "apply": ("orthod.cli.apply", "apply"),
}


def _load_command(name: str) -> Any:
    """The click command of a lazy sub-command, or None if that part is not installed."""
    import importlib

    module, attr = LAZY_COMMANDS[name]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module or module.startswith(str(exc.name)):
            return None  # that part of orthod is not installed in this build
        raise
    obj = getattr(mod, attr)
    if isinstance(obj, typer.Typer):
        return typer.main.get_group(obj)
    single = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    single.command(name)(obj)
    return typer.main.get_command(single)


class _LazyGroup(TyperGroup):
    def list_commands(self, ctx: Any) -> list[str]:
        names = list(super().list_commands(ctx))
        return names + [n for n in LAZY_COMMANDS if n not in names]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        cmd = super().get_command(ctx, cmd_name)
        if cmd is None and cmd_name in LAZY_COMMANDS:
            cmd = _load_command(cmd_name)
            if cmd is not None:
                self.add_command(cmd, cmd_name)
        return cmd


app = typer.Typer(
    cls=_LazyGroup,
    name="orthod",
    help="Orthogonality and straightness of three-axis stage trajectories.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def err(msg: str) -> None:
    typer.echo(msg, err=True)


def _version(value: bool) -> None:
    if value:
        from orthod import __version__

        typer.echo(f"orthod {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="print the version")
    ] = False,
) -> None:
    """Orthogonality and straightness of three-axis stage trajectories."""


# -- output helpers ------------------------------------------------------------
def format_summary(
    results: Results, *, run_dir: Path | None = None, bench_file: Path | None = None
) -> str:
    """The table `orthod run` prints: angles, deviations, U, verdicts, the TUR reached,
    how a run with until: decided stopped, and for each pair U leaves undecided the
    campaign that would decide it (``run_dir``/``bench_file`` name it; placeholders else)."""
    from orthod.report.decision import decision_line, tur_line, undecided_advice

    if not results.angles:  # a partial run with fewer than two usable lines
        rows = [f"no angles: {results.reason or 'fewer than two lines'}"]
        rows += [f"  {name}: {n} point(s)" for name, n in (results.incomplete or {}).items()]
        rows.append(f"stage: {results.verdict or 'undecided'}")
        return "\n".join(rows)
    rows = [
        f"{'pair':<6}{'angle / deg':>14}{'dev / deg':>12}{'dev / µrad':>12}"
        f"{'dev / arcsec':>14}{'U / deg':>10}  verdict"
    ]
    for pair, a in results.angles.items():
        rows.append(
            f"{pair:<6}{a.angle_deg:>14.5f}{a.deviation_deg:>+12.5f}"
            f"{a.deviation_urad:>+12.1f}{a.deviation_arcsec:>+14.2f}"
            f"{a.U_deg:>10.5f}  {a.verdict}"
        )
    rows.append(
        f"threshold T = {results.threshold_deg:g}°; deviation = angle − 90° "
        f"(positive: obtuse); U = expanded uncertainty (k = "
        f"{next(iter(results.angles.values())).k})"
    )
    rows.append(tur_line(results))
    decided = decision_line(results)
    if decided is not None:
        rows.append(decided)
    overall = results.verdict or ("orthogonal" if results.orthogonal else "non-orthogonal")
    rows.append(f"stage: {overall}")
    rows += undecided_advice(
        results,
        run_dir=str(run_dir) if run_dir is not None else "RUN_DIR",
        bench_file=str(bench_file) if bench_file is not None else None,
    )
    rows.append("")
    rows.append(f"{'line':<6}{'used/points':>12}{'rms / µm':>10}{'rejected':>10}")
    for name, ln in results.lines.items():
        rms = (ln.rms_residual_mm or 0.0) * 1000
        rows.append(
            f"{name:<6}{str(ln.used) + '/' + str(ln.points):>12}{rms:>10.2f}{len(ln.rejected):>10}"
        )
    return "\n".join(rows)


class ProgressBar:
    """Points done, current trajectory and time left, on stderr."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self._last_pct = -1

    def __call__(self, p: Progress) -> None:
        pct = int(100 * p.done / max(p.total, 1))
        eta = int(p.eta_s)
        text = (
            f"[{'#' * (pct // 4):<25}] {p.done}/{p.total} points  trajectory {p.trajectory}  "
            f"{eta // 60}:{eta % 60:02d} left"
        )
        if self.tty:
            sys.stderr.write("\r" + text)
            if p.done == p.total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif pct // 10 != self._last_pct // 10 or p.done == p.total:
            sys.stderr.write(text + "\n")
            sys.stderr.flush()
        self._last_pct = pct


# -- commands -------------------------------------------------------------------
@app.command()
def run(
    campaign: Annotated[Path, typer.Argument(help="campaign YAML file")],
    resume: Annotated[
        Path | None, typer.Option("--resume", help="complete an interrupted run directory")
    ] = None,
    wire_log: Annotated[
        Path | None, typer.Option("--wire-log", help="record every bus frame in hex")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="print results.json")] = False,
    compensation: Annotated[
        Path | None,
        typer.Option(
            "--compensation",
            help="verification run: command every target t (O-XGH) as C·t of this run; "
            "'firmware': through the skew correction the controller has in force",
        ),
    ] = None,
) -> None:
    """Run a campaign on the bench it names and write a run directory."""
    from orthod.campaign.runner import execute
    from orthod.campaign.sequencer import RunControl
    from orthod.config import load_campaign

    loaded = load_campaign(campaign)
    comp: Any = None
    if compensation is not None and str(compensation) == "firmware":
        # the verification run through the controller's own skew correction (§12)
        from orthod.campaign.runner import firmware_in_force

        comp = firmware_in_force(loaded)
        err(f"verification run through the firmware's skew correction: {comp.describe()}")
    elif compensation is not None:
        from orthod.machine.transform import load_compensation

        comp = load_compensation(compensation)
    control = RunControl()

    def on_interrupt(signum: int, frame: FrameType | None) -> None:
        # recorded as what it was: a SIGTERM from a supervisor is not a Ctrl-C
        control.abort(
            "interrupted (Ctrl-C)" if signum == signal.SIGINT else "interrupted (SIGTERM)"
        )

    def on_pause(signum: int, frame: FrameType | None) -> None:
        if not control.paused:
            control.pause()
            err("\npausing after this point (Ctrl-Z again or SIGUSR2 resumes, Ctrl-C stops)")

    def on_resume(signum: int, frame: FrameType | None) -> None:
        if control.paused:
            control.resume()
            err("\nresuming")

    def on_toggle(signum: int, frame: FrameType | None) -> None:
        # Ctrl-Z must not freeze the process mid-move: it pauses between points.
        (on_resume if control.paused else on_pause)(signum, frame)

    handlers = {
        signal.SIGINT: on_interrupt,
        signal.SIGTERM: on_interrupt,
        signal.SIGTSTP: on_toggle,
        signal.SIGUSR1: on_pause,
        signal.SIGUSR2: on_resume,
    }
    previous = {sig: signal.signal(sig, handler) for sig, handler in handlers.items()}
    try:
        outcome = execute(
            loaded,
            resume_dir=resume,
            control=control,
            progress=ProgressBar(),
            wire_log=str(wire_log) if wire_log else None,
            compensation=comp,
        )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    err(f"run directory: {outcome.run_dir}")
    if outcome.status == "completed" and outcome.results is not None:
        if json_out:
            from orthod.store import dumps_json

            typer.echo(dumps_json(outcome.results.to_json()))
        else:
            typer.echo(
                format_summary(
                    outcome.results, run_dir=outcome.run_dir, bench_file=_bench_arg(loaded)
                )
            )
        _build_report(outcome.run_dir)
        return
    _build_report(outcome.run_dir)
    if outcome.status == "interrupted":
        err(
            f"interrupted: stage stopped; completed points are in {outcome.run_dir / 'samples.csv'}"
        )
        err(f"continue with: orthod run {campaign} --resume {outcome.run_dir}")
        raise typer.Exit(130)
    err(f"run {outcome.status}: {outcome.reason}")
    err(f"completed points are kept in {outcome.run_dir / 'samples.csv'}")
    raise typer.Exit(1)


def _bench_arg(loaded: Any) -> Path | None:
    """The bench file as the user would name it to ``orthod plan`` (None: inline)."""
    path: Path | None = loaded.bench_path
    if path is None:
        return None
    try:
        return path.relative_to(Path.cwd())
    except ValueError:
        return path


def _build_report(run_dir: Path) -> None:
    from orthod.campaign.runner import build_report_safely

    problem = build_report_safely(run_dir)
    if problem:
        err(f"warning: {problem}")


@app.command()
def analyze(
    paths: Annotated[list[Path], typer.Argument(help="run directories or samples.csv files")],
    analysis: Annotated[
        Path | None, typer.Option("--analysis", help="analysis YAML overriding the run's")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="one results document per line")] = False,
) -> None:
    """Re-analyse recorded runs."""
    from orthod.campaign.reanalysis import analyze_run_dir, analyze_samples_file
    from orthod.config import load_analysis
    from orthod.store import dumps_json

    cfg = load_analysis(analysis) if analysis else None
    for path in paths:
        if path.is_dir():
            results = analyze_run_dir(path, cfg)
        elif path.exists():
            results = analyze_samples_file(path, cfg)
        else:
            raise UserInputError(f"{path}: no such run directory or samples.csv")
        if json_out:
            typer.echo(dumps_json(results.to_json()))
        else:
            typer.echo(f"== {path}")
            typer.echo(format_summary(results, run_dir=path if path.is_dir() else None))


@app.command()
def check(campaign: Annotated[Path, typer.Argument(help="campaign YAML file")]) -> None:
    """Validate a campaign and its bench and predict every point; moves nothing."""
    from orthod.campaign.check import check_campaign
    from orthod.campaign.plan import check_resolvable
    from orthod.config import load_campaign

    loaded = load_campaign(campaign)
    plan = check_campaign(loaded.campaign, loaded.bench)
    plan.problems.extend(check_resolvable(loaded.campaign, loaded.bench))
    if loaded.bench.sim is None:
        from orthod.campaign.stage_limits import check_controller

        check_controller(loaded.campaign, plan, loaded.bench)
    typer.echo(f"campaign {loaded.campaign.name!r} on bench {loaded.bench.name!r}")
    for t in plan.trajectories:
        first, last = t.points[0].target, t.points[-1].target
        appr = f", approach from {_fmt(t.approach.target)}" if t.approach else ""
        typer.echo(f"  {t.name}: {len(t.points)} points from {_fmt(first)} to {_fmt(last)}{appr}")
        if t.returns:
            back = f" from {_fmt(t.reversal.target)}" if t.reversal else ""
            typer.echo(f"  {t.name}: and back over them in reverse order{back}")
    d = int(plan.duration_s)
    hms = f"{d // 3600}:{d % 3600 // 60:02d}:{d % 60:02d}"
    acq = loaded.campaign.acquisition
    if acq.decided:
        typer.echo(
            f"  until decided: {acq.looks_planned} rounds, each over every trajectory; at most "
            f"{plan.total_points} points, about {hms} at most (the run ends once every pair "
            "is decided)"
        )
    else:
        typer.echo(f"  {plan.total_points} points, about {hms}")
    for note in plan.notes:
        typer.echo(f"  note: {note}")
    for warning in plan.warnings:
        err(f"warning: {warning.message}")
    if plan.problems:
        from orthod.campaign.problems import problems_error

        raise problems_error(
            loaded, plan.problems, f"{len(plan.problems)} problem(s); nothing would move"
        )
    typer.echo("  every point is within travel and sensor range")


def _fmt(v: Iterable[float]) -> str:
    return "(" + ", ".join(f"{c:.3f}" for c in v) + ")"


@app.command()
def schema(
    kind: Annotated[
        str, typer.Argument(help="campaign | bench | study | analysis | results | events")
    ],
) -> None:
    """Print the JSON Schema of a file type (results: the results.json a run writes;
    events: one line of its events.jsonl)."""
    from orthod import config

    if kind == "results":
        from orthod.estimate.results import results_schema

        typer.echo(json.dumps(results_schema(), indent=2))
        return
    if kind == "events":
        from orthod.documents.events import events_schema

        typer.echo(json.dumps(events_schema(), indent=2))
        return

    models: dict[str, Callable[[], type[BaseModel]]] = {
        "campaign": lambda: config.CampaignConfig,
        "bench": lambda: config.BenchConfig,
        "analysis": lambda: config.AnalysisConfig,
        "study": _study_model,
    }
    if kind not in models:
        known = ", ".join([*models, "results", "events"])
        raise UserInputError(f"schema: unknown kind {kind!r} (one of {known})")
    typer.echo(json.dumps(models[kind]().model_json_schema(by_alias=True), indent=2))


def _study_model() -> type[BaseModel]:
    from orthod.study.sensitivity import StudyFile

    return StudyFile


@app.command()
def report(run_dir: Annotated[Path, typer.Argument(help="run directory")]) -> None:
    """(Re)build a run's report.html and figures."""
    from orthod import report as report_mod

    if not run_dir.is_dir():
        raise UserInputError(f"{run_dir}: no such run directory")
    if not (run_dir / "campaign.yaml").is_file() or not (run_dir / "samples.csv").is_file():
        # never write a report into a directory that is not a run
        raise UserInputError(
            f"{run_dir}: not a run directory (it needs the campaign.yaml and samples.csv "
            "that orthod run writes)"
        )
    path = report_mod.build_report(run_dir)
    typer.echo(str(path))


def main(argv: list[str] | None = None) -> int:
    """Entry point: maps every error to its exit code, never a traceback for bad input."""
    if (sys.argv[1:] if argv is None else argv) == ["--version"]:
        # the same answer as the option's, without building the commands (start-up)
        from orthod import __version__

        typer.echo(f"orthod {__version__}")
        return 0
    try:
        rv = app(args=argv, standalone_mode=False)
    except OrthodError as exc:
        err(f"error: {exc}")
        return exc.exit_code
    except KeyboardInterrupt:
        err("interrupted")
        return 130
    except Exception as exc:
        from drivers.errors import DeviceError  # lazily: --version loads no driver

        if isinstance(exc, DeviceError):
            # hardware that failed where no command caught it: its message, exit 1
            err(f"error: {exc}")
            return 1
        # Typer vendors click: match its exceptions by what they can do, not by class.
        kind = type(exc).__name__
        if kind == "Abort":
            err("interrupted")
            return 130
        if kind == "Exit":
            return int(getattr(exc, "exit_code", 0))
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):
            exc.show()
            return 2
        raise
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
