"""``orthod devices watch BENCH.yaml``: live readings in the terminal, refreshed in place.

The same document as ``orthod devices read`` (and the operator's page),
read at ``--hz`` (default 5, at most 20) and drawn with rich: each sensor
against its range with the mid-range target and an out-of-range state that
stands out, the encoders, the stage position. Until Ctrl-C, which exits 130
and sends nothing to the stage (watching never unlocks, moves or stops it);
``--count N`` stops after N readings (exit 0). A failed reading is shown and
retried after a second; a bad bench file exits 2, a bench that cannot be
opened exits 1.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from drivers.base import Bench
from drivers.errors import DeviceError
from orthod.campaign.bench_access import read_bench
from orthod.campaign.live import SensorRange

MAX_HZ = 20.0
#: after a failed reading, wait this long before the next one (s)
FAULT_BACKOFF_S = 1.0
GAUGE_WIDTH = 25
STYLES = {
    "centred": "bold green",
    "in-range": "bold",
    "near-limit": "bold yellow",
    "out-of-range": "bold white on red",
}


def gauge(r: SensorRange, value: float | None) -> str:
    """A text gauge: the range as a bar, ``|`` the target, ``●`` the reading (rich markup)."""
    cells = ["─"] * GAUGE_WIDTH
    mid = GAUGE_WIDTH // 2
    cells[mid] = "[green]|[/green]"
    if value is not None:
        frac = (value - r.min_mm) / (r.max_mm - r.min_mm)
        i = round(min(max(frac, 0.0), 1.0) * (GAUGE_WIDTH - 1))
        cells[i] = "[bold]●[/bold]"
    return f"{r.min_mm:+.1f}[" + "".join(cells) + f"]{r.max_mm:+.1f}"


def render(
    doc: dict[str, Any] | None,
    problems: list[str],
    ranges: dict[str, SensorRange],
    *,
    bench_name: str,
    count: int,
    rate_hz: float | None,
    fault: str = "",
) -> Any:
    """The screen for one reading (a rich renderable)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    rate = f"{rate_hz:.1f} readings/s" if rate_hz else "…"
    head = Text.from_markup(
        f"[bold]orthod devices watch[/bold] — bench {bench_name!r} — reading {count}, {rate} "
        "— Ctrl-C to stop (the stage is not touched)"
    )
    parts: list[Any] = [head]
    if doc is None:
        parts.append(Text("waiting for the first reading…"))
    if doc is not None and "sensors" in doc:
        t = Table(title="sensors (mm; target = mid-range)", title_justify="left", expand=False)
        for col in ("sensor", "reading", "state", "range"):
            t.add_column(col, no_wrap=True)
        for name, value in doc["sensors"].items():
            r = ranges.get(name)
            state = r.state(value) if r is not None else ("out-of-range" if value is None else "")
            shown = "—" if value is None else f"{value:+.4f}"
            t.add_row(
                f"sensor {name}",
                Text(shown, style=STYLES.get(state, "")),
                Text(
                    "OUT OF RANGE" if state == "out-of-range" else state,
                    style=STYLES.get(state, ""),
                ),
                Text.from_markup(gauge(r, value)) if r is not None else "",
            )
        parts.append(t)
    if doc is not None and ("encoders" in doc or "stage" in doc):
        t = Table(title="encoders and stage (mm, machine coordinates)", title_justify="left")
        t.add_column("")
        for axis in ("x", "y", "z"):
            t.add_column(axis, justify="right")
        for section, label in (("encoders", "encoders"), ("stage", "stage (MPos)")):
            if section in doc:
                t.add_row(label, *(f"{doc[section][a]:+.4f}" for a in ("x", "y", "z")))
        parts.append(t)
    for p in problems:
        parts.append(Text(p, style="bold red"))
    if fault:
        parts.append(Text(f"reading failed: {fault} (retrying)", style="bold red"))
    return Group(*parts)


def watch(
    bench: Bench, bench_name: str, ranges: dict[str, SensorRange], hz: float, count: int
) -> None:
    """Read and redraw until Ctrl-C (KeyboardInterrupt propagates) or ``count`` readings."""
    from rich.console import Console
    from rich.live import Live

    period = 1.0 / hz
    console = Console()
    n = 0
    arrivals: list[float] = []
    with Live(
        render(None, [], ranges, bench_name=bench_name, count=0, rate_hz=None),
        console=console,
        refresh_per_second=max(hz, 4),
        transient=False,
    ) as live:
        while count <= 0 or n < count:
            t0 = time.monotonic()
            try:
                doc, problems = read_bench(bench)
            except DeviceError as exc:
                live.update(
                    render(
                        None,
                        [],
                        ranges,
                        bench_name=bench_name,
                        count=n,
                        rate_hz=None,
                        fault=str(exc),
                    )
                )
                time.sleep(FAULT_BACKOFF_S)
                continue
            n += 1
            arrivals = [t for t in arrivals if t0 - t < 3.0] + [t0]
            rate = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if len(arrivals) > 1 else None
            live.update(
                render(doc, problems, ranges, bench_name=bench_name, count=n, rate_hz=rate),
                refresh=True,
            )
            if count > 0 and n >= count:
                break
            time.sleep(max(0.0, period - (time.monotonic() - t0)))
    console.line()


def watch_command(bench_file: Path, hz: float, count: int, wire_log: Path | None) -> int:
    """``orthod devices watch``; the exit code."""

    from orthod.campaign.live import sensor_ranges
    from orthod.cli.bench_session import err as _err
    from orthod.cli.bench_session import open_locked as _open

    if not (0 < hz <= MAX_HZ):
        _err(f"error: --hz {hz:g}: expected a rate above 0 and at most {MAX_HZ:g} readings/s")
        return 2
    if count < 0:
        _err(f"error: --count {count}: expected 0 (until Ctrl-C) or more")
        return 2
    from orthod.config import load_bench
    from orthod.errors import OrthodError

    try:
        cfg = load_bench(bench_file)
    except OrthodError as exc:
        _err(f"error: {exc}")
        return exc.exit_code
    with _open(bench_file, wire_log) as bench:
        try:
            watch(bench, cfg.name, sensor_ranges(cfg), hz, count)
        except KeyboardInterrupt:
            # Nothing is sent to the stage: watching never moved it, so nothing to stop.
            _err("stopped watching (the stage was not touched)")
            return 130
    return 0
