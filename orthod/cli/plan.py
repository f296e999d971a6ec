"""``orthod plan BENCH.yaml`` (docs/reference.md §11): the campaign that can decide.

Writes the campaign (``-o``, else stdout) and a summary (stderr; stdout with
``--json``, the campaign then only to ``-o``). Exit 0 whether the target is
reachable or not; 2 for bad input. Moves nothing: on hardware it opens the
controller's port only to read its settings.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any

import typer

from orthod.errors import UserInputError

ALL_PAIRS = ("xy", "xz", "yz")


def _pairs(text: str) -> list[str]:
    out = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in out if p not in ALL_PAIRS]
    if bad or not out:
        raise UserInputError(
            f"--pairs {text!r}: pairs are {', '.join(ALL_PAIRS)} (comma-separated); "
            f"not {', '.join(bad) or 'empty'}"
        )
    return sorted(set(out), key=ALL_PAIRS.index)


def _controller_limits(bench: Any) -> Any:
    """A hardware bench's controller limits, read without moving anything."""
    from drivers.errors import DeviceError
    from orthod.campaign.bench_access import open_bench

    try:
        with open_bench(bench) as hw:
            return hw.stage.limits() if hw.stage is not None else None
    except DeviceError as exc:
        typer.echo(
            f"note: the controller's limits could not be read ({exc}); planning with "
            "the bench file's feed only (no acceleration)",
            err=True,
        )
        return None


def plan(
    bench_file: Annotated[Path, typer.Argument(help="bench YAML file (real or simulated)")],
    threshold_deg: Annotated[
        float, typer.Option("--threshold-deg", min=1e-6, max=45.0, help="the threshold T, deg")
    ] = 0.05,
    tur: Annotated[
        float, typer.Option("--tur", min=1.0, max=100.0, help="test uncertainty ratio T/U")
    ] = 4.0,
    pairs: Annotated[str, typer.Option("--pairs", help="pairs to decide, e.g. xy,xz")] = "xy,xz,yz",
    max_time_min: Annotated[
        float, typer.Option("--max-time-min", min=0.01, max=100_000.0, help="bench time, min")
    ] = 120.0,
    from_run: Annotated[
        Path | None,
        typer.Option("--from", help="a pilot run: its measured noise, drift, time per point"),
    ] = None,
    angles_only: Annotated[
        bool, typer.Option("--angles-only", help="end-weighted positions_mm (no straightness)")
    ] = False,
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="write the campaign here")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="the summary as JSON on stdout")] = False,
) -> None:
    """Design the fastest campaign that reaches U ≤ T/TUR on every pair; moves nothing."""
    import yaml

    from orthod.campaign.planner import (
        campaign_dict,
        check_planned,
        inputs_from_run,
        inputs_of_bench,
        plan_campaign,
        summary,
    )
    from orthod.config import load_bench
    from orthod.store import atomic_write_text, dumps_json

    wanted = _pairs(pairs)
    bench = load_bench(bench_file)
    if from_run is not None and not from_run.is_dir():
        raise UserInputError(f"--from {from_run}: no such run directory")
    where = output.parent if output is not None else Path.cwd()
    ref = os.path.relpath(bench_file.resolve(), where.resolve())
    limits = _controller_limits(bench) if bench.sim is None else None
    inputs = inputs_of_bench(bench, ref, limits=limits)
    if from_run is not None:
        inputs = inputs_from_run(inputs, from_run)
    result = plan_campaign(
        inputs,
        threshold_deg=threshold_deg,
        tur=tur,
        pairs=wanted,
        max_time_min=max_time_min,
        angles_only=angles_only,
        name=(output.stem.removeprefix("campaign-") if output is not None else "decide"),
    )
    problems = check_planned(result)
    if problems:  # the planner placed a point outside travel: say so, never write it
        raise UserInputError("the planned campaign leaves the travel:\n  " + "\n  ".join(problems))
    doc = summary(result)
    predicted = ", ".join(f"{p} {v['U_deg']:.4f}°" for p, v in doc["pairs"].items())
    opts = [
        f"--threshold-deg {threshold_deg:g}" if threshold_deg != 0.05 else "",
        f"--tur {tur:g}" if tur != 4.0 else "",
        f"--pairs {','.join(wanted)}" if wanted != list(ALL_PAIRS) else "",
        f"--max-time-min {max_time_min:g}" if max_time_min != 120.0 else "",
        f"--from {from_run}" if from_run is not None else "",
        "--angles-only" if angles_only else "",
        f"-o {output}" if output is not None else "",
    ]
    how = (
        f"# Made by `orthod plan {' '.join([str(bench_file), *[o for o in opts if o]])}`.\n"
        f"# Predicted: U {predicted} (target {result.target_U_deg:.4g}°), about "
        f"{doc['duration_s'] / 60:.1f} min"
        + ("" if result.reachable else "; the target is NOT reachable within the time")
        + ".\n"
    )
    text = how + yaml.safe_dump(campaign_dict(result), sort_keys=False)
    if output is not None:
        atomic_write_text(output, text)
    elif not json_out:
        typer.echo(text, nl=False)
    if json_out:
        typer.echo(dumps_json(doc))
    else:
        short = {k: v for k, v in doc.items() if k != "campaign"}
        typer.echo(dumps_json(short), err=True)
