"""The real drivers against the wire GRBL as real GRBL 1.1 behaves (issue 9, docs/reference.md §5).

Each test runs the bench the way a user does (``orthod devices``, ``orthod
run``, the daemon's runner on one long-lived bench) against the wire-level
simulators, and asserts protocol facts — bytes sent, states the board was
in, events written — never elapsed time.
"""

from __future__ import annotations

import functools
import json
import math
import signal
import time
from pathlib import Path

import benchfiles
import yaml
from serve_process import orthod_process

from orthod.cli.main import main
from sim_backends.config import SimConfig
from sim_backends.wire.bench import WireBench

ROOT = Path(__file__).resolve().parents[1]
QUIET = {"seed": 5, "stage": {"positioning_sd_mm": 0.0, "backlash_mm": 0.0}}


def sim_of(**stage: object) -> SimConfig:
    data = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())["sim"]
    data["stage"].update(stage)
    return SimConfig.model_validate(data)


def write_bench(tmp_path: Path, wire: WireBench, name: str = "wire-bench.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(wire.bench_dict(), sort_keys=False))
    return path


# The demo campaign (moved by ``shift_mm`` on every axis) on ``bench``, with no
# settle time: demo_campaign(tmp_path, bench, name, shift_mm=, points=, tolerance_mm=)
demo_campaign = functools.partial(
    benchfiles.demo_campaign, points=25, settle_s=0.0, tolerance_mm=0.004
)


def run_dir(tmp_path: Path, name: str) -> Path:
    (run,) = (tmp_path / "runs" / name).iterdir()
    return run


def events_of(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "events.jsonl").read_text().splitlines()]


def wait_for(predicate, what: str, bound_s: float = 20.0) -> None:
    deadline = time.monotonic() + bound_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"never saw {what}")
        time.sleep(0.01)


# -- the step grid and the gentle open -------------------------------------------
def test_devices_move_lands_on_the_step_grid_at_250_steps_per_mm(tmp_path, capsys) -> None:
    sim = sim_of(steps_per_mm=250)
    sim.gauge_block.zero_at_mm = (21.35, 12.25, 7.125)  # the sensors read there too
    with WireBench(sim) as wire:
        bench = write_bench(tmp_path, wire)
        code = main(["devices", "move", str(bench), "--to", "21.35,12.25,7.125", "--json"])
        out, err = capsys.readouterr()
        assert code == 0, err
        doc = json.loads(out)
        assert doc["stage"] == {"x": 21.352, "y": 12.252, "z": 7.124}  # whole 4 µm steps
        assert wire.model.commanded.tolist() == [21.352, 12.252, 7.124]
        assert wire.grbl.resets == 0


def test_devices_read_on_a_board_without_banner_sends_no_reset(tmp_path, capsys) -> None:
    with WireBench(sim_of()) as wire:
        bench = write_bench(tmp_path, wire)
        log = tmp_path / "wire.log"
        main(["devices", "read", str(bench), "--json", "--wire-log", str(log)])
        doc = json.loads(capsys.readouterr().out)
        # where the shipped bench's stage starts (its home): reading moves nothing
        assert doc["stage"] == dict(zip("xyz", map(float, sim_of().stage.home_mm), strict=True))
        assert wire.grbl.resets == 0 and wire.grbl.realtime == []
        tx = [
            ln.split(" TX ")[1]
            for ln in log.read_text().splitlines()
            if " motion " in ln and " TX " in ln
        ]
        assert tx == ["3f", "24 24 0a"]  # '?', '$$' — no 0x18, no $X


