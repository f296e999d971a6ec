"""``orthod export`` and ``orthod compensate``: a run's compensation into the machine (docs/reference.md §9)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from orthod.errors import UserInputError


def export(
    run_dir: Annotated[Path, typer.Argument(help="run directory whose results.json holds C")],
    fmt: Annotated[
        str, typer.Option("--format", help="klipper | marlin | rrf | matrix")
    ] = "matrix",
    square_mm: Annotated[
        float, typer.Option("--square-mm", help="side of the virtual square (Klipper, RRF S)")
    ] = 100.0,
) -> None:
    """Print the run's compensation in a controller's own terms, with its residual."""
    from orthod.machine.export import export_text
    from orthod.machine.transform import load_compensation

    typer.echo(export_text(load_compensation(run_dir), fmt, square_mm), nl=False)


def _triple(text: str, option: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(abs(v) < float("inf") for v in values):
        raise UserInputError(f"{option}: expected X,Y,Z in mm (three numbers), got {text!r}")
    return values


#: the finest chord tolerance of a linearised arc, mm (1 nm: far below any step)
MIN_TOLERANCE_MM = 1e-6


def compensate(
    run_dir: Annotated[Path, typer.Argument(help="run directory whose results.json holds C")],
    program: Annotated[Path, typer.Argument(help="G-code program to rewrite")],
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="output file (default: stdout)")
    ] = None,
    tolerance_mm: Annotated[
        float, typer.Option("--tolerance-mm", help="largest chord error of a linearised arc")
    ] = 0.001,
    origin: Annotated[
        str | None,
        typer.Option("--origin", help="X,Y,Z (mm, machine) that stays fixed; default machine zero"),
    ] = None,
    bench: Annotated[
        Path | None,
        typer.Option(
            "--bench",
            help="bench file whose travel the output is checked against (default: the "
            "bench in the run's campaign.yaml)",
        ),
    ] = None,
) -> None:
    """Rewrite a G-code program so the tool follows the programmed path in O-XGH."""
    import dataclasses
    import sys

    from orthod.machine.gcode import rewrite_file
    from orthod.machine.transform import bench_travel_of_run, load_compensation

    comp = load_compensation(run_dir)
    o = _triple(origin, "--origin") if origin is not None else (0.0, 0.0, 0.0)
    if not (MIN_TOLERANCE_MM <= tolerance_mm < 1.0):
        raise UserInputError(
            f"--tolerance-mm: {tolerance_mm:g} must be in [{MIN_TOLERANCE_MM:g}, 1) mm "
            "(below a nanometre no controller can follow it)"
        )
    if bench is not None:
        from orthod.config import load_bench

        cfg = load_bench(bench)
        if cfg.travel_mm is None:
            raise UserInputError(
                f"--bench {bench}: the bench gives no travel_mm; the rewritten program is "
                "checked against it, so give stage.travel_mm"
            )
        comp = dataclasses.replace(comp, travel_mm=dict(cfg.travel_mm), bench=cfg.name)
    elif comp.travel_mm is None:
        # never rewrite without the travel check: an output point outside the
        # stage's travel must be refused, not sent to the machine
        _, _, why = bench_travel_of_run(comp.source.parent)
        raise UserInputError(
            f"{run_dir}: the travel of the run's bench is unknown ({why}); give the bench "
            "the program will run on with --bench BENCH.yaml"
        )
    stats = rewrite_file(
        comp, program, output, tolerance_mm=tolerance_mm, origin_mm=o, progress=sys.stderr
    )
    typer.echo(
        f"{program}: {stats.lines_in} lines in, {stats.lines_out} out, {stats.moves} moves, "
        f"{stats.arcs} arcs as {stats.chords} chords"
        + (f" → {output}" if output is not None else ""),
        err=True,
    )
