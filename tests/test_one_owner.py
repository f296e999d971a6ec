"""One owner per line, per run directory and per bench.

A serial port is opened exclusively (a second opener is told at once who
to blame); a run directory is locked while a run or resume writes it; a
bench is locked by whichever `orthod run` or `orthod serve` drives it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from serve_process import orthod_process, wait_until

from drivers.bus import Bus
from drivers.errors import PortBusy


@pytest.fixture
def pty_port() -> str:
    """The slave side of a pseudo-terminal: a real tty device file, like /dev/ttyUSB0."""
    master, slave = os.openpty()
    name = os.ttyname(slave)
    yield name
    os.close(slave)
    os.close(master)


def test_a_serial_port_has_one_owner_and_the_second_is_told_it_is_busy(pty_port):
    first = Bus("rs485", pty_port, timeout_s=0.05)
    first.open()
    try:
        second = Bus("rs485", pty_port, timeout_s=0.05)
        with pytest.raises(PortBusy) as info:
            second.open()
        msg = str(info.value)
        assert f"port {pty_port} busy (held by another process)" in msg
        assert "bus 'rs485'" in msg
        assert not second.is_open
    finally:
        first.close()
    # once the owner lets go the port opens again
    again = Bus("rs485", pty_port, timeout_s=0.05)
    again.open()
    assert again.is_open
    again.close()


def test_a_busy_port_fails_devices_read_with_exit_1_and_no_traceback(pty_port, workdir, cli):
    bench = workdir / "bench-pty.yaml"
    bench.write_text(
        f"""name: pty-bench
buses:
  rs485: {{port: {pty_port}, timeout_s: 0.05, retries: 0}}
  motion: {{port: {pty_port}, timeout_s: 0.05}}
sensors:
  driver: hgc-modbus-ai
  bus: rs485
  channels:
    a: {{channel: 0, model: HG-C1030}}
    b: {{channel: 1, model: HG-C1030}}
    c: {{channel: 2, model: HG-C1030}}
stage: {{driver: grbl, bus: motion, travel_mm: {{x: [0, 50], y: [0, 50], z: [0, 50]}}}}
"""
    )
    holder = Bus("other", pty_port)
    holder.open()
    try:
        code, _, err = cli("devices", "read", str(bench))
    finally:
        holder.close()
    assert code == 1, err
    assert "busy (held by another process)" in err
    assert "Traceback" not in err


# -- run directories -----------------------------------------------------------------
HOLD = """
import sys, time
from pathlib import Path
from orthod.locks import lock_run_dir
lock = lock_run_dir(Path(sys.argv[1]))
print("held", flush=True)
time.sleep(60)
"""


def _interrupted_run(workdir: Path, cli) -> Path:
    """A demo run cut after 20 points (its samples are what a resume must not touch)."""
    code, _, err = cli("run", "campaign-demo.yaml")
    assert code == 0, err
    (run_dir,) = (workdir / "runs").iterdir()
    samples = run_dir / "samples.csv"
    lines = samples.read_text().splitlines(keepends=True)
    samples.write_text("".join(lines[:21]))
    (run_dir / "results.json").unlink()
    return run_dir


def test_a_second_writer_of_a_run_directory_is_refused_naming_the_holder(workdir, cli):
    run_dir = _interrupted_run(workdir, cli)
    before = (run_dir / "samples.csv").read_bytes()
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(run_dir)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        code, _, err = cli("run", "campaign-demo.yaml", "--resume", str(run_dir))
    finally:
        holder.kill()
        holder.wait()
    assert code == 2
    assert f"being written by pid {holder.pid}" in err and str(run_dir) in err
    assert "Traceback" not in err
    assert (run_dir / "samples.csv").read_bytes() == before  # not truncated, not appended
    # once the holder is gone (however it died), the resume goes through
    code, _, err = cli("run", "campaign-demo.yaml", "--resume", str(run_dir))
    assert code == 0, err
    assert len((run_dir / "samples.csv").read_text().splitlines()) == 76


# -- benches ---------------------------------------------------------------------------
def test_orthod_run_is_refused_on_the_bench_a_daemon_owns(workdir, cli):
    from orthod.daemon.server import RunningDaemon, ServeOptions

    d = RunningDaemon(
        ServeOptions(bench_file=workdir / "bench-sim.yaml", port=0, runs_dir=workdir / "d-runs")
    )
    try:
        code, _, err = cli("run", "campaign-demo.yaml")
    finally:
        d.stop()
    assert code == 1
    assert f"bench 'bench-sim' is in use by pid {os.getpid()}" in err
    assert "Traceback" not in err
    assert d.daemon.bench.model.moves == 0
    assert not list(workdir.glob("runs/*"))  # refused before anything was written
    code, _, err = cli("run", "campaign-demo.yaml")  # the daemon gone, the bench is free
    assert code == 0, err


def test_devices_commands_are_refused_on_the_bench_a_daemon_owns(workdir, cli, serve):
    d = serve()
    for args in (("read",), ("move", "--to", "25,25,25"), ("home",), ("watch", "--count", "1")):
        code, out, err = cli("devices", args[0], "bench-sim.yaml", *args[1:])
        assert code == 1, (args, err)
        assert f"bench 'bench-sim' is in use by pid {os.getpid()}" in err
        assert "Traceback" not in err and out == ""
    assert d.daemon.bench.model.moves == 0
    d.stop()
    code, _, err = cli("devices", "read", "bench-sim.yaml")  # the daemon gone: free
    assert code == 0, err


def test_on_a_wire_bench_a_second_run_and_a_daemon_are_refused_while_a_run_holds_it(
    workdir: Path,
):
    bench_sim = yaml.safe_load((workdir / "bench-sim.yaml").read_text())
    bench_sim["sim"]["time_scale"] = 1  # real time: the first run lasts
    (workdir / "bench-rt.yaml").write_text(yaml.safe_dump(bench_sim))
    wire = workdir / "wire-bench.yaml"
    sim = orthod_process("simbench", "bench-rt.yaml", "--write-bench", str(wire), cwd=workdir)
    first = None
    try:
        wait_until(lambda: wire.exists() or sim.poll() is not None, 20, what="simbench")
        assert sim.poll() is None, sim.communicate()
        campaign = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
        campaign["bench"] = "wire-bench.yaml"
        (workdir / "campaign-wire.yaml").write_text(yaml.safe_dump(campaign))
        first = orthod_process("run", "campaign-wire.yaml", cwd=workdir)

        def started() -> bool:
            events = list((workdir / "runs").glob("*/events.jsonl"))
            return first.poll() is not None or (bool(events) and '"start"' in events[0].read_text())

        wait_until(started, 30, what="the first run to own the bench")
        second = subprocess.run(
            [sys.executable, "-m", "orthod.cli.main", "run", "campaign-wire.yaml"],
            cwd=workdir,
            capture_output=True,
            text=True,
            timeout=60,
        )
        serve = subprocess.run(
            [sys.executable, "-m", "orthod.cli.main", "serve", "wire-bench.yaml", "--port", "0"],
            cwd=workdir,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert first.poll() is None  # the first run went on undisturbed
    finally:
        for proc in (first, sim):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert len(list(workdir.glob("runs/*"))) == 1  # the refused run left no directory
    for refused in (second, serve):
        assert refused.returncode == 1, refused.stderr
        assert f"is in use by pid {first.pid}" in refused.stderr
        assert "Traceback" not in refused.stderr
