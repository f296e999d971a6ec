"""A bench as it really is: the ADC module's conversion period, drift, two passes.

Issue 10 (acquisition side). Every run here is on the virtual clock; the
numbers asserted follow from the simulated physics (noise 10 µm, a 0.1 s
conversion period, drift in µm/min).
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.analog import preset_scale, raw_to_volts
from drivers.bus import Bus
from drivers.hgc import AiChannel, HgcModbusAi
from orthod.campaign.check import check_campaign
from orthod.campaign.runner import execute
from orthod.config import load_campaign
from orthod.store import SAMPLES_HEADER, read_events, read_samples
from sim_backends.bench import BenchModel
from sim_backends.config import SimConfig
from sim_backends.devices import SimClock, build_sim_bench
from sim_backends.wire.modbus import AnalogInputModule, ModbusLineServer

NOISE_MM = 0.01  # the shipped simulated bench's sensor noise (1 σ)


def _edit(path: Path, **changes: object) -> None:
    """Set dotted keys (``sim.sensors.sample_period_s``) of a YAML file."""
    data = yaml.safe_load(path.read_text())
    for dotted, value in changes.items():
        node = data
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def _run(workdir: Path, campaign: str = "campaign-demo.yaml") -> Path:
    outcome = execute(load_campaign(workdir / campaign), output_dir=workdir / "runs")
    assert outcome.status == "completed"
    return outcome.run_dir


def _pooled_sd(rows) -> np.ndarray:
    """sd of single reads pooled over every point (per sensor), mm."""
    sd = np.array([r.s_sd for r in rows])
    return np.sqrt((sd**2).mean(axis=0))


# -- conversion period -----------------------------------------------------------
def test_reads_spaced_by_the_period_are_independent_conversions(workdir: Path) -> None:
    _edit(workdir / "bench-sim.yaml", **{"sim.sensors.sample_period_s": 0.1})
    loaded = load_campaign(workdir / "campaign-demo.yaml")
    assert loaded.bench.sample_period_s == 0.1  # the bench side follows the physics
    bench = build_sim_bench("t", loaded.bench.sim, work_centre_mm=(25.0, 25.0, 25.0))
    times: list[float] = []
    read = bench.sensors.read

    def timed_read() -> dict[str, float]:
        times.append(bench.clock.now())
        return read()

    bench.sensors.read = timed_read  # type: ignore[method-assign]
    outcome = execute(loaded, output_dir=workdir / "runs", bench=bench)
    assert outcome.status == "completed"
    per_point = np.array(times).reshape(75, 8)
    # 8 reads, one conversion period (+5 %) apart: ≥ 0.7 s of bench time per point
    spans = per_point[:, -1] - per_point[:, 0]
    assert spans.min() >= 0.7
    assert spans.max() == pytest.approx(7 * 0.105, abs=1e-9)
    rows = read_samples(outcome.run_dir / "samples.csv")
    # 75 points × 7 dof per sensor: the pooled sd of one read is the noise within
    # ± 12 % (4 σ of its sampling error), as 8 independent conversions give it
    assert np.all(np.abs(_pooled_sd(rows) / NOISE_MM - 1) < 0.12)
    assert bench.model.conversions == 75 * 8
    # and the means average 8 of them: a line's rms distance from its fit is that
    # of σ/√8 in the two directions across it, less its 4 fitted of 2 × 25 dof
    results = json.loads((outcome.run_dir / "results.json").read_text())
    rms = np.array([line["rms_residual_mm"] for line in results["lines"].values()])
    expected = NOISE_MM / np.sqrt(8) * np.sqrt(2 * 46 / 50)
    assert np.all(np.abs(rms / expected - 1) < 0.2)


def test_back_to_back_reads_return_the_same_conversion(workdir: Path, cli) -> None:
    # the bench file forces reads back to back on a module converting at 10 Hz
    _edit(
        workdir / "bench-sim.yaml",
        **{"sim.sensors.sample_period_s": 0.1, "sensors": {"sample_period_s": 0}},
    )
    code, _, err = cli("check", "campaign-demo.yaml")
    assert code == 0
    assert "warning: the 8 reads of a point take 0.016 s, within 1 conversion(s)" in err
    rows = read_samples(_run(workdir) / "samples.csv")
    assert len(rows) == 75 and all(r.n == 8 for r in rows)
    # the 8 reads span 14 ms of a 100 ms conversion: 86 % of points read one
    # conversion 8 times (sd exactly 0); the rest straddle two
    repeated = sum(r.s_sd == (0.0, 0.0, 0.0) for r in rows) / len(rows)
    assert repeated >= 0.7
    assert np.all(_pooled_sd(rows) < 0.5 * NOISE_MM)


def test_a_period_of_zero_makes_every_read_a_conversion(workdir: Path) -> None:
    rows = read_samples(_run(workdir) / "samples.csv")  # the shipped bench: period 0
    assert np.all(np.abs(_pooled_sd(rows) / NOISE_MM - 1) < 0.12)


def test_a_conversion_sees_the_stage_where_it_stood_when_taken() -> None:
    cfg = SimConfig.model_validate(
        {
            "sensors": {"noise_sd_mm": 0.0, "sample_period_s": 0.5},
            "stage": {"positioning_sd_mm": 0, "backlash_mm": 0, "straightness_um": 0},
        }
    )
    clock = SimClock()
    model = BenchModel(cfg, clock)
    model.move((25.0, 25.0, 25.0))
    clock.sleep(1.0)  # conversion 2 at t = 1.0 s
    before = model.raw_to_mm(model.read_raw())
    model.move((25.2, 25.0, 25.0))
    clock.sleep(0.3)  # still conversion 2: the module holds it
    assert model.raw_to_mm(model.read_raw()) == before
    clock.sleep(0.2)  # conversion 3, taken after the move
    after = model.raw_to_mm(model.read_raw())
    assert after["a"] - before["a"] == pytest.approx(0.2, abs=2e-3)
    assert model.conversions == 2


# -- drift -----------------------------------------------------------------------
def test_each_sensor_drifts_linearly_in_bench_time() -> None:
    cfg = SimConfig.model_validate(
        {
            "sensors": {"noise_sd_mm": 0.0, "drift_mm_per_min": {"a": 0.001, "c": -0.002}},
            "stage": {"positioning_sd_mm": 0, "backlash_mm": 0, "straightness_um": 0},
        }
    )
    bench = build_sim_bench("t", cfg)
    bench.stage.move_to((25.0, 25.0, 25.0))
    bench.clock.sleep(1.0)  # past the vibration after the move
    r0 = bench.sensors.read()
    bench.clock.sleep(600.0)  # ten minutes
    r1 = bench.sensors.read()
    step = bench.sensor_resolution_mm
    assert r1["a"] - r0["a"] == pytest.approx(0.010, abs=2 * step)
    assert r1["b"] - r0["b"] == pytest.approx(0.0, abs=2 * step)
    assert r1["c"] - r0["c"] == pytest.approx(-0.020, abs=2 * step)


def test_drift_is_a_number_or_one_per_sensor() -> None:
    assert SimConfig().sensors.drift_rates_mm_per_min == (0.0, 0.0, 0.0)
    one = SimConfig.model_validate({"sensors": {"drift_mm_per_min": 0.001}})
    assert one.sensors.drift_rates_mm_per_min == (0.001, 0.001, 0.001)
    with pytest.raises(ValueError, match="finite"):
        SimConfig.model_validate({"sensors": {"drift_mm_per_min": float("inf")}})
    with pytest.raises(ValueError):
        SimConfig.model_validate({"sensors": {"drift_mm_per_min": {"d": 0.001}}})


# -- noise across a resume -------------------------------------------------------
def _truncate(run: Path, rows: int) -> None:
    """Leave ``rows`` rows in samples.csv, as a SIGKILL after that row leaves it."""
    lines = (run / "samples.csv").read_text().splitlines(keepends=True)
    (run / "samples.csv").write_text("".join(lines[: rows + 1]))
    (run / "results.json").unlink()


def test_a_resumed_simulated_run_draws_fresh_noise(workdir: Path, cli) -> None:
    run = _run(workdir)
    first = read_samples(run / "samples.csv")
    _truncate(run, 50)  # x and y done, z to come
    assert cli("run", "campaign-demo.yaml", "--resume", str(run))[0] == 0
    rows = read_samples(run / "samples.csv")
    assert len(rows) == 75
    z0 = next(r for r in rows if r.key == ("z", 0, 0))
    x0 = next(r for r in rows if r.key == ("x", 0, 0))
    assert z0.s_sd[0] != x0.s_sd[0]  # the case: they were equal
    # no resumed point repeats the noise of any point before the resume
    before = {r.s_sd for r in rows[:50]}
    assert not any(r.s_sd in before for r in rows[50:])
    assert not any(r.s_sd == f.s_sd for r, f in zip(rows[50:], first[50:], strict=True))
    # time_s goes on from the run's, monotonic across the resume
    times = [r.time_s for r in rows]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert times[50] > first[49].time_s


def test_the_same_seed_gives_identical_files(workdir: Path) -> None:
    _edit(
        workdir / "bench-sim.yaml",
        **{"sim.sensors.sample_period_s": 0.1, "sim.sensors.drift_mm_per_min": 0.001},
    )
    a = (_run(workdir) / "samples.csv").read_bytes()
    b = (_run(workdir) / "samples.csv").read_bytes()
    assert a == b


# -- check -----------------------------------------------------------------------
def test_check_times_the_reads_at_the_module_period(workdir: Path) -> None:
    loaded = load_campaign(workdir / "campaign-demo.yaml")
    back_to_back = check_campaign(loaded.campaign, loaded.bench).duration_s
    _edit(workdir / "bench-sim.yaml", **{"sim.sensors.sample_period_s": 0.1})
    loaded = load_campaign(workdir / "campaign-demo.yaml")
    plan = check_campaign(loaded.campaign, loaded.bench)
    # 75 points × 7 gaps, each one period + 5 % instead of one 2 ms read
    assert plan.duration_s - back_to_back == pytest.approx(75 * 7 * (0.105 - 0.002))
    assert plan.warnings == []
    run = _run(workdir)
    last = read_samples(run / "samples.csv")[-1].time_s
    assert last == pytest.approx(plan.duration_s, rel=0.05)


def test_check_warns_when_the_period_makes_reads_pointless(workdir: Path, cli) -> None:
    _edit(workdir / "bench-sim.yaml", **{"sim.sensors.sample_period_s": 0.5})
    _edit(workdir / "campaign-demo.yaml", **{"acquisition.settle_s": 0.2})
    code, _, err = cli("check", "campaign-demo.yaml")
    assert code == 0
    assert "warning: acquisition.settle_s 0.2 s is shorter than one conversion" in err
    # a hardware bench that does not say its module's period reads back to back
    hw = yaml.safe_load((workdir / "bench-hardware-example.yaml").read_text())
    hw["sensors"].pop("sample_period_s", None)
    (workdir / "hw.yaml").write_text(yaml.safe_dump(hw))
    _edit(workdir / "campaign-demo.yaml", bench="hw.yaml")
    code, _, err = cli("check", "campaign-demo.yaml")
    assert "sensors.sample_period_s is 0: the 8 reads of a point are taken back to back" in err
    hw["sensors"]["sample_period_s"] = 0.1
    (workdir / "hw.yaml").write_text(yaml.safe_dump(hw))
    code, _, err = cli("check", "campaign-demo.yaml")
    assert "sample_period_s" not in err and "conversion" not in err


def test_a_sample_period_alone_is_no_real_sensors_section(workdir: Path, cli) -> None:
    hw = yaml.safe_load((workdir / "bench-hardware-example.yaml").read_text())
    hw["sensors"] = {"sample_period_s": 0.1}
    (workdir / "hw.yaml").write_text(yaml.safe_dump(hw))
    _edit(workdir / "campaign-demo.yaml", bench="hw.yaml")
    code, _, err = cli("check", "campaign-demo.yaml")
    assert code == 2 and "belongs to a simulated bench" in err
    _edit(workdir / "bench-sim.yaml", **{"sensors": {"sample_period_s": -1}})
    _edit(workdir / "campaign-demo.yaml", bench="bench-sim.yaml")
    code, _, err = cli("check", "campaign-demo.yaml")
    assert code == 2 and "sensors.sample_period_s" in err


# -- two passes ------------------------------------------------------------------
def _two_pass(workdir: Path, **acq: object) -> None:
    _edit(workdir / "campaign-demo.yaml", **{"acquisition.passes": 2})
    for key, value in acq.items():
        _edit(workdir / "campaign-demo.yaml", **{f"acquisition.{key}": value})


def test_two_passes_go_out_and_back_each_approached_from_its_own_side(workdir: Path) -> None:
    # open loop (a tolerance wider than the backlash) and no scatter: the rulers
    # show from which side each point was approached, ±backlash/2
    _edit(
        workdir / "bench-sim.yaml",
        **{"sim.stage.backlash_mm": 0.004, "sim.stage.positioning_sd_mm": 0.0},
    )
    _two_pass(workdir, position_tolerance_mm=0.01)
    run = _run(workdir)
    assert (run / "samples.csv").read_text().splitlines()[0] == SAMPLES_HEADER
    rows = read_samples(run / "samples.csv")
    assert len(rows) == 150 and len({r.key for r in rows}) == 150
    for name, axis in (("x", 0), ("y", 1), ("z", 2)):
        out = [r for r in rows if r.trajectory == name and r.pass_ == 0]
        back = [r for r in rows if r.trajectory == name and r.pass_ == 1]
        assert [r.index for r in out] == list(range(25))
        assert [r.index for r in back] == list(range(24, -1, -1))
        # out: travelling +, the carriage lags 2 µm behind; back: 2 µm ahead
        assert all(r.enc[axis] - r.cmd[axis] == pytest.approx(-0.002, abs=2e-4) for r in out)
        assert all(r.enc[axis] - r.cmd[axis] == pytest.approx(+0.002, abs=2e-4) for r in back)
    events = read_events(run / "events.jsonl")
    starts = [(e["trajectory"], e["pass"]) for e in events if e["event"] == "trajectory_start"]
    assert starts == [("x", 0), ("x", 1), ("y", 0), ("y", 1), ("z", 0), ("z", 1)]
    results = json.loads((run / "results.json").read_text())
    assert results["method"]["drift"]["passes"] == 2
    for line in results["lines"].values():
        assert line["points"] == 50
        # reversal_mm is back − out at the same target (ISO 230-2): open loop, the
        # block stands the 4 µm of backlash further along the travel on the way back
        assert line["reversal_mm"] == pytest.approx(0.004, abs=3 * line["reversal_u_mm"] + 2e-4)


def test_two_passes_cancel_a_linear_drift_that_biases_one_pass(workdir: Path) -> None:
    quiet = {
        "sim.sensors.noise_sd_mm": 0.0,
        "sim.stage.positioning_sd_mm": 0.0,
        "sim.stage.straightness_um": 0.0,
        "sim.sensors.drift_mm_per_min": {"a": 0.001, "b": -0.001, "c": 0.001},
        "sim.sensors.sample_period_s": 0.1,
    }
    _edit(workdir / "bench-sim.yaml", **quiet)
    truth = {"xy": 89.85, "xz": 90.12, "yz": 89.93}
    one = json.loads((_run(workdir) / "results.json").read_text())["angles"]
    _two_pass(workdir)
    two = json.loads((_run(workdir) / "results.json").read_text())["angles"]
    bias1 = {p: one[p]["angle_deg"] - t for p, t in truth.items()}
    bias2 = {p: two[p]["angle_deg"] - t for p, t in truth.items()}
    # ≈ 25 s per line, 1 µm/min, 7.2 mm: (0.42 µm / 7.2 mm) rad ≈ 0.003° per sensor
    assert max(abs(b) for b in bias1.values()) > 0.003
    # what remains is within one of the ADC's 0.3 µm steps over the 7.2 mm line
    # (0.0024°), with no noise to dither them: where the codes fall depends on the
    # points' exact times (the moves' acceleration), not on the drift
    assert max(abs(b) for b in bias2.values()) < 0.0024


def _rows(samples: Path) -> int:
    return samples.read_text().count("\n") - 1


def _wait_rows(run_root: Path, rows: int, proc: subprocess.Popen, timeout: float = 60) -> Path:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        runs = list(run_root.glob("*")) if run_root.exists() else []
        samples = runs[0] / "samples.csv" if runs else None
        if samples is not None and samples.exists() and _rows(samples) >= rows:
            return runs[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    raise AssertionError("run did not progress")


def test_demo_with_two_passes_resumes_after_a_kill_in_a_return_pass(workdir: Path, cli) -> None:
    _two_pass(workdir)
    _edit(workdir / "bench-sim.yaml", **{"sim.time_scale": 0.02})
    proc = subprocess.Popen(
        [sys.executable, "-m", "orthod.cli.main", "run", "campaign-demo.yaml"],
        cwd=workdir,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        run = _wait_rows(workdir / "runs", 33, proc)  # x's return pass: rows 26–50
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    kept = read_samples(run / "samples.csv")
    assert 33 <= len(kept) < 50 and kept[-1].pass_ == 1 and kept[-1].trajectory == "x"
    code, _, err = cli("run", "campaign-demo.yaml", "--resume", str(run))
    assert code == 0, err
    rows = read_samples(run / "samples.csv")
    assert len(rows) == 150 and len({r.key for r in rows}) == 150
    assert rows[: len(kept)] == kept
    # the return pass goes on where it stopped, in reverse order
    back = [r.index for r in rows if r.trajectory == "x" and r.pass_ == 1]
    assert back == list(range(24, -1, -1))
    times = [r.time_s for r in rows]
    assert all(b > a for a, b in itertools.pairwise(times))
    results = json.loads((run / "results.json").read_text())
    truth = {"xy": 89.85, "xz": 90.12, "yz": 89.93}
    for pair, angle in truth.items():
        a = results["angles"][pair]
        assert abs(a["angle_deg"] - angle) < 1.5 * a["U_deg"]
    # and it reports each sensor's drift and each line's reversal
    assert set(results["drift"]) == {"a", "b", "c"}
    assert all("reversal_mm" in line for line in results["lines"].values())


def test_resume_in_a_return_pass_approaches_from_beyond_the_last_point(workdir: Path, cli) -> None:
    _edit(
        workdir / "bench-sim.yaml",
        **{"sim.stage.backlash_mm": 0.004, "sim.stage.positioning_sd_mm": 0.0},
    )
    _two_pass(workdir, position_tolerance_mm=0.01)
    run = _run(workdir)
    _truncate(run, 30)  # x out, and x back to index 20
    assert cli("run", "campaign-demo.yaml", "--resume", str(run))[0] == 0
    rows = read_samples(run / "samples.csv")
    resumed = rows[30]
    assert resumed.key == ("x", 19, 1)
    assert resumed.enc[0] - resumed.cmd[0] == pytest.approx(+0.002, abs=2e-4)


def test_samples_without_the_pass_column_still_analyse(workdir: Path, cli) -> None:
    run = _run(workdir)
    code, out, _ = cli("analyze", str(run), "--json")
    assert code == 0
    now = json.loads(out)
    lines = (run / "samples.csv").read_text().splitlines()
    assert lines[0].endswith(",n,pass")
    old = [line.rsplit(",", 1)[0] for line in lines]  # as written before the column
    (run / "samples.csv").write_text("\n".join(old) + "\n")
    rows = read_samples(run / "samples.csv")
    assert len(rows) == 75 and all(r.pass_ == 0 for r in rows)
    code, out, _ = cli("analyze", str(run), "--json")
    assert code == 0
    assert json.loads(out)["angles"] == now["angles"]


def test_a_bad_pass_value_names_the_file_and_line(workdir: Path, cli) -> None:
    run = _run(workdir)
    lines = (run / "samples.csv").read_text().splitlines()
    lines[3] = lines[3].rsplit(",", 1)[0] + ",2"
    (run / "samples.csv").write_text("\n".join(lines) + "\n")
    code, _, err = cli("analyze", str(run))
    assert code == 2 and "samples.csv:4" in err and "pass 2" in err


# -- the wire analog-input module ------------------------------------------------
def test_wire_module_registers_hold_the_last_conversion() -> None:
    """Through orthod's driver and the RTU protocol: requests within one period read
    the same codes; the next period is a new conversion."""
    cfg = SimConfig.model_validate(
        {"sensors": {"model": "HG-C1050", "noise_sd_mm": 0.01, "sample_period_s": 0.1}}
    )
    clock = SimClock()  # the test sets the module's time by hand
    model = BenchModel(cfg, clock)
    model.move((25.0, 25.0, 25.0))
    scale = preset_scale("HG-C1050")
    channels = {k: AiChannel(ch, scale) for k, ch in (("a", 0), ("b", 1), ("c", 2))}
    with ModbusLineServer(model, analog=AnalogInputModule()) as line:
        bus = Bus("rs485", line.url, timeout_s=0.5)
        bus.open()
        try:
            sensors = HgcModbusAi(bus, channels)
            first = [sensors.read_raw() for _ in range(5)]
            clock.sleep(0.1)
            second = [sensors.read_raw() for _ in range(5)]
        finally:
            bus.close()
    assert all(r == first[0] for r in first) and all(r == second[0] for r in second)
    assert first[0] != second[0]
    assert model.conversions == 2 and line.stats["requests.sensors"] == 10
    # the codes are the model's conversion: 10 µm of noise about mid-range
    volts = np.array([raw_to_volts(v, "offset-binary", (-5.0, 5.0)) for v in first[0].values()])
    assert np.all(np.abs(np.array([scale.mm(v) for v in volts])) < 0.06)


def test_wire_bench_tells_its_clients_the_module_period() -> None:
    from sim_backends.wire.bench import WireBench

    for scale, period in ((0.0, 0.1), (0.5, 0.05)):
        sim = SimConfig.model_validate({"time_scale": scale, "sensors": {"sample_period_s": 0.1}})
        wire = WireBench(sim, name="t")  # not started: the bench file is data
        assert wire.bench_dict()["sensors"]["sample_period_s"] == pytest.approx(period)
