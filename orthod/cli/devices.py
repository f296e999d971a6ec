"""``orthod devices``: commissioning commands on one bench (docs/reference.md §4).

- ``read BENCH.yaml [--json]``: one reading of every sensor and encoder and
  the stage position. Reading never unlocks or moves the stage.
- ``move BENCH.yaml --to X,Y,Z [--json]``: an open-loop move in machine
  coordinates; returns when the controller reports Idle at the target, then
  prints the readings (no correction on them).
- ``home BENCH.yaml``: the stage's homing cycle, then the readings.

JSON (``--json``, only JSON on stdout): ``{"sensors": {"a": mm, …},
"encoders": {"x": mm, …}, "stage": {"x": mm, …}}``, a section the bench lacks
left out; a sensor out of range reads ``null`` and the JSON is still printed.
``read`` then exits 1 naming it on stderr; ``move`` and ``home``, whose move
succeeded, print a warning naming the sensor and exit 0 (sensors out of range
at a target are normal while commissioning). Warnings the stage gives (an
unlock without homing) go to stderr. Exit 2: bad bench file or arguments, a
target outside travel or outside GRBL's soft-limit box (naming axis and
limit); exit 1: a hardware error (naming the device); 130 / 143: SIGINT /
SIGTERM (the stage is stopped first).
"""

from __future__ import annotations

import json
import math
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from drivers.base import Bench
from drivers.errors import DeviceError, TravelLimitError
from orthod.campaign.bench_access import read_bench
from orthod.cli.bench_session import err as _err
from orthod.cli.bench_session import open_locked as _open

