"""`orthod simbench` as a process: the bench file it writes, the real drivers on it, SIGTERM.

And the demo campaign through the real drivers against simbench gives the
same angles as the in-process sim of the same bench and seed, within the
sim's noise.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from benchfiles import demo_campaign

from orthod.config import load_bench

ROOT = Path(__file__).resolve().parents[1]


def orthod(*args: str, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "orthod.cli.main", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


def start_simbench(bench_sim: Path, out: Path, *extra: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orthod.cli.main",
            "simbench",
            str(bench_sim),
            "--write-bench",
            str(out),
            *extra,
        ],
        cwd=out.parent,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    deadline = time.monotonic() + 15
    while not out.exists():
        if proc.poll() is not None:
            raise AssertionError(f"simbench exited {proc.returncode}: {proc.stderr.read()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("simbench wrote no bench file within 15 s")
        time.sleep(0.02)
    return proc


def stop(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError("simbench did not stop on SIGTERM within 10 s") from None
    return proc.returncode, out, err


def port_of(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


@pytest.fixture
def simbench(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], Path]]:
    out = tmp_path / "wire-bench.yaml"
    proc = start_simbench(ROOT / "configs" / "bench-sim.yaml", out)
    try:
        yield proc, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_simbench_writes_a_bench_of_real_drivers_and_stops_on_sigterm(simbench) -> None:
    proc, out = simbench
    bench = load_bench(out)  # validates as a bench file
    assert bench.sim is None
    assert bench.sensors.driver == "hgc-modbus-ai" and bench.sensors.bus == "rs485"
    assert bench.encoders.driver == "modbus-counter" and bench.encoders.bus == "rs485"
    assert bench.stage.driver == "grbl"
    urls = {name: b.port for name, b in bench.buses.items()}
    assert all(u.startswith("socket://127.0.0.1:") for u in urls.values())
    assert not list(out.parent.glob(".*.tmp"))  # atomic write left no temp file

    # At power-up the stage is at home, [25, 25, 25] in the shipped bench: there the
    # sensors read mid-range (zero_at_mm; 10 µm noise, small tilts) out of the box.
    r = orthod("devices", "read", str(out), "--json", cwd=out.parent)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["encoders"] == {"x": 25.0, "y": 25.0, "z": 25.0}
    assert all(abs(v) < 0.1 for v in doc["sensors"].values()), doc
    # Far from the gauge block every sensor is out of range: exit 1, readings null.
    r = orthod("devices", "move", str(out), "--to", "10,10,10", "--json", cwd=out.parent)
    r = orthod("devices", "read", str(out), "--json", cwd=out.parent)
    assert r.returncode == 1
    doc = json.loads(r.stdout)
    assert doc["sensors"] == {"a": None, "b": None, "c": None}
    assert doc["encoders"] == pytest.approx({"x": 10.0, "y": 10.0, "z": 10.0}, abs=0.005)

    code, stdout, stderr = stop(proc)
    assert code == 0, stderr
    for url in urls.values():
        assert url in stdout
        with pytest.raises(OSError):  # nothing listens any more
            socket.create_connection(("127.0.0.1", port_of(url)), timeout=0.5).close()


def test_simbench_refuses_a_hardware_bench_with_exit_2(tmp_path: Path, simbench) -> None:
    _, out = simbench
    r = orthod("simbench", str(out), "--write-bench", str(tmp_path / "x.yaml"), cwd=tmp_path)
    assert r.returncode == 2
    assert "sim" in r.stderr
    assert not (tmp_path / "x.yaml").exists()


def _results(tmp_path: Path, name: str) -> dict:
    (run,) = (tmp_path / "runs" / name).iterdir()
    return json.loads((run / "results.json").read_text())


def test_demo_campaign_through_real_drivers_matches_the_in_process_sim(
    tmp_path: Path, simbench, monkeypatch: pytest.MonkeyPatch
) -> None:
    from orthod.cli.main import main

    proc, out = simbench
    # simbench runs the bench's time_scale 0 on the wall clock at an infinite
    # rate: the simulated vibration is over before the next request, so the
    # demo's 0.2 s settle would only cost wall time (15 s) there. The
    # in-process run is the demo as shipped (its virtual clock settles for free).
    wire_campaign = demo_campaign(tmp_path, out, "wire", settle_s=0.0)
    sim_campaign = demo_campaign(tmp_path, ROOT / "configs" / "bench-sim.yaml", "inproc")
    monkeypatch.chdir(tmp_path)
    t0 = time.monotonic()
    assert main(["run", str(wire_campaign)]) == 0
    wire_s = time.monotonic() - t0
    assert main(["run", str(sim_campaign)]) == 0
    assert stop(proc)[0] == 0

    wire, sim = _results(tmp_path, "wire"), _results(tmp_path, "inproc")
    truth = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())["sim"]["stage"]
    for pair in ("xy", "xz", "yz"):
        a, b = wire["angles"][pair], sim["angles"][pair]
        # Same physics, independent noise draws: agree within their combined uncertainty.
        assert abs(a["angle_deg"] - b["angle_deg"]) < 3 * math.hypot(a["u_deg"], b["u_deg"])
        assert abs(a["angle_deg"] - truth["angles_deg"][pair]) < 3 * a["u_deg"]
        # a pair near the threshold may be undecided in one draw; never contradicted
        assert a["verdict"] == b["verdict"] or "undecided" in (a["verdict"], b["verdict"])
        assert a["u_deg"] == pytest.approx(b["u_deg"], rel=0.5)
    for line in ("x", "y", "z"):
        assert wire["lines"][line]["points"] == sim["lines"][line]["points"] == 25
    assert wire_s < 30
    # the hardware path predicted the sensor ranges from a first reading
    (wire_run,) = (tmp_path / "runs" / "wire").iterdir()
    events = [json.loads(x) for x in (wire_run / "events.jsonl").read_text().splitlines()]
    (pre,) = [e for e in events if e["event"] == "preflight_reading"]
    assert all(abs(r) < 5 for r in pre["readings_mm"])


def test_lossy_rs485_campaign_completes_with_every_retry_logged_and_no_wrong_sample(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """5 % dropped and 1 % corrupted replies on both modules, retries 4 (issue 4)."""
    import csv

    from orthod.cli.main import main
    from sim_backends.config import SimConfig
    from sim_backends.wire.bench import WireBench, WireOptions

    sim_data = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())["sim"]
    # Noise-free sensors: every one of a point's 8 reads is then identical, so a
    # single wrong value anywhere would show as a non-zero standard deviation.
    sim_data["sensors"]["noise_sd_mm"] = 0.0
    lossy = {"drop_probability": 0.05, "corrupt_probability": 0.01}
    sim_data["wire_faults"] = {"sensors": lossy, "encoders": lossy}
    options = WireOptions(retries=4, timeout_s=0.05)
    with WireBench(SimConfig.model_validate(sim_data), name="lossy", options=options) as wire:
        bench = tmp_path / "lossy-bench.yaml"
        bench.write_text(yaml.safe_dump(wire.bench_dict(), sort_keys=False))
        campaign = demo_campaign(tmp_path, bench, "lossy", settle_s=0.0)
        monkeypatch.chdir(tmp_path)
        assert main(["run", str(campaign)]) == 0
        stats = dict(wire.rs485.stats)
    (run,) = (tmp_path / "runs" / "lossy").iterdir()
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines()]
    assert events[-1]["event"] == "stop" and events[-1]["status"] == "completed"
    retries = [e for e in events if e["event"] == "retry"]
    corrupted = stats.get("corrupted.sensors", 0) + stats.get("corrupted.encoders", 0)
    dropped = stats.get("dropped.sensors", 0) + stats.get("dropped.encoders", 0)
    assert dropped >= 20 and corrupted >= 1
    # Every injected fault is one retry in events.jsonl. A loaded machine can
    # add a genuine timeout, and the late reply it leaves behind can garble
    # the next read once: retried the same way, and allowed for here.
    frames = sum(r["error"] == "FrameError" for r in retries)
    timeouts = sum(r["error"] == "DeviceTimeout" for r in retries)
    assert corrupted <= frames <= corrupted + 2, (stats, retries)
    assert dropped <= timeouts <= dropped + 3, (stats, retries)
    assert len(retries) == frames + timeouts
    rows = list(csv.DictReader((run / "samples.csv").open()))
    assert len(rows) == 75
    assert all(r["n"] == "8" for r in rows)
    # (the mean of 8 equal doubles can leave 1e-15 of rounding in the sd)
    assert all(float(r[k]) < 1e-9 for r in rows for k in ("u_sd_mm", "v_sd_mm", "w_sd_mm"))
    results = json.loads((run / "results.json").read_text())
    truth = sim_data["stage"]["angles_deg"]
    for pair in ("xy", "xz", "yz"):
        assert abs(results["angles"][pair]["angle_deg"] - truth[pair]) < 0.01
