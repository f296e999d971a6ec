"""A Zaber bench end to end: the simulated bench with ``sim.stage.controller: zaber`` served on
loopback, and orthod's own commands through the real Zaber driver (issue 20, Done when).

- ``devices read`` works; an off-grid ``devices move`` lands on the nearest microsteps;
- a move past ``limit.max`` is refused before it is sent (exit 2, naming axis and limit);
- SIGTERM during a move sends ``stop``, not ``estop``; the devices end idle where they stopped;
- a stall mid-move is exit 1 naming the axis;
- the demo campaign through the Zaber driver agrees with the in-process simulation within U;
- ``orthod simbench`` serves it and writes the bench file.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from benchfiles import demo_campaign

from sim_backends.config import SimConfig
from sim_backends.wire.bench import WireBench, WireOptions
from sim_backends.wire.zaber import ZaberEmulator

ROOT = Path(__file__).resolve().parents[1]
SIM_BENCH = ROOT / "configs" / "bench-sim.yaml"


def zaber_sim(**stage: Any) -> dict[str, Any]:
    sim = yaml.safe_load(SIM_BENCH.read_text())["sim"]
    sim["stage"]["controller"] = "zaber"
    sim["stage"].update(stage)
    return sim


@pytest.fixture
def served(tmp_path: Path) -> Iterator[Any]:
    """``served(time_scale=…, faults=…, layout=…)`` → (WireBench, bench file, emulator)."""
    started: list[WireBench] = []

    def start(
        *, time_scale: float = 0.0, faults: dict[str, Any] | None = None, layout: str = "chain"
    ) -> tuple[WireBench, Path, ZaberEmulator]:
        sim = zaber_sim()
        sim["time_scale"] = time_scale
        if faults:
            sim["wire_faults"] = {"zaber": faults}
        wire = WireBench(
            SimConfig.model_validate(sim), name="zaber", options=WireOptions(zaber_layout=layout)
        ).start()
        started.append(wire)
        path = tmp_path / f"zaber-bench-{len(started)}.yaml"
        path.write_text(yaml.safe_dump(wire.bench_dict(), sort_keys=False))
        emu = wire.stage_server
        assert isinstance(emu, ZaberEmulator)
        return wire, path, emu

    yield start
    for wire in started:
        wire.stop()


def test_the_bench_file_names_the_zaber_driver_and_every_axis(served) -> None:
    _, path, emu = served(layout="controller")
    stage = yaml.safe_load(path.read_text())["stage"]
    assert stage["driver"] == "zaber" and stage["bus"] == "zaber"
    assert stage["axes"] == {
        a: {"device": 1, "axis": i + 1, "microstep_mm": 0.001} for i, a in enumerate("xyz")
    }
    assert emu.layout == "controller"


def test_devices_read_then_an_off_grid_move_lands_on_the_nearest_microsteps(served, cli) -> None:
    _, path, emu = served()
    code, out, err = cli("devices", "read", str(path), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["stage"] == pytest.approx({"x": 25.0, "y": 25.0, "z": 25.0})
    assert set(doc["sensors"]) == {"a", "b", "c"} and set(doc["encoders"]) == {"x", "y", "z"}
    assert not any("move" in r or "home" in r for r in emu.received)  # reading moves nothing

    # within the HG-C1030s' ±5 mm, so that the readings after the move are in range
    code, out, err = cli("devices", "move", str(path), "--to", "24.0004,25.0006,26.4996", "--json")
    assert code == 0, err
    assert json.loads(out)["stage"] == pytest.approx({"x": 24.0, "y": 25.001, "z": 26.5})
    assert emu.positions_usteps() == [24000, 25001, 26500]
    assert {r.split()[-1] for r in emu.received if " move abs " in r} == {"24000", "25001", "26500"}


def test_a_move_past_limit_max_is_refused_before_it_is_sent(served, cli) -> None:
    _, path, emu = served()
    code, _, err = cli("devices", "move", str(path), "--to", "10,10,50.002")
    assert code == 2
    assert "z=50.002 mm is beyond limit.max of axis z (device 3 axis 1)" in err
    assert "nothing was sent" in err
    assert not any("move" in r for r in emu.received)


def test_a_stall_mid_move_is_exit_1_naming_the_axis(served, cli) -> None:
    _, path, emu = served(time_scale=0.05, faults={"stall_at_move": 1})
    code, _, err = cli("devices", "move", str(path), "--to", "5,25,25")
    assert code == 1
    assert "axis x (device 1 axis 1): FS (stalled and stopped)" in err
    assert "Traceback" not in err
    assert not emu.busy() and "FS" in emu.axes[0].warnings
    assert not any("estop" in r for r in emu.received)


def test_sigterm_during_a_move_sends_stop_not_estop_and_the_devices_keep_their_place(
    served, tmp_path: Path
) -> None:
    _, path, emu = served(time_scale=1.0)  # real time: 20 mm at 1000 mm/min takes 1.2 s
    proc = subprocess.Popen(
        [sys.executable, "-m", "orthod.cli.main", "devices", "move", str(path), "--to", "5,25,25"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    deadline = time.monotonic() + 20
    while not emu.busy():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the move never started"
        time.sleep(0.005)
    time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 143, err
    assert "stage stopped" in err
    stops = [r for r in emu.received if r.endswith(" stop")]
    assert len(stops) == 3 and not any("estop" in r for r in emu.received)
    assert not emu.busy()
    x = emu.positions_usteps()[0]
    assert 5000 < x < 25000  # stopped part-way: decelerated, position kept
    assert emu.axes[0].warnings == {"NI"}  # interrupted, nothing worse


def _results(tmp_path: Path, name: str) -> dict[str, Any]:
    (run,) = (tmp_path / "runs" / name).iterdir()
    return json.loads((run / "results.json").read_text())


def test_demo_campaign_through_the_zaber_driver_agrees_with_the_in_process_sim(
    served, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import orthod.cli.main as cli_main
    from orthod.cli.main import main

    # the figures of two reports are a third of this test's time and not what it tests
    monkeypatch.setattr(cli_main, "_build_report", lambda run_dir: None)
    _, path, emu = served()
    wire_campaign = demo_campaign(tmp_path, path, "zaber", settle_s=0.0)
    sim_campaign = demo_campaign(tmp_path, SIM_BENCH, "inproc")
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(wire_campaign)]) == 0
    assert main(["run", str(sim_campaign)]) == 0
    wire, sim = _results(tmp_path, "zaber"), _results(tmp_path, "inproc")
    truth = yaml.safe_load(SIM_BENCH.read_text())["sim"]["stage"]["angles_deg"]
    for pair in ("xy", "xz", "yz"):
        a, b = wire["angles"][pair], sim["angles"][pair]
        # same physics, independent noise draws: within their combined expanded uncertainty
        assert abs(a["angle_deg"] - b["angle_deg"]) < math.hypot(a["U_deg"], b["U_deg"])
        assert abs(a["angle_deg"] - truth[pair]) < a["U_deg"]
        assert a["u_deg"] == pytest.approx(b["u_deg"], rel=0.5)
    for line in ("x", "y", "z"):
        assert wire["lines"][line]["points"] == 25
    assert not any("estop" in r for r in emu.received)


def test_orthod_simbench_serves_the_zaber_controller(tmp_path: Path) -> None:
    bench_sim = tmp_path / "bench-zaber-sim.yaml"
    data = yaml.safe_load(SIM_BENCH.read_text())
    data["sim"]["stage"]["controller"] = "zaber"
    bench_sim.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "wire.yaml"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orthod.cli.main",
            "simbench",
            str(bench_sim),
            "--write-bench",
            str(out),
        ],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        deadline = time.monotonic() + 20
        while not out.exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert yaml.safe_load(out.read_text())["stage"]["driver"] == "zaber"
        read = subprocess.run(
            [sys.executable, "-m", "orthod.cli.main", "devices", "read", str(out), "--json"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            env=env,
            timeout=30,
        )
        assert read.returncode == 0, read.stderr
        assert json.loads(read.stdout)["stage"] == pytest.approx({"x": 25.0, "y": 25.0, "z": 25.0})
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=10)
    assert proc.returncode == 0


def test_check_reads_the_devices_limits_and_refuses_a_tolerance_finer_than_a_microstep(
    served, cli, tmp_path: Path
) -> None:
    _, path, emu = served()
    fine = demo_campaign(tmp_path, path, "fine", tolerance_mm=0.0005)
    code, _, err = cli("check", str(fine))
    assert code == 2
    assert "finer than one step of axis x (0.001 mm" in err
    assert "the connected Zaber devices' limit.min/limit.max, maxspeed and accel" in err
    ok = demo_campaign(tmp_path, path, "ok")
    code, _, err = cli("check", str(ok))
    assert code == 0, err
    assert not any("move" in r or "home" in r for r in emu.received)  # check moves nothing
    # the simulated bench itself states the same limits for its physical stage
    sim_bench = tmp_path / "zaber-sim.yaml"
    data = yaml.safe_load(SIM_BENCH.read_text())
    data["sim"]["stage"]["controller"] = "zaber"
    sim_bench.write_text(yaml.safe_dump(data, sort_keys=False))
    code, _, err = cli(
        "check", str(demo_campaign(tmp_path, sim_bench, "fine-sim", tolerance_mm=0.0005))
    )
    assert code == 2 and "finer than one step of axis x (0.001 mm" in err


def test_the_daemon_reads_moves_runs_and_aborts_through_the_zaber_driver(
    served, serve, workdir: Path
) -> None:
    import httpx
    from serve_process import wait_until

    final = ("completed", "failed", "aborted")
    campaign = yaml.safe_load((ROOT / "configs" / "campaign-demo.yaml").read_text())
    campaign.pop("bench")
    campaign["acquisition"]["settle_s"] = 0.0
    for traj in campaign["trajectories"]:
        traj["points"] = 5
    body = yaml.safe_dump(campaign).encode()
    yaml_type = {"Content-Type": "application/yaml"}

    _, path, emu = served()
    d = serve(path)
    c = httpx.Client(base_url=d.url, timeout=30)
    reading = c.get("/v1/readings").json()
    assert reading["stage"] == pytest.approx({"x": 25.0, "y": 25.0, "z": 25.0})
    r = c.post("/v1/stage/move", json={"to_mm": [24.0004, 25.0, 25.5], "frame": "stage"})
    assert r.status_code == 200, r.text
    assert emu.positions_usteps() == [24000, 25000, 25500]
    rid = c.post("/v1/runs", content=body, headers=yaml_type).json()["id"]
    rec = wait_until(lambda: (x := c.get(f"/v1/runs/{rid}").json())["state"] in final and x, 60)
    assert rec["state"] == "completed" and rec["progress"] == {"done": 15, "total": 15}
    d.stop()

    # in real time, so that the abort comes while the stage moves: it is `stop`
    _, slow_path, slow = served(time_scale=1.0)
    d = serve(slow_path, runs="slow-runs")
    c = httpx.Client(base_url=d.url, timeout=30)
    rid = c.post("/v1/runs", content=body, headers=yaml_type).json()["id"]
    wait_until(lambda: slow.busy(), 30)
    assert c.post(f"/v1/runs/{rid}/abort").status_code == 200
    rec = wait_until(lambda: (x := c.get(f"/v1/runs/{rid}").json())["state"] in final and x, 30)
    assert rec["state"] == "aborted"
    assert not slow.busy()
    assert any(r.endswith(" stop") for r in slow.received)
    assert not any("estop" in r for r in slow.received)


def test_the_shipped_zaber_bench_loads_and_opens_a_zaber_stage_on_its_bus() -> None:
    from drivers.zaber.config import ZaberConfig
    from orthod.config import BenchConfig, load_bench

    cfg = load_bench(ROOT / "configs" / "bench-hardware-zaber.yaml")
    assert isinstance(cfg.stage, ZaberConfig)
    assert {a: (c.device, c.axis) for a, c in cfg.stage.axes.items()} == {
        "x": (1, 1),
        "y": (2, 1),
        "z": (3, 1),
    }
    assert cfg.stage.axes["x"].microstep_mm == pytest.approx(0.000047625)
    assert cfg.stage.bus == "zaber" and cfg.buses["zaber"].baudrate == 115200
    bad = yaml.safe_load((ROOT / "configs" / "bench-hardware-zaber.yaml").read_text())
    bad["stage"]["axes"]["z"] = {"device": 1, "axis": 1, "microstep_mm": 0.001}
    with pytest.raises(Exception, match="x and z are both device 1 axis 1"):
        BenchConfig.model_validate(bad)


def test_a_bench_without_travel_mm_takes_the_devices_limits_as_its_box(
    served, cli, tmp_path: Path
) -> None:
    _, path, emu = served()
    data = yaml.safe_load(path.read_text())
    del data["stage"]["travel_mm"]
    bare = tmp_path / "zaber-no-travel.yaml"
    bare.write_text(yaml.safe_dump(data, sort_keys=False))
    code, out, err = cli("devices", "move", str(bare), "--to", "24,25,26", "--json")
    assert code == 0, err
    assert json.loads(out)["stage"] == pytest.approx({"x": 24.0, "y": 25.0, "z": 26.0})
    # past the device's limit.max (50 mm of the simulated stage): refused before it is sent
    sent = len(emu.received)
    code, _, err = cli("devices", "move", str(bare), "--to", "10,10,50.002")
    assert code == 2
    assert "limit.max of axis z" in err
    assert not any(" move " in r for r in emu.received[sent:])
    code, _, err = cli("check", str(demo_campaign(tmp_path, bare, "no-travel")))
    assert code == 0, err
