"""``orthod apply RUN_DIR BENCH.yaml [--profile NAME] [--save] [--json]`` (docs/reference.md §12).

Writes a run's compensation into a controller that can hold it — Klipper:
``SET_SKEW`` with the run's factors (§9), ``SKEW_PROFILE SAVE=NAME``, and
with ``--save`` ``SAVE_CONFIG`` (Klipper writes printer.cfg and restarts,
losing its homing; orthod says so first and loads the profile again after) —
reads it back and prints what is in force. A controller that cannot hold it
(GRBL, Zaber) is exit 2, pointing to ``orthod compensate``.

``--json`` prints ``{"controller", "profile", "in_force": {xy, xz, yz},
"saved", "before", "run"}`` on stdout; messages go to stderr.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from drivers.errors import DeviceError
from orthod.cli.bench_session import err, open_locked
from orthod.errors import OrthodError

PAIRS = ("xy", "xz", "yz")


def _factors(f: dict[str, float] | None) -> str:
    if f is None:
        return "none"
    return ", ".join(f"{p} = {f[p]:+.9f}" for p in PAIRS)


def apply(
    run_dir: Annotated[Path, typer.Argument(help="the run whose compensation to apply")],
    bench_file: Annotated[Path, typer.Argument(help="bench YAML file of the controller")],
    profile: Annotated[
        str | None, typer.Option("--profile", help="profile name (default orthod_<run id>)")
    ] = None,
    save: Annotated[
        bool,
        typer.Option("--save", help="SAVE_CONFIG: keep it in printer.cfg (Klipper restarts)"),
    ] = False,
    json_out: Annotated[bool, typer.Option("--json", help="print the result as JSON only")] = False,
) -> None:
    """Write a run's skew correction into the machine's controller and read it back."""
    from orthod.config import load_bench
    from orthod.machine.firmware import apply_to_controller
    from orthod.machine.transform import load_compensation

    try:
        comp = load_compensation(run_dir)
        cfg = load_bench(bench_file)
    except OrthodError as exc:
        err(f"error: {exc}")
        raise typer.Exit(exc.exit_code) from None
    if cfg.stage is None:
        where = "a simulated bench: serve it with `orthod simbench`" if cfg.sim else "no stage"
        err(f"error: {bench_file}: stage: {where}; apply needs the machine's controller")
        raise typer.Exit(2)
    controller = cfg.stage.driver
    if save:
        err(
            "--save: SAVE_CONFIG makes Klipper write printer.cfg and restart; the machine "
            "loses its homing (home it again before moving it)"
        )
    with open_locked(bench_file, None) as bench:
        stage = bench.stage
        assert stage is not None
        try:
            result = apply_to_controller(
                stage, comp, controller=controller, profile=profile, save=save
            )
        except OrthodError as exc:
            err(f"error: {exc}")
            raise typer.Exit(exc.exit_code) from None
        except DeviceError as exc:
            err(f"error: {exc}")
            raise typer.Exit(1) from None
    if json_out:
        typer.echo(json.dumps(result.as_json()))
        return
    typer.echo(f"run        {result.run}")
    typer.echo(f"controller {stage.controller_name} ({bench_file})")
    typer.echo(f"before     {_factors(result.before)}")
    typer.echo(f"in force   {_factors(result.in_force)}  (read back)")
    typer.echo(
        f"profile    {result.profile}"
        + ("  saved in printer.cfg (SAVE_CONFIG)" if result.saved else "  for this session")
    )
    if not result.saved:
        typer.echo(
            f"keep it:   orthod apply {run_dir} {bench_file} --profile {result.profile} --save"
        )
    typer.echo(
        f"in the start G-code, after homing: SKEW_PROFILE LOAD={result.profile}; "
        "verify: orthod run CAMPAIGN.yaml --compensation firmware"
    )