devices_app = typer.Typer(
    name="devices",
    help="Read the sensors, encoders and stage of a bench; move or home the stage.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

BenchArg = Annotated[Path, typer.Argument(help="bench YAML file")]
JsonOpt = Annotated[bool, typer.Option("--json", help="print the readings as JSON only")]
WireLogOpt = Annotated[
    Path | None, typer.Option("--wire-log", help="record every bus frame in hex to FILE")
]


def _fmt(value: float | None) -> str:
    return "   —(out of range)" if value is None else f"{value:+12.4f} mm"


def _print(doc: dict[str, Any], as_json: bool, stage_position: str) -> None:
    """Print one reading; ``stage_position`` names the stage's position in its
    controller's words (:attr:`drivers.base.Stage.position_name`)."""
    if as_json:
        typer.echo(json.dumps(doc))
        return
    titles = {"sensors": "sensors", "encoders": "encoders", "stage": f"stage ({stage_position})"}
    for section, title in titles.items():
        if section in doc:
            typer.echo(f"{title}:")
            for name, value in doc[section].items():
                typer.echo(f"  {name}  {_fmt(value)}")


def _finish(bench: Bench, as_json: bool, *, moved: bool = False) -> None:
    """Read and print; a sensor out of range is exit 1 for a reading, a warning
    after a move that succeeded (``moved``: the move is what was asked)."""
    doc, problems = read_bench(bench)
    _print(doc, as_json, bench.stage.position_name if bench.stage is not None else "")
    for problem in problems:
        _err(f"{'warning' if moved else 'error'}: {problem}")
    if problems and not moved:
        raise typer.Exit(1)


def _warn(info: dict[str, Any]) -> None:
    """The stage's ``warning`` events (an unlock without homing) go to stderr."""
    # here, not at the top: only a stage that reports an event needs the models
    from orthod.documents.events import WarningEvent, parse_event

    event = parse_event(info)
    if isinstance(event, WarningEvent):
        _err(f"warning: {event.message}")


def _parse_target(text: str) -> tuple[float, float, float]:
    parts = [p.strip() for p in text.split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        _err(f"error: --to: expected three numbers X,Y,Z in mm, got {text!r}")
        raise typer.Exit(2)
    return values


class _Signalled(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived: unwind the move, then stop the stage."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signum)


def _raise_signalled(signum: int, frame: object) -> None:
    raise _Signalled(signum)


def _run(bench_file: Path, wire_log: Path | None, action: Callable[[Bench], None]) -> None:
    """Open the bench, run ``action(bench)``, map device errors to exit codes.

    SIGINT and SIGTERM stop the stage before exiting (130, 143).
    """
    with _open(bench_file, wire_log) as bench:
        _act(bench, action)


def _act(bench: Bench, action: Callable[[Bench], None]) -> None:
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {
            sig: signal.signal(sig, _raise_signalled) for sig in (signal.SIGINT, signal.SIGTERM)
        }
    try:
        action(bench)
    except TravelLimitError as exc:
        _err(f"error: {exc} (nothing was sent to the stage)")
        raise typer.Exit(2) from None
    except DeviceError as exc:
        _err(f"error: {exc}")
        raise typer.Exit(1) from None
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, _Signalled) else signal.SIGINT
        if bench.stage is not None:
            try:
                bench.stage.stop()
                _err("interrupted: stage stopped")
            except DeviceError as stop_exc:
                _err(f"interrupted: stopping the stage failed too: {stop_exc}")
        else:
            _err("interrupted")
        raise typer.Exit(128 + int(signum)) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@devices_app.command("read")
def read_cmd(bench_file: BenchArg, as_json: JsonOpt = False, wire_log: WireLogOpt = None) -> None:
    """One reading of every sensor and encoder and the stage position (nothing moves)."""
    _run(bench_file, wire_log, lambda bench: _finish(bench, as_json))


@devices_app.command("move")
def move_cmd(
    bench_file: BenchArg,
    to: Annotated[str, typer.Option("--to", help="target X,Y,Z in mm (machine coordinates)")],
    as_json: JsonOpt = False,
    wire_log: WireLogOpt = None,
) -> None:
    """Move the stage open loop to X,Y,Z (mm); print the readings once Idle at the target."""
    target = _parse_target(to)

    def action(bench: Bench) -> None:
        if bench.stage is None:
            _err(f"error: {bench_file}: stage: the bench has no stage to move")
            raise typer.Exit(2)
        bench.stage.check_target(target)  # refused before anything is sent
        previous = bench.stage.set_event_sink(_warn)
        try:
            bench.stage.connect()
            bench.stage.move_to(target)
        finally:
            bench.stage.set_event_sink(previous)
        if not as_json:
            _err("at target ({:.4f}, {:.4f}, {:.4f}) mm".format(*target))
        _finish(bench, as_json, moved=True)

    _run(bench_file, wire_log, action)


@devices_app.command("home")
def home_cmd(bench_file: BenchArg, as_json: JsonOpt = False, wire_log: WireLogOpt = None) -> None:
    """Run the stage's homing cycle; print the readings when it is done."""

    def action(bench: Bench) -> None:
        if bench.stage is None:
            _err(f"error: {bench_file}: stage: the bench has no stage to home")
            raise typer.Exit(2)
        if not bench.stage.can_home:
            _err(
                f"error: {bench_file}: stage: its controller "
                f"({bench.stage.controller_name}) has no homing cycle orthod can run"
            )
            raise typer.Exit(2)
        bench.stage.home()
        if not as_json:
            _err("homed")
        _finish(bench, as_json, moved=True)

    _run(bench_file, wire_log, action)


@devices_app.command("watch")
def watch_cmd(
    bench_file: BenchArg,
    hz: Annotated[float, typer.Option("--hz", help="readings per second (at most 20)")] = 5.0,
    count: Annotated[
        int, typer.Option("--count", help="stop after N readings (0: until Ctrl-C)")
    ] = 0,
    wire_log: WireLogOpt = None,
) -> None:
    """Live readings refreshed in place until Ctrl-C (nothing moves; the stage is not touched)."""
    from orthod.cli.watch import watch_command

    code = watch_command(bench_file, hz, count, wire_log)
    if code:
        raise typer.Exit(code)
