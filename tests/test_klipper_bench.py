"""A Klipper machine through Moonraker, the real driver against the emulator (issue 21).

Each test serves a simulated bench with ``sim.stage.controller: klipper``
(:class:`sim_backends.wire.bench.WireBench`, what ``orthod simbench`` runs)
and drives it with orthod's commands through the real ``klipper`` driver.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from benchfiles import demo_campaign

from sim_backends.config import SimConfig
from sim_backends.wire.bench import WireBench
from sim_backends.wire.faults import KlipperFaults

ROOT = Path(__file__).resolve().parents[1]
MOTION = ("G0", "G1", "G28")


def _sim(**stage: Any) -> dict[str, Any]:
    data = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())["sim"]
    data["stage"]["controller"] = "klipper"
    data["stage"].update(stage)
    return data


def _serve(tmp_path: Path, sim: dict[str, Any], *, travel: bool = True) -> tuple[WireBench, Path]:
    wire = WireBench(SimConfig.model_validate(sim), name="klipper").start()
    bench = wire.bench_dict()
    if not travel:
        del bench["stage"]["travel_mm"]  # then it is Klipper's axis_minimum/axis_maximum
    path = tmp_path / "klipper-bench.yaml"
    path.write_text(yaml.safe_dump(bench, sort_keys=False))
    return wire, path


@pytest.fixture
def klipper(tmp_path: Path) -> Iterator[tuple[WireBench, Path]]:
    wire, path = _serve(tmp_path, _sim(), travel=False)
    try:
        yield wire, path
    finally:
        wire.stop()


def _motion_scripts(wire: WireBench) -> list[str]:
    assert wire.klipper is not None
    return [s for s in wire.klipper.host_state.scripts if s.split()[0] in MOTION]


def test_simbench_bench_file_names_the_klipper_driver(klipper) -> None:
    wire, path = klipper
    bench = yaml.safe_load(path.read_text())
    assert bench["stage"]["driver"] == "klipper"
    assert bench["stage"]["url"] == wire.klipper.url
    assert bench["stage"]["url"].startswith("http://127.0.0.1:")
    assert "motion" not in bench["buses"]  # Moonraker is its own transport


def test_devices_read_sends_no_motion_gcode(klipper, cli) -> None:
    wire, path = klipper
    code, out, err = cli("devices", "read", str(path), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["stage"] == pytest.approx({"x": 25.0, "y": 25.0, "z": 25.0})
    assert doc["encoders"] == pytest.approx({"x": 25.0, "y": 25.0, "z": 25.0})
    assert wire.klipper.host_state.scripts == []  # status queries only


def test_devices_move_returns_once_the_motion_has_ended(tmp_path: Path, cli) -> None:
    wire, path = _serve(tmp_path, _sim(), travel=True)
    try:
        code, out, err = cli("devices", "move", str(path), "--to", "27,24,25.5", "--json")
        assert code == 0, err
        host = wire.klipper.host_state
        assert not host.busy()  # nothing queued any more when the command returned
        assert host.scripts[-1] == "M400"  # the last word: wait for the motion to end
        assert np.allclose(wire.model.commanded, [27, 24, 25.5], atol=1e-3)
        assert json.loads(out)["encoders"] == pytest.approx(
            {"x": 27.0, "y": 24.0, "z": 25.5}, abs=0.01
        )
    finally:
        wire.stop()


def test_a_target_beyond_axis_maximum_is_refused_before_motion(klipper, cli) -> None:
    wire, path = klipper
    code, _, err = cli("devices", "move", str(path), "--to", "51,25,25")
    assert code == 2
    assert "x=51.0000" in err and "[0, 50]" in err
    assert _motion_scripts(wire) == []


def test_a_shutdown_raised_by_the_machine_is_exit_1_naming_it(klipper, cli) -> None:
    wire, path = klipper
    wire.klipper.faults = KlipperFaults(shutdown_at_move=1)
    code, _, err = cli("devices", "move", str(path), "--to", "40,25,25")
    assert code == 1
    assert "MCU 'mcu' shutdown: Timer too close" in err
    assert "FIRMWARE_RESTART" in err
    assert ("POST", "/printer/emergency_stop") not in wire.klipper.requests  # not orthod's


def test_sigterm_stops_the_move_without_an_emergency_stop(tmp_path: Path) -> None:
    # real time: 25 mm at the demo's 300 mm/min is five seconds of motion
    wire, path = _serve(tmp_path, _sim() | {"time_scale": 1.0})
    try:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "orthod.cli.main",
                "devices",
                "move",
                str(path),
                "--to",
                "0,25,25",
            ],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        host = wire.klipper.host_state
        deadline = time.monotonic() + 20
        while not _motion_scripts(wire) and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 128 + signal.SIGTERM, err
        assert "stopped" in err
        assert not host.busy()  # at rest when the command exited
        assert ("POST", "/printer/emergency_stop") not in wire.klipper.requests
        assert host.state == "ready"  # no shutdown: the position is kept
        x = float(wire.model.commanded[0])
        assert 2.0 < x < 24.0  # stopped on the way, neither at the start nor at the target
        assert float(host.live_position()[0]) == pytest.approx(x, abs=1e-3)
    finally:
        wire.stop()


# -- measure -> apply -> verify ------------------------------------------------------------
def _run_dir(tmp_path: Path, name: str) -> Path:
    (run,) = (tmp_path / "runs" / name).iterdir()
    return run


def _results(tmp_path: Path, name: str) -> dict[str, Any]:
    return json.loads((_run_dir(tmp_path, name) / "results.json").read_text())


def test_the_demo_through_the_klipper_driver_agrees_with_the_in_process_sim(
    tmp_path: Path, cli, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    wire, bench = _serve(tmp_path, _sim())
    try:
        code, _, err = cli("run", str(demo_campaign(tmp_path, bench, "wire", settle_s=0.0)))
        assert code == 0, err
    finally:
        wire.stop()
    inproc = demo_campaign(tmp_path, ROOT / "configs" / "bench-sim.yaml", "inproc")
    assert cli("run", str(inproc))[0] == 0
    wire_res, sim_res = _results(tmp_path, "wire"), _results(tmp_path, "inproc")
    for pair in ("xy", "xz", "yz"):
        a, b = wire_res["angles"][pair], sim_res["angles"][pair]
        assert abs(a["angle_deg"] - b["angle_deg"]) < max(a["U_deg"], b["U_deg"]), pair
    for line in ("x", "y", "z"):
        assert wire_res["lines"][line]["points"] == 25


def test_measure_apply_verify_on_a_klipper_bench(
    tmp_path: Path, cli, monkeypatch: pytest.MonkeyPatch
) -> None:
    from orthod.machine.transform import load_compensation

    monkeypatch.chdir(tmp_path)
    wire, bench = _serve(tmp_path, _sim())
    runs = tmp_path / "runs" / "measure"

    def campaign(name: str) -> Path:
        # the planner's campaign for this bench (`orthod plan`: U ≈ T/4), so that the
        # verification can decide orthogonal; settle 0 as the wire sim settles at once
        doc = yaml.safe_load((ROOT / "configs" / "campaign-decide.yaml").read_text())
        doc.update(name=name, bench=str(bench), output={"dir": str(runs)})
        doc["acquisition"]["settle_s"] = 0.0
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
        return path

    try:
        host = wire.klipper.host_state
        # 1. measure the raw machine
        code, _, err = cli("run", str(campaign("measure")))
        assert code == 0, err
        (run,) = runs.iterdir()

        # 2. apply: the factors in force are the run's M12/M22, M13/M33, M23/M33, to 1e-9
        code, out, err = cli("apply", str(run), str(bench), "--json")
        assert code == 0, err
        doc = json.loads(out)
        m = load_compensation(run).axes
        expected = {"xy": m[0, 1] / m[1, 1], "xz": m[0, 2] / m[2, 2], "yz": m[1, 2] / m[2, 2]}
        for pair in ("xy", "xz", "yz"):
            assert host.skew[pair] == pytest.approx(expected[pair], abs=1e-9)
            assert doc["in_force"][pair] == pytest.approx(expected[pair], abs=1e-9)
        assert doc["controller"] == "klipper" and doc["saved"] is False
        assert doc["profile"] == "orthod_" + run.name.replace(".", "_").replace("-", "_")
        assert doc["before"] is None
        assert host.profile_name == doc["profile"]

        # 3. a plain run with the skew in force is refused, naming it and the way out
        code, _, err = cli("run", str(campaign("again")))
        assert code == 2
        assert "skew correction in force" in err and "SET_SKEW CLEAR=1" in err
        assert f"{expected['xy']:+.9f}" in err
        assert list(runs.iterdir()) == [run]  # no run directory left behind

        # 4. the verification run through the firmware's correction
        code, _, err = cli("run", str(campaign("verify")), "--compensation", "firmware")
        assert code == 0, err
        (verify,) = (p for p in runs.iterdir() if p != run)
        res = json.loads((verify / "results.json").read_text())
        applied = res["compensation_applied"]
        assert applied["firmware"] == pytest.approx(expected, abs=1e-9)
        assert applied["run"] == run.name and applied["profile"] == doc["profile"]
        for pair in ("xy", "xz", "yz"):
            a = res["angles"][pair]
            assert abs(a["angle_deg"] - 90.0) < 2 * a["U_deg"], (pair, a)
            assert a["verdict"] == "orthogonal", (pair, a)
        measured = json.loads((run / "results.json").read_text())
        assert all(measured["angles"][p]["verdict"] == "non-orthogonal" for p in expected)
        report = (verify / "report.html").read_text()
        assert "through the firmware" in report and f"{expected['xy']:+.9f}" in report
        # the firmware got the orthogonal-frame targets as G-code: the first point's
        first = yaml.safe_load((verify / "campaign.yaml").read_text())["trajectories"][0]
        sent = [s for s in host.scripts if s.startswith("G1 ")]
        assert any(
            all(f"{ax}{v:.6f}" in line for ax, v in zip("XYZ", first["start_mm"], strict=True))
            for line in sent
        )
    finally:
        wire.stop()


def test_apply_on_a_grbl_bench_points_to_compensate(tmp_path: Path, cli) -> None:
    grbl = _sim()
    grbl["stage"]["controller"] = "grbl"
    wire = WireBench(SimConfig.model_validate(grbl), name="grbl").start()
    try:
        bench = tmp_path / "grbl-bench.yaml"
        bench.write_text(yaml.safe_dump(wire.bench_dict(), sort_keys=False))
        run = _fixture_run(tmp_path, cli)
        code, out, err = cli("apply", str(run), str(bench))
        assert code == 2, err
        assert "cannot hold a skew correction" in err
        assert f"orthod compensate {run}" in err
        assert out == ""
        assert not (run / "applied_to_controller.json").exists()
    finally:
        wire.stop()


def _fixture_run(tmp_path: Path, cli: Any) -> Path:
    """A run directory with a compensation: a short demo on the in-process sim."""
    campaign = demo_campaign(tmp_path, ROOT / "configs" / "bench-sim.yaml", "fixture", points=5)
    assert cli("run", str(campaign))[0] == 0
    return _run_dir(tmp_path, "fixture")


def test_daemon_applies_a_runs_compensation_with_its_token(
    tmp_path: Path, workdir: Path, cli, serve
) -> None:
    import shutil

    import httpx

    from orthod.machine.transform import load_compensation

    run = _fixture_run(tmp_path, cli)
    (workdir / "d-runs").mkdir()
    shutil.copytree(run, workdir / "d-runs" / run.name)
    wire, bench = _serve(workdir, _sim())
    try:
        d = serve(bench.name, token="t0k3n")
        with httpx.Client(base_url=d.url, timeout=30) as c:
            body = {"run": run.name}
            assert c.post("/v1/stage/compensation", json=body).status_code == 401
            auth = {"Authorization": "Bearer t0k3n"}
            r = c.post("/v1/stage/compensation", json=body, headers=auth)
            assert r.status_code == 200, r.text
            doc = r.json()
            f = load_compensation(run).factors()
            assert doc["in_force"] == pytest.approx(f.as_dict(), abs=1e-9)
            assert doc["before"] is None and doc["saved"] is False
            assert wire.klipper.host_state.skew == pytest.approx(f.as_dict(), abs=1e-9)
            # again: what was in force before is now the same correction
            again = c.post("/v1/stage/compensation", json=body, headers=auth).json()
            assert again["before"] == pytest.approx(f.as_dict(), abs=1e-9)
            r = c.post("/v1/stage/compensation", json={"run": "nope"}, headers=auth)
            assert r.status_code == 422

            # the verification run through the firmware's correction, submitted to the
            # daemon as `orthod run --compensation firmware` runs it
            submission = _small_campaign("verify") | {"compensation": "firmware"}
            r = c.post("/v1/runs", json=submission, headers=auth)
            assert r.status_code == 202, r.text
            verify = r.json()["id"]
            state = _wait_ended(c, verify, auth)
            assert state == "completed", c.get(f"/v1/runs/{verify}", headers=auth).text
            res = c.get(f"/v1/runs/{verify}/results", headers=auth).json()
            assert res["compensation_applied"]["firmware"] == pytest.approx(f.as_dict(), abs=1e-9)
            assert res["compensation_applied"]["run"] == run.name
    finally:
        wire.stop()


def _small_campaign(name: str) -> dict[str, Any]:
    """The demo campaign cut to 3 points a line and 2 samples a point, settle 0 (the
    wire sim settles at once): what it tests is the route, not the numbers."""
    doc: dict[str, Any] = yaml.safe_load((ROOT / "configs" / "campaign-demo.yaml").read_text())
    doc["name"] = name
    del doc["bench"]  # the daemon's own bench
    for traj in doc["trajectories"]:
        traj["points"] = 3
    doc["acquisition"]["settle_s"] = 0.0
    doc["acquisition"]["samples_per_point"] = 2
    return doc


def _wait_ended(c: Any, run_id: str, headers: dict[str, str], timeout_s: float = 120.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = str(c.get(f"/v1/runs/{run_id}", headers=headers).json()["state"])
        if state in ("completed", "failed", "aborted"):
            return state
        time.sleep(0.1)
    raise AssertionError(f"run {run_id} did not end within {timeout_s} s")


def test_daemon_on_a_bench_that_cannot_hold_it_answers_422(
    tmp_path: Path, workdir: Path, cli, serve
) -> None:
    import shutil

    import httpx

    run = _fixture_run(tmp_path, cli)
    (workdir / "d-runs").mkdir()
    shutil.copytree(run, workdir / "d-runs" / run.name)
    d = serve("bench-sim.yaml")
    with httpx.Client(base_url=d.url, timeout=30) as c:
        r = c.post("/v1/stage/compensation", json={"run": run.name})
        assert r.status_code == 422
        assert "orthod compensate" in r.json()["detail"]
        # nor can a verification run go through a correction the controller lacks
        submission = _small_campaign("verify") | {"compensation": "firmware"}
        r = c.post("/v1/runs", json=submission)
        assert r.status_code == 422, r.text
        assert "no skew correction in force" in r.json()["detail"]
        assert c.get("/v1/status").json()["state"] == "idle"