def test_a_board_that_resets_on_open_still_works(tmp_path, capsys) -> None:
    from sim_backends.wire.bench import WireOptions

    with WireBench(sim_of(), options=WireOptions(grbl_resets_on_open=True)) as wire:
        bench = write_bench(tmp_path, wire)
        code = main(["devices", "move", str(bench), "--to", "25,24,23", "--json"])
        out, err = capsys.readouterr()
        assert code == 0, err
        assert json.loads(out)["stage"] == {"x": 25.0, "y": 24.0, "z": 23.0}
        assert wire.model.commanded.tolist() == [25.0, 24.0, 23.0]
        assert wire.grbl.resets == 1  # its own reset on open, none of ours


# -- refusals before anything moves ---------------------------------------------------
def test_check_refuses_a_tolerance_finer_than_a_step_and_travel_outside_soft_limits(
    tmp_path, capsys
) -> None:
    bench = {"name": "b", "sim": {**QUIET, "stage": {"steps_per_mm": 250, "soft_limits": True}}}
    campaign = demo_campaign(tmp_path, bench, "refused", tolerance_mm=0.001)
    code = main(["check", str(campaign)])
    err = capsys.readouterr().err
    assert code == 2
    assert "finer than one step of axis x (0.004 mm" in err
    assert "leaves GRBL's soft-limit box {x: [-50, 0], y: [-50, 0], z: [-50, 0]}" in err
    assert "travel_mm {x: [0, 50]" in err
    code = main(["run", str(campaign)])
    assert code == 2
    assert not (tmp_path / "runs" / "refused").exists() or not list(
        (tmp_path / "runs" / "refused").iterdir()
    )


def test_a_feed_above_the_max_rate_warns_naming_both(tmp_path, capsys) -> None:
    bench = {"name": "b", "sim": {**QUIET, "stage": {"feed_mm_min": 1200, "max_rate_mm_min": 500}}}
    campaign = demo_campaign(tmp_path, bench, "warned", tolerance_mm=0.001)
    assert main(["check", str(campaign)]) == 0
    err = capsys.readouterr().err
    assert "feed_mm_min 1200 is above axis x's max rate 500 mm/min ($110)" in err


def test_run_on_hardware_refuses_from_the_controllers_dollar_dollar(tmp_path, capsys) -> None:
    with WireBench(sim_of(steps_per_mm=250)) as wire:
        campaign = demo_campaign(tmp_path, write_bench(tmp_path, wire), "hw", tolerance_mm=0.001)
        code = main(["check", str(campaign)])
        assert code == 2 and "finer than one step of axis x (0.004 mm" in capsys.readouterr().err
        code = main(["run", str(campaign)])
        assert code == 2 and "finer than one step" in capsys.readouterr().err
        assert wire.grbl.moves == 0  # nothing moved
    (stop,) = [e for e in events_of(run_dir(tmp_path, "hw")) if e["event"] == "stop"]
    assert stop["status"] == "failed"


# -- the demo campaign through the real drivers --------------------------------------
def _angles_agree(wire: dict, sim: dict, truth: dict) -> None:
    for pair in ("xy", "xz", "yz"):
        a, b = wire["angles"][pair], sim["angles"][pair]
        assert abs(a["angle_deg"] - b["angle_deg"]) < math.hypot(a["U_deg"], b["U_deg"])
        assert abs(a["angle_deg"] - truth[pair]) < a["U_deg"] + 0.002
    for line in ("x", "y", "z"):
        assert wire["lines"][line]["points"] == sim["lines"][line]["points"]


