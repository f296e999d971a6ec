"""Campaigns a person can trust: pre-flight refusal, Ctrl-C, SIGKILL + resume, faults."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from benchfiles import sim_bench

from orthod.campaign.runner import execute
from orthod.config import load_campaign
from orthod.errors import UserInputError
from orthod.store import read_events, read_samples
from sim_backends.devices import build_sim_bench


def _campaign(workdir: Path, **changes) -> Path:
    data = yaml.safe_load((workdir / "campaign-demo.yaml").read_text())
    for key, value in changes.items():
        data[key] = value
    path = workdir / "c.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _bench(workdir: Path, **sim_changes: object) -> None:
    sim_bench(workdir, "bench-sim.yaml", **sim_changes)


def _trajs(workdir: Path) -> list[dict]:
    return yaml.safe_load((workdir / "campaign-demo.yaml").read_text())["trajectories"]


@pytest.mark.parametrize("where", ["travel", "sensor"])
def test_out_of_range_campaign_exits_2_and_moves_nothing(workdir, cli, where):
    trajs = _trajs(workdir)
    if where == "travel":
        trajs[2]["start_mm"] = [25, 25, 45]  # z runs to 52.2 > 50
        expect = "outside travel_mm.z"
    else:
        trajs[1]["step_mm"] = 0.5  # y runs 12 mm through a ±5 mm sensor
        expect = "sensor b predicted at"
    path = _campaign(workdir, trajectories=trajs)
    code, _, err = cli("check", str(path))
    assert code == 2 and expect in err
    assert "trajectory" in err and "point" in err
    loaded = load_campaign(path)
    bench = build_sim_bench("t", loaded.bench.sim)
    with pytest.raises(UserInputError, match="nothing was moved"):
        execute(loaded, output_dir=workdir / "runs", bench=bench)
    assert bench.model.moves == 0
    code, _, err = cli("run", str(path))
    assert code == 2 and expect in err
    assert not (workdir / "runs").exists()


def _start_run(workdir: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "orthod.cli.main", "run", "c.yaml", *extra],
        cwd=workdir,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_rows(workdir: Path, rows: int, proc: subprocess.Popen, timeout: float = 90) -> Path:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        runs = list((workdir / "runs").glob("*")) if (workdir / "runs").exists() else []
        if runs:
            samples = runs[0] / "samples.csv"
            if samples.exists() and samples.read_text().count("\n") >= rows + 1:
                return runs[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    raise AssertionError("run did not progress")


def test_sigint_exits_130_with_stage_stopped_and_points_kept(workdir):
    _bench(workdir, time_scale=0.05)
    _campaign(workdir)
    proc = _start_run(workdir)
    run = _wait_rows(workdir, 10, proc)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "--resume" in err
    samples = read_samples(run / "samples.csv")
    assert 10 <= len(samples) < 75
    assert (run / "samples.csv").read_text().endswith("\n")
    events = read_events(run / "events.jsonl")
    kinds = [e["event"] for e in events]
    assert "stage_stopped" in kinds
    assert events[-1]["event"] == "stop" and events[-1]["status"] == "interrupted"
    assert not (run / "results.json").exists()


def test_sigkill_then_resume_completes_the_run_as_if_never_stopped(workdir, cli):
    _campaign(workdir)
    # the uninterrupted reference, on the virtual clock
    assert cli("run", "c.yaml")[0] == 0
    (ref,) = list((workdir / "runs").iterdir())
    ref.rename(workdir / "reference")
    reference = json.loads((workdir / "reference" / "results.json").read_text())

    _bench(workdir, time_scale=0.05)
    _campaign(workdir)
    proc = _start_run(workdir)
    run = _wait_rows(workdir, random.Random(20261216).randint(3, 60), proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=10)
    kept = len(read_samples(run / "samples.csv"))
    assert kept < 75
    # a torn last line, as a crash mid-write leaves it
    with open(run / "samples.csv", "a") as fh:
        fh.write("z,24,12.5,25.0,25.0,2")
    code, _, _ = cli("analyze", str(run), "--json")
    assert code == 0  # a partial, torn run directory still analyses
    code, _out, err = cli("run", "c.yaml", "--resume", str(run))
    assert code == 0, err
    rows = read_samples(run / "samples.csv")
    assert len(rows) == 75
    assert len({(r.trajectory, r.index) for r in rows}) == 75
    results = json.loads((run / "results.json").read_text())
    for pair, ref_angle in reference["angles"].items():
        a = results["angles"][pair]
        assert abs(a["angle_deg"] - ref_angle["angle_deg"]) < 2 * a["U_deg"]
    assert len(list((workdir / "runs").iterdir())) == 1


def test_resume_refuses_a_different_campaign(workdir, cli):
    _campaign(workdir)
    assert cli("run", "c.yaml")[0] == 0
    (run,) = list((workdir / "runs").iterdir())
    trajs = _trajs(workdir)
    trajs[0]["points"] = 20
    _campaign(workdir, trajectories=trajs)
    code, _, err = cli("run", "c.yaml", "--resume", str(run))
    assert code == 2 and "differs" in err


def test_persistent_sensor_fault_fails_the_run_with_exit_1(workdir, cli):
    _bench(workdir, **{"faults.sensor_out_of_range_after_reads": 100})
    _campaign(workdir)
    code, _, err = cli("run", "c.yaml")
    assert code == 1
    assert "out of range" in err
    (run,) = list((workdir / "runs").iterdir())
    events = read_events(run / "events.jsonl")
    faults = [e for e in events if e["event"] == "fault"]
    assert len(faults) == 3  # first try + 2 retries of the same point
    assert faults[-1]["retrying"] is False
    assert events[-1]["event"] == "stop" and events[-1]["status"] == "failed"
    assert "out of range" in events[-1]["reason"]
    assert any(e["event"] == "stage_stopped" for e in events)
    assert len(read_samples(run / "samples.csv")) == 100 // 8  # every completed point kept


def test_closed_loop_brings_each_point_within_tolerance(workdir):
    _bench(workdir, **{"stage.positioning_sd_mm": 0.004})
    path = _campaign(workdir)
    outcome = execute(load_campaign(path), output_dir=workdir / "runs")
    assert outcome.status == "completed"
    rows = read_samples(outcome.run_dir / "samples.csv")
    err = max(abs(c - e) for r in rows for c, e in zip(r.cmd, r.enc, strict=True))
    # the rulers read to 0.1 µm, so a point within tolerance reads within it
    assert err <= 0.001 + 1e-9
    corrections = [
        e for e in read_events(outcome.run_dir / "events.jsonl") if e["event"] == "correction"
    ]
    assert corrections, "4 µm landing scatter must need corrections"
    assert all(c["attempt"] <= 5 for c in corrections)


def test_pause_holds_between_points_and_resume_continues(workdir):
    import threading

    from orthod.campaign.plan import build_plan
    from orthod.campaign.sequencer import RunControl, Sequencer
    from orthod.store import RunStore

    loaded = load_campaign(_campaign(workdir))
    bench = build_sim_bench("t", loaded.bench.sim)
    store = RunStore.create(workdir / "runs", "pause", {"name": "pause"})
    control = RunControl()

    def progress(p):
        if p.done == 10:
            control.pause()

    seq = Sequencer(
        bench, loaded.campaign, build_plan(loaded.campaign), store, control, progress=progress
    )
    result: list[str] = []
    worker = threading.Thread(target=lambda: result.append(seq.run()))
    worker.start()
    deadline = time.monotonic() + 60
    while not any(e["event"] == "pause" for e in read_events(store.events_path)):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    moves = bench.model.moves
    time.sleep(0.2)
    assert len(read_samples(store.samples_path)) == 10
    assert bench.model.moves == moves, "a paused run must not move the stage"
    control.resume()
    worker.join(10)
    store.close()
    assert result == ["completed"]
    assert len(read_samples(store.samples_path)) == 75
    kinds = [e["event"] for e in read_events(store.events_path)]
    assert kinds.index("pause") < kinds.index("resume")


def test_abort_while_paused_stops_and_keeps_the_points(workdir):
    import threading

    from orthod.campaign.plan import build_plan
    from orthod.campaign.sequencer import RunControl, Sequencer
    from orthod.store import RunStore

    loaded = load_campaign(_campaign(workdir))
    bench = build_sim_bench("t", loaded.bench.sim)
    store = RunStore.create(workdir / "runs", "abort", {"name": "abort"})
    control = RunControl()
    seq = Sequencer(
        bench,
        loaded.campaign,
        build_plan(loaded.campaign),
        store,
        control,
        progress=lambda p: control.pause() if p.done == 30 else None,
    )
    result: list[str] = []
    worker = threading.Thread(target=lambda: result.append(seq.run()))
    worker.start()
    while not control.paused:
        time.sleep(0.005)
    control.abort("operator abort")
    worker.join(10)
    store.close()
    assert result == ["aborted"] and seq.failure == "operator abort"
    assert bench.stage.stopped >= 1
    assert len(read_samples(store.samples_path)) == 30


def test_ctrl_c_stops_a_long_move_at_once(workdir):
    # from the machine zero the first approach is a 41 mm move: 8 s at 300 mm/min
    _bench(workdir, time_scale=1.0, **{"stage.home_mm": [0.0, 0.0, 0.0]})
    _campaign(workdir)
    proc = _start_run(workdir)
    deadline = time.monotonic() + 60
    while not list(workdir.glob("runs/*/events.jsonl")):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.02)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    (run,) = list((workdir / "runs").iterdir())
    events = read_events(run / "events.jsonl")
    assert events[-1]["status"] == "interrupted"
    assert any(e["event"] == "stage_stopped" for e in events)
    assert read_samples(run / "samples.csv") == []  # stopped on the way to the first point


def test_abort_stops_a_long_move_part_way(workdir):
    """What Ctrl-C does (RunControl.abort) halts the stage mid-move, where it is."""
    import threading

    import numpy as np

    from orthod.campaign.plan import build_plan
    from orthod.campaign.sequencer import RunControl, Sequencer
    from orthod.store import RunStore

    # from the machine zero the first approach is a 41 mm move: 8 s at 300 mm/min
    _bench(workdir, time_scale=1.0, **{"stage.home_mm": [0.0, 0.0, 0.0]})
    loaded = load_campaign(_campaign(workdir))
    bench = build_sim_bench("t", loaded.bench.sim)
    model = bench.model
    start = model.actual.copy()
    store = RunStore.create(workdir / "runs", "abort-move", {"name": "abort-move"})
    control = RunControl()
    seq = Sequencer(bench, loaded.campaign, build_plan(loaded.campaign), store, control)
    result: list[str] = []
    worker = threading.Thread(target=lambda: result.append(seq.run()))
    worker.start()
    deadline = time.monotonic() + 60
    while model.moves == 0:  # the move has been commanded
        assert time.monotonic() < deadline and worker.is_alive()
        time.sleep(0.005)
    target = model.commanded.copy()
    control.abort("interrupted by the operator")
    worker.join(60)
    store.close()
    assert result == ["aborted"]
    assert bench.stage.stopped >= 1
    full = float(np.linalg.norm(target - start))
    travelled = float(np.linalg.norm(model.actual - start))
    assert full > 40
    assert travelled < full / 2, "the stage must stop where it is, not finish the move"
    assert model.commanded.tolist() == model.actual.tolist()  # the controller knows where
    assert read_samples(store.samples_path) == []


def test_pause_and_resume_from_the_command_line_by_signal(workdir):
    _bench(workdir, time_scale=0.05)
    _campaign(workdir)
    proc = _start_run(workdir)
    run = _wait_rows(workdir, 5, proc)
    proc.send_signal(signal.SIGTSTP)  # Ctrl-Z: pause between points, never mid-move
    deadline = time.monotonic() + 60
    while not any(e["event"] == "pause" for e in read_events(run / "events.jsonl")):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.01)
    held = len(read_samples(run / "samples.csv"))
    time.sleep(0.5)
    assert len(read_samples(run / "samples.csv")) == held
    proc.send_signal(signal.SIGUSR2)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "pausing after this point" in err and "resuming" in err
    kinds = [e["event"] for e in read_events(run / "events.jsonl")]
    assert kinds.index("pause") < kinds.index("resume")
    assert len(read_samples(run / "samples.csv")) == 75
