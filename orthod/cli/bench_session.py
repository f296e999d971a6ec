"""One bench opened for a command-line session: loaded, locked, opened; closed and unlocked after.

Shared by ``orthod devices`` and ``orthod devices watch``, so both refuse a bench
another process owns in the same words and with the same exit codes.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import typer

from drivers.base import Bench
from drivers.errors import DeviceError


def err(msg: str) -> None:
    typer.echo(msg, err=True)


@contextlib.contextmanager
def open_locked(bench_file: Path, wire_log: Path | None) -> Iterator[Bench]:
    """The bench, loaded, locked and opened; closed and unlocked at the end.

    Bad files exit 2; a bench another orthod process owns (a run, a daemon)
    exits 1 naming it, before anything is sent (a reading transmits on the
    lines it would share); unopenable hardware exits 1.
    """
    from orthod.campaign.bench_access import open_bench
    from orthod.config import load_bench
    from orthod.errors import OrthodError
    from orthod.locks import bench_keys, lock_bench

    try:
        cfg = load_bench(bench_file)
        lock = lock_bench(cfg.name, bench_keys(cfg, bench_file, None))
    except OrthodError as exc:
        err(f"error: {exc}")
        raise typer.Exit(exc.exit_code) from None
    with lock:
        try:
            bench = open_bench(cfg, wire_log=str(wire_log) if wire_log else None)
        except DeviceError as exc:
            err(f"error: {exc}")
            raise typer.Exit(1) from None
        try:
            yield bench
        finally:
            bench.close()