def test_demo_on_grbls_negative_soft_limit_space_matches_the_in_process_sim(
    tmp_path, capsys, monkeypatch
) -> None:
    """soft_limits: true, travel [-50, 0] (GRBL's machine space), 250 steps/mm."""
    monkeypatch.chdir(tmp_path)
    stage = {
        "steps_per_mm": 250,
        "soft_limits": True,
        "travel_mm": {a: [-50, 0] for a in "xyz"},
    }
    sim = sim_of(**stage)
    sim.gauge_block.zero_at_mm = (-25.0, -25.0, -25.0)
    with WireBench(sim) as wire:
        wire_campaign = demo_campaign(tmp_path, write_bench(tmp_path, wire), "wire", shift_mm=-50)
        assert main(["run", str(wire_campaign)]) == 0, capsys.readouterr().err
        assert any(line.startswith("ALARM") for line in wire.grbl.sent) is False
        assert wire.grbl.values[20] == 1
    sim_bench = {"name": "inproc", "sim": sim.model_dump(mode="json", exclude_none=True)}
    sim_campaign = demo_campaign(tmp_path, sim_bench, "inproc", shift_mm=-50)
    assert main(["run", str(sim_campaign)]) == 0, capsys.readouterr().err
    w = json.loads((run_dir(tmp_path, "wire") / "results.json").read_text())
    s = json.loads((run_dir(tmp_path, "inproc") / "results.json").read_text())
    _angles_agree(w, s, sim.stage.angles_deg.model_dump())


def test_demo_through_simbench_at_250_steps_per_mm_matches_the_in_process_sim(
    tmp_path, capsys, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    data = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())
    data["sim"]["stage"]["steps_per_mm"] = 250
    sim_file = tmp_path / "bench-sim-250.yaml"
    sim_file.write_text(yaml.safe_dump(data))
    out = tmp_path / "simbench-bench.yaml"
    proc = orthod_process("simbench", str(sim_file), "--write-bench", str(out), cwd=tmp_path)
    try:
        wait_for(out.exists, "simbench's bench file")
        assert main(["run", str(demo_campaign(tmp_path, out, "wire"))]) == 0
        assert main(["run", str(demo_campaign(tmp_path, sim_file, "inproc"))]) == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=20)
    w = json.loads((run_dir(tmp_path, "wire") / "results.json").read_text())
    s = json.loads((run_dir(tmp_path, "inproc") / "results.json").read_text())
    _angles_agree(w, s, data["sim"]["stage"]["angles_deg"])
    # every correction moved whole 4 µm steps
    for e in events_of(run_dir(tmp_path, "wire")):
        if e["event"] == "correction":
            assert all(abs(c * 250 - round(c * 250)) < 1e-6 for c in e["command_mm"])


# -- alarms and recovery in one process (the daemon's bench) --------------------------
def _small_campaign(tmp_path: Path, bench: Path, name: str, shift_mm: float = 0.0):
    from orthod.config import load_campaign

    return load_campaign(
        demo_campaign(tmp_path, bench, name, points=4, tolerance_mm=0.001, shift_mm=shift_mm)
    )


def test_alarm_1_mid_run_then_the_next_run_recovers_by_reset_and_homing(tmp_path) -> None:
    from orthod.campaign.bench_access import open_bench
    from orthod.campaign.runner import execute
    from orthod.config import load_bench
    from sim_backends.wire.faults import GrblFaults, WireFaults

    with WireBench(sim_of()) as wire:
        bench_file = write_bench(tmp_path, wire)
        wire.set_faults(WireFaults(grbl=GrblFaults(alarm_at_move=3, alarm_code=1)))
        with open_bench(load_bench(bench_file)) as bench:  # one bench, as the daemon holds it
            first = execute(_small_campaign(tmp_path, bench_file, "first"), bench=bench)
            assert first.status == "failed"
            assert "ALARM:1" in first.reason and "hard limit" in first.reason
            assert "no status report" not in first.reason  # the alarm, not a timeout
            wire.set_faults(WireFaults())
            second = execute(_small_campaign(tmp_path, bench_file, "second"), bench=bench)
            assert second.status == "completed", second.reason
    events = events_of(run_dir(tmp_path, "second"))
    (recovered,) = [e for e in events if e["event"] == "stage_recovered"]
    assert (recovered["alarm"], recovered["action"], recovered["position_lost"]) == (1, "$H", True)
    assert any(e["event"] == "homed" for e in events)
    lost = [e for e in events_of(run_dir(tmp_path, "first")) if e["event"] == "position_lost"]
    assert lost and lost[0]["alarm"] == 1


