"""``orthod simbench BENCH-SIM.yaml --write-bench OUT.yaml`` (docs/reference.md §7).

Serves the wire-level simulators of a simulated bench on loopback, writes
OUT.yaml (atomically, once every simulator listens): a bench file of real
drivers pointed at them, and runs until SIGINT or SIGTERM, then stops the
simulators and exits 0. A script can wait for OUT.yaml to appear and then
run anything against it (``orthod devices read OUT.yaml``,
``orthod run`` of a campaign whose ``bench`` is OUT.yaml).
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
import yaml

from orthod.config import BenchConfig, load_bench
from orthod.errors import UserInputError
from orthod.store import atomic_write_text


def bench_yaml(bench: dict[str, Any], source: Path) -> str:
    """The written bench file, with a header saying where it came from."""
    header = (
        f"# Written by `orthod simbench {source}`: real drivers pointed at its wire-level\n"
        "# simulators on loopback. Valid while that simbench runs.\n"
    )
    return header + yaml.safe_dump(bench, sort_keys=False)


def simbench(
    bench_sim: Annotated[Path, typer.Argument(help="a simulated bench file (with sim:)")],
    write_bench: Path = typer.Option(
        ..., "--write-bench", help="bench file of real drivers to write (atomically)"
    ),
    port_base: int | None = typer.Option(
        None,
        "--port-base",
        min=1,
        max=65533,
        help="rs485, motion (and dro) on this port and the next; default: free ports",
    ),
    encoders: Literal["modbus-counter", "dro-ascii"] = typer.Option(
        "modbus-counter", "--encoders", help="how the rulers are read"
    ),
    word_order: Literal["little", "big"] = typer.Option(
        "little", "--word-order", help="counter module word order"
    ),
    retries: int = typer.Option(2, "--retries", min=0, help="retries written for the RS-485 bus"),
    timeout_s: float = typer.Option(
        0.2, "--timeout-s", min=0.001, help="reply timeout written for the RS-485 bus, s"
    ),
) -> None:
    """Serve a simulated bench's devices over their real protocols on 127.0.0.1."""
    from sim_backends.wire.bench import WireBench, wire_controller
    from sim_backends.wire.serving import WireOptions

    parent = write_bench.parent
    if not parent.is_dir():
        # said before anything listens: a bench file nobody can find helps no one
        raise UserInputError(
            f"--write-bench {write_bench}: the directory {parent} does not exist; make it first"
        )
    cfg = load_bench(bench_sim)
    if cfg.sim is None:
        raise UserInputError(
            f"{bench_sim}: sim: a simulated bench (with a sim: mapping) is needed; "
            "this one describes real hardware"
        )
    try:
        wire_controller(cfg.sim.stage.controller)
    except ValueError as exc:
        raise UserInputError(f"{bench_sim}: {exc}") from None
    options = WireOptions(
        encoders=encoders,
        word_order=word_order,
        retries=retries,
        timeout_s=timeout_s,
        port_base=port_base,
    )
    wire = WireBench(cfg.sim, name=cfg.name, options=options)
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            wire.start()
        except RuntimeError as exc:
            raise UserInputError(f"--port-base {port_base}: {exc}") from None
        bench = wire.bench_dict()
        BenchConfig.model_validate(bench)  # what we hand out must load
        try:
            atomic_write_text(write_bench, bench_yaml(bench, bench_sim))
        except OSError as exc:
            raise UserInputError(
                f"--write-bench {write_bench}: cannot write it: {exc.strerror or exc}"
            ) from None
        for bus, url in wire.urls.items():
            typer.echo(f"{bus:<7} {url}")
        typer.echo(f"bench   {write_bench}")
        typer.echo("serving; stop with Ctrl-C or SIGTERM")
        sys.stdout.flush()
        while not stop.wait(0.2):
            pass
        typer.echo("stopping", err=True)
    finally:
        wire.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