def test_resuming_a_run_whose_position_was_lost_homes_before_moving(tmp_path) -> None:
    from orthod.campaign.bench_access import open_bench
    from orthod.campaign.runner import execute
    from orthod.config import load_bench
    from sim_backends.wire.faults import GrblFaults, WireFaults

    with WireBench(sim_of()) as wire:
        bench_file = write_bench(tmp_path, wire)
        loaded = _small_campaign(tmp_path, bench_file, "lost")
        # a reset during motion (ALARM:3) ends the first session
        wire.set_faults(WireFaults(grbl=GrblFaults(alarm_at_move=6, alarm_code=3)))
        with open_bench(load_bench(bench_file)) as bench:
            assert execute(loaded, bench=bench).status == "failed"
        wire.set_faults(WireFaults())
        run = run_dir(tmp_path, "lost")
        with open_bench(load_bench(bench_file)) as bench:  # a new process: a new driver
            outcome = execute(loaded, bench=bench, resume_dir=run)
        assert outcome.status == "completed", outcome.reason
    events = events_of(run)
    resumed = events[[e["event"] for e in events].index("resume_run") :]
    kinds = [e["event"] for e in resumed]
    assert "position_lost" in kinds
    assert kinds.index("homed") < kinds.index("trajectory_start")  # homed before any point


def test_alarm_2_then_the_next_run_unlocks_and_keeps_the_position(tmp_path) -> None:
    from orthod.campaign.bench_access import open_bench
    from orthod.campaign.runner import execute
    from orthod.config import load_bench

    stage = {"soft_limits": True, "travel_mm": {a: [-50, 0] for a in "xyz"}}
    sim = sim_of(**stage)
    sim.gauge_block.zero_at_mm = (-25.0, -25.0, -25.0)
    with WireBench(sim) as wire:
        bench_file = write_bench(tmp_path, wire)
        with open_bench(load_bench(bench_file)) as bench:
            bench.stage.connect()
            # GRBL's own box shrinks behind the driver's back ($130=20): x −21.4 is outside
            assert bench.stage.settings.soft_limit_box()["x"] == (-50.0, 0.0)
            wire.grbl.values[130] = 20.0
            first = execute(_small_campaign(tmp_path, bench_file, "first", -50), bench=bench)
            assert first.status == "failed" and "ALARM:2" in first.reason
            wire.grbl.values[130] = 50.0
            second = execute(_small_campaign(tmp_path, bench_file, "second", -50), bench=bench)
            assert second.status == "completed", second.reason
    (recovered,) = [
        e for e in events_of(run_dir(tmp_path, "second")) if e["event"] == "stage_recovered"
    ]
    assert (recovered["alarm"], recovered["action"], recovered["position_lost"]) == (2, "$X", False)
    assert "ok" in wire.grbl.sent  # the late ok came, after the reset, and was ignored


# -- stop ---------------------------------------------------------------------------
def test_stop_during_a_move_resets_only_at_hold_0_and_leaves_no_alarm() -> None:
    import threading

    from orthod.campaign.bench_access import open_bench
    from orthod.config import BenchConfig

    sim = sim_of(accel_mm_s2=20.0)
    sim.time_scale = 1.0
    with WireBench(sim) as wire:
        with open_bench(BenchConfig.model_validate(wire.bench_dict())) as bench:
            stage = bench.stage
            stage.move_to((0.0, 0.0, 0.5))
            mover = threading.Thread(target=lambda: _swallow(stage.move_to, (10.0, 0.0, 0.5)))
            mover.start()
            wait_for(lambda: wire.grbl.position_mm()[0] > 1.0, "the carriage under way")
            stage.stop()
            mover.join(10)
            assert not mover.is_alive()
        states_at = dict((b, s) for b, s in wire.grbl.realtime)
        assert [b for b, _ in wire.grbl.realtime] == [0x21, 0x18]
        assert states_at[0x18] == "Hold:0"  # the reset came only once the hold was complete
        assert not any(line.startswith("ALARM") for line in wire.grbl.sent)
        assert wire.grbl.state_name() == "Idle"
        assert 0.5 < wire.model.commanded[0] < 10.0


def _swallow(fn, *args) -> None:
    from drivers.errors import DeviceError

    try:
        fn(*args)
    except DeviceError:
        pass


def test_sigterm_to_devices_move_stops_the_stage(tmp_path) -> None:
    sim = sim_of(home_mm=[0.0, 0.0, 0.0])  # a 40 mm move from the machine zero
    sim.time_scale = 1.0
    with WireBench(sim) as wire:
        bench = write_bench(tmp_path, wire)
        proc = orthod_process("devices", "move", str(bench), "--to", "40,0,0", cwd=tmp_path)
        wait_for(lambda: wire.grbl.position_mm()[0] > 1.0, "the carriage under way")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 143, err
        assert "stage stopped" in err
        assert wire.grbl.state_name() == "Idle"  # stopped, not still running
        assert [b for b, _ in wire.grbl.realtime] == [0x21, 0x18]
        assert dict(wire.grbl.realtime)[0x18] == "Hold:0"
        assert 0.0 < wire.model.commanded[0] < 40.0


# -- the hardware pre-flight ------------------------------------------------------------
def test_preflight_sensor_out_of_range_is_a_setup_error_naming_each_reading(
    tmp_path, capsys, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    sim = sim_of()
    sim.gauge_block.zero_at_mm = (10.0, 25.0, 25.0)  # sensor a is 11 mm off at the first point
    with WireBench(sim) as wire:
        campaign = demo_campaign(tmp_path, write_bench(tmp_path, wire), "oor", points=4)
        code = main(["run", str(campaign)])
    err = capsys.readouterr().err
    assert code == 2
    assert "sensor a: out of range" in err and "move the sensor along its beam" in err
    assert "sensor b: " in err and "mm (range ±5 mm)" in err
    assert "Traceback" not in err
    events = events_of(run_dir(tmp_path, "oor"))
    assert events[-1]["event"] == "stop" and events[-1]["status"] == "failed"


def test_preflight_device_error_is_exit_1_with_a_stop_event_and_a_report(
    tmp_path, capsys, monkeypatch
) -> None:
    from sim_backends.wire.faults import GrblFaults, WireFaults

    monkeypatch.chdir(tmp_path)
    with WireBench(sim_of()) as wire:
        campaign = demo_campaign(tmp_path, write_bench(tmp_path, wire), "fault", points=4)
        wire.set_faults(WireFaults(grbl=GrblFaults(alarm_at_move=1, alarm_code=1)))
        code = main(["run", str(campaign)])
    err = capsys.readouterr().err
    assert code == 1
    assert "ALARM:1" in err and "Traceback" not in err
    run = run_dir(tmp_path, "fault")
    events = events_of(run)
    assert events[-1]["event"] == "stop" and events[-1]["status"] == "failed"
    assert "pre-flight" in events[-1]["reason"]
    assert (run / "report.html").exists()


def test_ctrl_c_during_the_preflight_move_stops_the_stage_and_exits_130(tmp_path) -> None:
    sim = sim_of(home_mm=[0.0, 0.0, 0.0])  # a long pre-flight move from the machine zero
    sim.time_scale = 1.0
    with WireBench(sim) as wire:
        campaign = demo_campaign(tmp_path, write_bench(tmp_path, wire), "ctrlc", points=4)
        proc = orthod_process("run", str(campaign), cwd=tmp_path)
        wait_for(lambda: wire.grbl.position_mm()[0] > 1.0, "the pre-flight move under way")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, err
        assert "Traceback" not in err
        assert wire.grbl.state_name() == "Idle"
        assert dict(wire.grbl.realtime)[0x18] == "Hold:0"
        assert wire.model.commanded[0] < 21.4  # stopped short of the first point
    events = events_of(run_dir(tmp_path, "ctrlc"))
    assert events[-1]["event"] == "stop" and events[-1]["status"] == "interrupted"
    assert any(e["event"] == "stage_stopped" for e in events)


def test_a_device_error_escaping_a_command_is_exit_1_never_a_traceback(capsys, monkeypatch) -> None:
    from drivers.errors import StageAlarm

    def boom(*args, **kwargs):
        raise StageAlarm(1, "ALARM:1 hard limit", device="stage")

    monkeypatch.setattr("orthod.config.load_campaign", boom)
    code = main(["check", "whatever.yaml"])
    err = capsys.readouterr().err
    assert code == 1 and "ALARM:1 hard limit" in err and "Traceback" not in err


def test_daemon_recovers_from_alarm_1_in_the_same_process(tmp_path) -> None:
    from serve_process import ServeProcess, wait_until

    from sim_backends.wire.faults import GrblFaults, WireFaults

    campaign = yaml.safe_load((ROOT / "configs" / "campaign-demo.yaml").read_text())
    campaign.pop("bench")
    campaign["acquisition"]["settle_s"] = 0.0
    for traj in campaign["trajectories"]:
        traj["points"] = 4
    body = yaml.safe_dump(campaign).encode()
    with WireBench(sim_of()) as wire:
        bench = write_bench(tmp_path, wire)
        with ServeProcess(bench, tmp_path / "runs") as daemon:
            client = daemon.client

            def run_to_end() -> dict:
                code, doc = client.request(
                    "POST", "/v1/runs", body=body, content_type="application/yaml"
                )
                assert code == 202, doc
                rid = doc["id"]
                return wait_until(
                    lambda: (
                        (r := client.get(f"/v1/runs/{rid}")[1])["state"]
                        in ("completed", "failed", "aborted")
                        and r
                    ),
                    timeout_s=120,
                )

            wire.set_faults(WireFaults(grbl=GrblFaults(alarm_at_move=3, alarm_code=1)))
            first = run_to_end()
            assert first["state"] == "failed"
            wire.set_faults(WireFaults())
            second = run_to_end()
            assert second["state"] == "completed", second
            # and a stage move after another alarm (a move's own alarm this time)
            wire.set_faults(WireFaults(grbl=GrblFaults(alarm_at_move=wire.grbl.moves + 1)))
            code, doc = client.post("/v1/stage/move", {"to_mm": [25, 25, 24], "frame": "stage"})
            assert code != 200 and "ALARM:1" in str(doc)
            wire.set_faults(WireFaults())
            code, doc = client.post("/v1/stage/move", {"to_mm": [25, 25, 25], "frame": "stage"})
            assert code == 200, doc
            # ALARM:2: the board's soft-limit box shrinks behind the daemon's back
            # (its $$ was read at connect); GRBL then discards a reset for 500 ms
            saved = dict(wire.grbl.values)
            wire.grbl.values.update({20: 1.0, 130: 0.001, 131: 0.001, 132: 0.001})
            code, doc = client.post("/v1/stage/move", {"to_mm": [25, 25, 24], "frame": "stage"})
            assert code != 200 and "ALARM:2" in str(doc)
            wire.grbl.values.update(saved)
            code, doc = client.post("/v1/stage/move", {"to_mm": [25, 25, 24], "frame": "stage"})
            assert code == 200, doc
            assert wire.grbl.discarded_resets == 0
    events = events_of(tmp_path / "runs" / second["id"])
    (recovered,) = [e for e in events if e["event"] == "stage_recovered"]
    assert (recovered["alarm"], recovered["action"]) == (1, "$H")
    failed = events_of(tmp_path / "runs" / first["id"])
    assert "ALARM:1" in failed[-1]["reason"]
