"""Every bad input we have tried, through the real command line: a clear exit 2
(bad input) or 1 (environment, hardware), one message naming what and where,
never a traceback.

The cases are data (:data:`CASES`); ``docs/bad-inputs.md`` is generated from
them, and a test keeps it current (``ORTHOD_WRITE_BAD_INPUTS=1 pytest
tests/test_bad_inputs.py -k table`` rewrites it), so the table and the tests
agree. Each case runs ``orthod`` in-process.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from demo_runs import completed_demo_run

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "docs" / "bad-inputs.md"
INF, NAN = float("inf"), float("nan")


@dataclass(frozen=True)
class Case:
    """One bad input: what it is, the command, the exit code, what the message says."""

    id: str
    what: str
    command: str
    exit: int
    says: str  # a part of stderr
    prepare: Callable[[Path, Path], list[str]]  # (workdir, a finished run) → argv


def _demo(workdir: Path) -> dict:
    return yaml.safe_load((workdir / "campaign-demo.yaml").read_text())


def campaign(fn: Callable[[dict], object], command: str = "check") -> Callable:
    """The demo campaign changed by ``fn`` (which edits it in place)."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        data = _demo(workdir)
        fn(data)
        (workdir / "bad.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
        return [command, "bad.yaml"]

    return prepare


def text(body: str | bytes, command: str = "check") -> Callable:
    """A campaign file with exactly this content."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        data = body.encode() if isinstance(body, str) else body
        (workdir / "bad.yaml").write_bytes(data)
        return [command, "bad.yaml"]

    return prepare


def bench(fn: Callable[[dict], object]) -> Callable:
    """The demo campaign on a copy of the simulated bench changed by ``fn``."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        data = yaml.safe_load((workdir / "bench-sim.yaml").read_text())
        fn(data)
        (workdir / "bench-bad.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
        camp = _demo(workdir)
        camp["bench"] = "bench-bad.yaml"
        (workdir / "bad.yaml").write_text(yaml.safe_dump(camp, sort_keys=False))
        return ["check", "bad.yaml"]

    return prepare


HARDWARE_BENCH = {
    "name": "hw",
    "buses": {"rs485": {"port": "/dev/null"}, "motion": {"port": "/dev/null"}},
    "sensors": {
        "driver": "hgc-modbus-ai",
        "bus": "rs485",
        "channels": {k: {"channel": i, "model": "HG-C1030"} for i, k in enumerate("abc")},
    },
    "stage": {
        "driver": "grbl",
        "bus": "motion",
        "travel_mm": {"x": [-50, 0], "y": [-50, 0], "z": [-50, 0]},
    },
}


def hardware(fn: Callable[[dict], object]) -> Callable:
    """A hardware bench file changed by ``fn``, checked by itself (devices read)."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        data = copy.deepcopy(HARDWARE_BENCH)
        fn(data)
        (workdir / "bench-bad.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
        return ["devices", "read", "bench-bad.yaml"]

    return prepare


def program(body: str) -> Callable:
    """``orthod compensate`` of a finished run with a G-code program of this content."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        (workdir / "prog.gcode").write_text(body)
        return ["compensate", str(run), "prog.gcode", "-o", "out.gcode"]

    return prepare


def samples(fn: Callable[[list[str]], list[str]]) -> Callable:
    """A copy of a finished run's samples.csv, its lines changed by ``fn``."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        lines = (run / "samples.csv").read_text().splitlines()
        (workdir / "samples.csv").write_text("\n".join(fn(lines)) + "\n")
        return ["analyze", "samples.csv"]

    return prepare


def run_dir(fn: Callable[[Path], object], command: str = "analyze") -> Callable:
    """A copy of a finished run directory, changed by ``fn``."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        copy_dir = workdir / "run-copy"
        shutil.copytree(run, copy_dir)
        fn(copy_dir)
        return [command, str(copy_dir)]

    return prepare


def analysis(body: str) -> Callable:
    def prepare(workdir: Path, run: Path) -> list[str]:
        (workdir / "analysis-bad.yaml").write_text(body)
        return ["analyze", str(run), "--analysis", "analysis-bad.yaml"]

    return prepare


def study(fn: Callable[[dict], object]) -> Callable:
    def prepare(workdir: Path, run: Path) -> list[str]:
        data = yaml.safe_load((workdir / "study-monte-carlo.yaml").read_text())
        fn(data)
        (workdir / "study-bad.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
        return ["simulate", "study-bad.yaml"]

    return prepare


def argv(*args: str) -> Callable:
    return lambda workdir, run: list(args)


def t0(d: dict) -> dict:
    return d["trajectories"][0]


def alias_bomb() -> str:
    doc = "a: &a [" + ",".join(["x"] * 10) + "]\n"
    prev = "a"
    for i in range(6):
        doc += f"b{i}: &b{i} [" + ",".join([f"*{prev}"] * 10) + "]\n"
        prev = f"b{i}"
    return doc


def many_aliases() -> str:
    return "x: &x 1\n" + "".join(f"k{i}: *x\n" for i in range(100))


def cut(lines: list[str], i: int, col: int, value: str) -> list[str]:
    out = list(lines)
    fields = out[i].split(",")
    fields[col] = value
    out[i] = ",".join(fields)
    return out


def _mutate_campaign_yaml(text_: str) -> Callable[[Path], None]:
    return lambda d: (d / "campaign.yaml").write_text(text_)


def _invalid_stored(d: Path) -> None:
    data = yaml.safe_load((d / "campaign.yaml").read_text())
    data["analysis"] = {"threshold_deg": -1}
    (d / "campaign.yaml").write_text(yaml.safe_dump(data))


def _different_campaign(workdir: Path, run: Path) -> list[str]:
    data = _demo(workdir)
    data["acquisition"]["settle_s"] = 0.3
    (workdir / "bad.yaml").write_text(yaml.safe_dump(data))
    return ["run", "bad.yaml", "--resume", str(run)]


def _resume_not_a_run(workdir: Path, run: Path) -> list[str]:
    (workdir / "empty").mkdir()
    return ["run", "campaign-demo.yaml", "--resume", "empty"]


def _report_empty(workdir: Path, run: Path) -> list[str]:
    (workdir / "empty").mkdir()
    return ["report", "empty"]


def _many_trajectories(d: dict) -> None:
    d["trajectories"] = [
        {"name": f"t{i}", "direction": "x", "start_mm": [21.4, 25, 25], "step_mm": 0.3, "points": 3}
        for i in range(40)
    ]


def _too_many_points(d: dict) -> None:
    d["trajectories"] = [
        {
            "name": f"t{i}",
            "direction": "x",
            "start_mm": [25, 25, 25],
            "step_mm": 1e-4,
            "points": 10000,
        }
        for i in range(11)
    ]


# -- issue 23: hostile input ---------------------------------------------------------
GCODE_HEAD = "G21 G90\nG0 X10 Y10 Z10\n"


def fifo(*args: str) -> Callable:
    """A named pipe (no writer: a read would block) standing for ``{fifo}`` in ARGS;
    ``{run}`` stands for the finished run."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        os.mkfifo(workdir / "pipe")
        return [a.replace("{run}", str(run)).replace("{fifo}", "pipe") for a in args]

    return prepare


def in_run(name: str, make: Callable[[Path], object], *args: str) -> Callable:
    """A copy of the finished run whose file ``name`` is replaced by ``make(path)``;
    then ``orthod ARGS`` with ``{run}`` standing for the copy."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        copy_dir = workdir / "run-copy"
        shutil.copytree(run, copy_dir)
        target = copy_dir / name
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists() or target.is_symlink():
            target.unlink()
        make(target)
        return [a.replace("{run}", str(copy_dir)) for a in args]

    return prepare


def results_edit(fn: Callable[[dict], object], *args: str) -> Callable:
    """A copy of the finished run whose results.json is changed by ``fn``."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        copy_dir = workdir / "run-copy"
        shutil.copytree(run, copy_dir)
        doc = json.loads((copy_dir / "results.json").read_text())
        fn(doc)
        (copy_dir / "results.json").write_text(json.dumps(doc))
        return [a.replace("{run}", str(copy_dir)) for a in args]

    return prepare


def gcode(body: str, *extra: str) -> Callable:
    """``orthod compensate`` of the finished run on a program with this body."""

    def prepare(workdir: Path, run: Path) -> list[str]:
        (workdir / "prog.gcode").write_text(GCODE_HEAD + body)
        return ["compensate", str(run), "prog.gcode", *extra]

    return prepare


def with_run(*args: str) -> Callable:
    """``orthod ARGS`` with ``{run}`` standing for the finished run."""
    return lambda workdir, run: [a.replace("{run}", str(run)) for a in args]


def _symlink_loop(workdir: Path, run: Path) -> list[str]:
    os.symlink("loop-b", workdir / "loop-a")
    os.symlink("loop-a", workdir / "loop-b")
    return ["check", "loop-a"]


def _bench_loop(workdir: Path, run: Path) -> list[str]:
    os.symlink("loop-b", workdir / "loop-a")
    os.symlink("loop-a", workdir / "loop-b")
    data = _demo(workdir)
    data["bench"] = "loop-a"
    (workdir / "bad.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    return ["check", "bad.yaml"]


def _bench_fifo(workdir: Path, run: Path) -> list[str]:
    os.mkfifo(workdir / "bench-pipe.yaml")
    data = _demo(workdir)
    data["bench"] = "bench-pipe.yaml"
    (workdir / "bad.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    return ["check", "bad.yaml"]


def _study_fifo(workdir: Path, run: Path) -> list[str]:
    os.mkfifo(workdir / "campaign-pipe.yaml")
    (workdir / "study-bad.yaml").write_text("study: monte-carlo\ncampaign: campaign-pipe.yaml\n")
    return ["simulate", "study-bad.yaml"]


def _resume_26(workdir: Path, run: Path) -> list[str]:
    copy_dir = workdir / "run-copy"
    shutil.copytree(run, copy_dir)
    lines = (copy_dir / "samples.csv").read_text().splitlines()
    extra = lines[25].split(",")  # x's last point, index 24
    extra[1] = "25"
    lines.append(",".join(extra))
    (copy_dir / "samples.csv").write_text("\n".join(lines) + "\n")
    return ["run", "campaign-demo.yaml", "--resume", str(copy_dir)]


def _nocampaign(workdir: Path, run: Path) -> list[str]:
    (workdir / "bare-run").mkdir()
    shutil.copy(run / "results.json", workdir / "bare-run" / "results.json")
    (workdir / "prog.gcode").write_text(GCODE_HEAD + "G1 X11 F100\n")
    return ["compensate", "bare-run", "prog.gcode"]


def _shift_reading(mm: float) -> Callable[[Path], None]:
    """A run copy whose samples.csv has ``mm`` added to one u reading (row 6)."""

    def edit(d: Path) -> None:
        lines = (d / "samples.csv").read_text().splitlines()
        fields = lines[5].split(",")
        fields[9] = repr(float(fields[9]) + mm)
        lines[5] = ",".join(fields)
        (d / "samples.csv").write_text("\n".join(lines) + "\n")

    return edit


def _sensitivity(n_traj: int) -> Callable:
    def prepare(workdir: Path, run: Path) -> list[str]:
        data = yaml.safe_load((workdir / "study-paper-tables.yaml").read_text())
        case = data["cases"][0]
        angles = next(iter(case["trajectory_direction_angles_deg"].values()))
        case["trajectory_direction_angles_deg"] = {f"t{i}": angles for i in range(n_traj)}
        (workdir / "study-bad.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
        return ["simulate", "study-bad.yaml"]

    return prepare


def _big_field(lines: list[str]) -> list[str]:
    return cut(lines, 3, 0, "x" * (128 * 1024 + 1))


BOOL_SAYS = "a boolean (YAML reads yes/no/on/off/true/false as one)"


CASES: list[Case] = [
    # -- campaign numbers ------------------------------------------------------------
    Case(
        "step-inf",
        "`step_mm: .inf`",
        "check",
        2,
        "trajectories[0].step_mm: Input should be a finite number",
        campaign(lambda d: t0(d).update(step_mm=INF)),
    ),
    Case(
        "step-nan",
        "`step_mm: .nan`",
        "check",
        2,
        "trajectories[0].step_mm",
        campaign(lambda d: t0(d).update(step_mm=NAN)),
    ),
    Case(
        "step-negative",
        "`step_mm: -0.3`",
        "check",
        2,
        "greater than 0",
        campaign(lambda d: t0(d).update(step_mm=-0.3)),
    ),
    Case(
        "step-zero",
        "`step_mm: 0`",
        "check",
        2,
        "greater than 0",
        campaign(lambda d: t0(d).update(step_mm=0)),
    ),
    Case(
        "step-huge",
        "`step_mm: 1e6`",
        "check",
        2,
        "less than or equal to 1000",
        campaign(lambda d: t0(d).update(step_mm=1e6)),
    ),
    Case(
        "step-text",
        "`step_mm: abc`",
        "check",
        2,
        "trajectories[0].step_mm",
        campaign(lambda d: t0(d).update(step_mm="abc")),
    ),
    Case(
        "start-1e308",
        "`start_mm: [1e308, 25, 25]`",
        "check",
        2,
        "trajectories[0].start_mm[0]: Input should be less than or equal to 10000",
        campaign(lambda d: t0(d).update(start_mm=[1e308, 25, 25])),
    ),
    Case(
        "start-inf",
        "`start_mm: [.inf, 25, 25]`",
        "check",
        2,
        "start_mm[0]: Input should be a finite number",
        campaign(lambda d: t0(d).update(start_mm=[INF, 25, 25])),
    ),
    Case(
        "start-two",
        "`start_mm: [25, 25]`",
        "check",
        2,
        "trajectories[0].start_mm",
        campaign(lambda d: t0(d).update(start_mm=[25, 25])),
    ),
    Case(
        "start-off-travel",
        "`start_mm: [60, 25, 25]` (a whole line out of travel)",
        "check",
        2,
        "trajectories[0].start_mm: trajectory 'x' approach point",
        campaign(lambda d: t0(d).update(start_mm=[60, 25, 25])),
    ),
    Case(
        "line-leaves-travel",
        "a line that runs out of travel half-way",
        "check",
        2,
        "trajectories[2]: trajectory 'z' point",
        campaign(lambda d: d["trajectories"][2].update(start_mm=[25, 25, 45])),
    ),
    Case(
        "points-1e9",
        "`points: 1000000000`",
        "check",
        2,
        "points: Input should be less than or equal to 10000",
        campaign(lambda d: t0(d).update(points=10**9)),
    ),
    Case(
        "points-2",
        "`points: 2`",
        "check",
        2,
        "greater than or equal to 3",
        campaign(lambda d: t0(d).update(points=2)),
    ),
    Case(
        "points-fraction",
        "`points: 1.5`",
        "check",
        2,
        "trajectories[0].points",
        campaign(lambda d: t0(d).update(points=1.5)),
    ),
    Case(
        "points-total",
        "11 lines of 10 000 points (110 000 in all)",
        "check",
        2,
        "more than the limit of 100000",
        campaign(_too_many_points),
    ),
    Case(
        "one-trajectory",
        "a single trajectory",
        "check",
        2,
        "trajectories",
        campaign(lambda d: d.update(trajectories=d["trajectories"][:1])),
    ),
    Case(
        "forty-trajectories",
        "40 trajectories",
        "check",
        2,
        "at most 32",
        campaign(_many_trajectories),
    ),
    Case(
        "duplicate-names",
        "two trajectories named x",
        "check",
        2,
        "must be unique",
        campaign(lambda d: d["trajectories"][1].update(name="x")),
    ),
    Case(
        "no-first-start",
        "first trajectory without `start_mm`",
        "check",
        2,
        "start_mm is required",
        campaign(lambda d: t0(d).pop("start_mm")),
    ),
    Case(
        "direction-word",
        "`direction: q`",
        "check",
        2,
        "trajectories[0].direction: Input should be 'x', 'y' or 'z'",
        campaign(lambda d: t0(d).update(direction="q")),
    ),
    Case(
        "direction-zero",
        "`direction: [0, 0, 0]`",
        "check",
        2,
        "non-zero vector",
        campaign(lambda d: t0(d).update(direction=[0, 0, 0])),
    ),
    Case(
        "direction-inf",
        "`direction: [.inf, 0, 0]`",
        "check",
        2,
        "finite number",
        campaign(lambda d: t0(d).update(direction=[INF, 0, 0])),
    ),
    Case(
        "traj-name-slash",
        "trajectory name `../x`",
        "check",
        2,
        "trajectories[0].name",
        campaign(lambda d: t0(d).update(name="../x")),
    ),
    Case(
        "settle-inf",
        "`settle_s: .inf` (would wait forever)",
        "check",
        2,
        "acquisition.settle_s: Input should be a finite number",
        campaign(lambda d: d["acquisition"].update(settle_s=INF)),
    ),
    Case(
        "settle-negative",
        "`settle_s: -1`",
        "check",
        2,
        "acquisition.settle_s",
        campaign(lambda d: d["acquisition"].update(settle_s=-1)),
    ),
    Case(
        "settle-day",
        "`settle_s: 86400`",
        "check",
        2,
        "less than or equal to 3600",
        campaign(lambda d: d["acquisition"].update(settle_s=86400)),
    ),
    Case(
        "samples-zero",
        "`samples_per_point: 0`",
        "check",
        2,
        "samples_per_point",
        campaign(lambda d: d["acquisition"].update(samples_per_point=0)),
    ),
    Case(
        "samples-million",
        "`samples_per_point: 1000000`",
        "check",
        2,
        "less than or equal to 10000",
        campaign(lambda d: d["acquisition"].update(samples_per_point=10**6)),
    ),
    Case(
        "approach-negative",
        "`approach_mm: -1`",
        "check",
        2,
        "acquisition.approach_mm",
        campaign(lambda d: d["acquisition"].update(approach_mm=-1)),
    ),
    Case(
        "tolerance-zero",
        "`position_tolerance_mm: 0`",
        "check",
        2,
        "position_tolerance_mm",
        campaign(lambda d: d["acquisition"].update(position_tolerance_mm=0)),
    ),
    Case(
        "corrections-million",
        "`max_corrections: 1000000`",
        "check",
        2,
        "less than or equal to 100",
        campaign(lambda d: d["acquisition"].update(max_corrections=10**6)),
    ),
    Case(
        "unknown-key",
        "`acquisition.settle` (a typo)",
        "check",
        2,
        "acquisition.settle: unknown key",
        campaign(lambda d: d["acquisition"].update(settle=0.2)),
    ),
    Case(
        "unknown-top-key",
        "top-level key `trajectory`",
        "check",
        2,
        "trajectory: unknown key",
        campaign(lambda d: d.update(trajectory=[])),
    ),
    Case(
        "name-300",
        "a 300-character campaign name",
        "check",
        2,
        "name: String should have at most 64 characters",
        campaign(lambda d: d.update(name="n" * 300)),
    ),
    Case(
        "name-path",
        "campaign name `../../etc`",
        "check",
        2,
        "name: String should match pattern",
        campaign(lambda d: d.update(name="../../etc")),
    ),
    Case(
        "name-missing",
        "no `name`",
        "check",
        2,
        "name: Field required",
        campaign(lambda d: d.pop("name")),
    ),
    Case(
        "travel-2nm",
        "3 points over 2 nm of travel per line",
        "check",
        2,
        "travels 2e-06 mm, less than 20× the readings' noise",
        campaign(lambda d: [t.update(points=3, step_mm=1e-6) for t in d["trajectories"]]),
    ),
    # -- analysis settings in a campaign ---------------------------------------------
    Case(
        "threshold-inf",
        "`threshold_deg: .inf` (every pair 'orthogonal')",
        "check",
        2,
        "analysis.threshold_deg: Input should be a finite number",
        campaign(lambda d: d["analysis"].update(threshold_deg=INF)),
    ),
    Case(
        "threshold-zero",
        "`threshold_deg: 0`",
        "check",
        2,
        "analysis.threshold_deg",
        campaign(lambda d: d["analysis"].update(threshold_deg=0)),
    ),
    Case(
        "threshold-90",
        "`threshold_deg: 90`",
        "check",
        2,
        "less than or equal to 45",
        campaign(lambda d: d["analysis"].update(threshold_deg=90)),
    ),
    Case(
        "outliers-k-inf",
        "`outliers.k: .inf`",
        "check",
        2,
        "analysis.outliers.k: Input should be a finite number",
        campaign(lambda d: d["analysis"].update(outliers={"k": INF})),
    ),
    Case(
        "outliers-method",
        "`outliers.method: magic`",
        "check",
        2,
        "analysis.outliers.method",
        campaign(lambda d: d["analysis"].update(outliers={"method": "magic"})),
    ),
    Case(
        "outliers-fraction",
        "`outliers.max_fraction: 1`",
        "check",
        2,
        "analysis.outliers.max_fraction",
        campaign(lambda d: d["analysis"].update(outliers={"max_fraction": 1})),
    ),
    Case(
        "coverage-inf",
        "`uncertainty.k: .inf`",
        "check",
        2,
        "analysis.uncertainty.k: Input should be a finite number",
        campaign(lambda d: d["analysis"].update(uncertainty={"k": INF})),
    ),
    Case(
        "trials-1e9",
        "`uncertainty.trials: 1000000000`",
        "check",
        2,
        "analysis.uncertainty.trials",
        campaign(
            lambda d: d["analysis"].update(uncertainty={"method": "monte-carlo", "trials": 10**9})
        ),
    ),
    Case(
        "mc-seed-negative",
        "`uncertainty.seed: -5`",
        "check",
        2,
        "analysis.uncertainty.seed",
        campaign(lambda d: d["analysis"].update(uncertainty={"seed": -5})),
    ),
    # -- the campaign's bench --------------------------------------------------------
    Case(
        "no-bench", "no `bench`", "check", 2, "bench: required", campaign(lambda d: d.pop("bench"))
    ),
    Case(
        "bench-missing-file",
        "`bench: nowhere.yaml`",
        "check",
        2,
        "not found",
        campaign(lambda d: d.update(bench="nowhere.yaml")),
    ),
    Case(
        "bench-list",
        "`bench: [1, 2]`",
        "check",
        2,
        "bench",
        campaign(lambda d: d.update(bench=[1, 2])),
    ),
    Case(
        "sim-seed-negative",
        "`sim.seed: -5`",
        "check",
        2,
        "sim.seed: Input should be greater than or equal to 0",
        bench(lambda b: b["sim"].update(seed=-5)),
    ),
    Case(
        "time-scale-inf",
        "`sim.time_scale: .inf`",
        "check",
        2,
        "sim.time_scale: Input should be a finite number",
        bench(lambda b: b["sim"].update(time_scale=INF)),
    ),
    Case(
        "feed-inf",
        "`sim.stage.feed_mm_min: .inf`",
        "check",
        2,
        "sim.stage.feed_mm_min: Input should be a finite number",
        bench(lambda b: b["sim"]["stage"].update(feed_mm_min=INF)),
    ),
    Case(
        "feed-zero",
        "`sim.stage.feed_mm_min: 0`",
        "check",
        2,
        "sim.stage.feed_mm_min",
        bench(lambda b: b["sim"]["stage"].update(feed_mm_min=0)),
    ),
    Case(
        "travel-reversed",
        "`travel_mm.x: [50, 0]`",
        "check",
        2,
        "lower limit must be below upper",
        bench(lambda b: b["sim"]["stage"]["travel_mm"].update(x=[50, 0])),
    ),
    Case(
        "travel-huge",
        "`travel_mm.x: [0, 1e9]`",
        "check",
        2,
        "no stage is that big",
        bench(lambda b: b["sim"]["stage"]["travel_mm"].update(x=[0, 1e9])),
    ),
    Case(
        "noise-inf",
        "`sim.sensors.noise_sd_mm: .inf`",
        "check",
        2,
        "sim.sensors.noise_sd_mm",
        bench(lambda b: b["sim"]["sensors"].update(noise_sd_mm=INF)),
    ),
    Case(
        "sensor-model",
        "`sim.sensors.model: HG-X`",
        "check",
        2,
        "sim.sensors.model",
        bench(lambda b: b["sim"]["sensors"].update(model="HG-X")),
    ),
    Case(
        "sim-and-devices",
        "a `sim:` bench with a `stage:` section",
        "check",
        2,
        "a simulated bench (sim:) has no",
        bench(lambda b: b.update(stage=HARDWARE_BENCH["stage"])),
    ),
    # -- hardware bench files --------------------------------------------------------
    Case(
        "driver-unknown",
        "`sensors.driver: foo`",
        "devices read",
        2,
        "sensors.driver: unknown driver 'foo'",
        hardware(lambda b: b["sensors"].update(driver="foo")),
    ),
    Case(
        "bus-undefined",
        "a device on an undefined bus",
        "devices read",
        2,
        "is not defined under buses",
        hardware(lambda b: b["sensors"].update(bus="nope")),
    ),
    Case(
        "timeout-inf",
        "`buses.rs485.timeout_s: .inf`",
        "devices read",
        2,
        "buses.rs485.timeout_s: Input should be a finite number",
        hardware(lambda b: b["buses"]["rs485"].update(timeout_s=INF)),
    ),
    Case(
        "retries-million",
        "`buses.rs485.retries: 1000000`",
        "devices read",
        2,
        "less than or equal to 20",
        hardware(lambda b: b["buses"]["rs485"].update(retries=10**6)),
    ),
    Case(
        "channel-twice",
        "two sensors on one channel",
        "devices read",
        2,
        "two sensors on the same channel",
        hardware(lambda b: b["sensors"]["channels"]["b"].update(channel=0)),
    ),
    Case(
        "port-missing",
        "a port that does not exist",
        "devices read",
        1,
        "cannot open port /dev/orthod-none",
        hardware(
            lambda b: b["buses"].update(
                rs485={"port": "/dev/orthod-none"}, motion={"port": "/dev/orthod-none"}
            )
        ),
    ),
    # -- the YAML itself -------------------------------------------------------------
    Case(
        "yaml-syntax",
        "unclosed bracket",
        "check",
        2,
        "YAML syntax error",
        text("name: [unclosed\n"),
    ),
    Case(
        "duplicate-keys",
        "`name:` given twice",
        "check",
        2,
        "bad.yaml:3: duplicate key 'name' (first given on line 1)",
        text("name: a\nbench: bench-sim.yaml\nname: b\n"),
    ),
    Case("alias-bomb", "a billion-laughs alias bomb", "check", 2, "aliases", text(alias_bomb())),
    Case("many-aliases", "100 aliases", "check", 2, "more than 64 aliases", text(many_aliases())),
    Case(
        "recursive-alias",
        "an alias that contains itself",
        "check",
        2,
        "recursive alias",
        text("a: &a [1, *a]\n"),
    ),
    Case(
        "deep-nesting",
        "10 000 nested lists",
        "check",
        2,
        "nests too deeply",
        text("a: " + "[" * 10000 + "]" * 10000 + "\n"),
    ),
    Case(
        "document-2mib",
        "a 2 MiB campaign",
        "check",
        2,
        "larger than the limit of 1048576 bytes",
        text("name: x\n" + "#" * (2 * 1024 * 1024) + "\n"),
    ),
    Case(
        "top-level-list",
        "a list at the top level",
        "check",
        2,
        "expected a mapping",
        text("- 1\n- 2\n"),
    ),
    Case(
        "not-utf8", "bytes that are not UTF-8", "check", 2, "cannot read", text(b"name: \xff\xfe\n")
    ),
    Case("empty-file", "an empty file", "check", 2, "Field required", text("")),
    Case(
        "campaign-missing",
        "a campaign file that does not exist",
        "check",
        2,
        "file not found",
        argv("check", "nowhere.yaml"),
    ),
    Case(
        "campaign-is-dir",
        "a directory given as the campaign",
        "check",
        2,
        "is a directory",
        argv("check", "."),
    ),
    # -- recorded data ---------------------------------------------------------------
    Case(
        "row-twice",
        "a samples.csv point given twice",
        "analyze",
        2,
        "samples.csv:4: point (trajectory 'x', index 1, pass 0) repeats line 3",
        samples(lambda ls: [*ls[:3], ls[2], *ls[3:]]),
    ),
    Case(
        "row-inf",
        "`u_mm` = inf",
        "analyze",
        2,
        "samples.csv:5: u/v/w_mm: a value that is not a finite number",
        samples(lambda ls: cut(ls, 4, 9, "inf")),
    ),
    Case(
        "row-nan-cmd",
        "`cmd_x_mm` = nan",
        "analyze",
        2,
        "samples.csv:6: cmd_*_mm",
        samples(lambda ls: cut(ls, 5, 3, "nan")),
    ),
    Case(
        "row-n-zero",
        "`n` = 0",
        "analyze",
        2,
        "samples.csv:3: n = 0",
        samples(lambda ls: cut(ls, 2, 15, "0")),
    ),
    Case(
        "row-negative-sd",
        "a negative `u_sd_mm`",
        "analyze",
        2,
        "negative standard deviation",
        samples(lambda ls: cut(ls, 2, 12, "-0.1")),
    ),
    Case(
        "row-columns",
        "a row with a column missing",
        "analyze",
        2,
        "samples.csv:3: 16 columns, expected 17",
        samples(lambda ls: [*ls[:2], ls[2].rsplit(",", 1)[0], *ls[3:]]),
    ),
    Case(
        "row-index-text",
        "`index` = one",
        "analyze",
        2,
        "samples.csv:3:",
        samples(lambda ls: cut(ls, 2, 1, "one")),
    ),
    Case(
        "header",
        "a CSV that is not a samples.csv",
        "analyze",
        2,
        "samples.csv:1: not an orthod samples.csv",
        samples(lambda ls: ["a,b,c", "1,2,3"]),
    ),
    Case(
        "samples-missing",
        "analyze a path that does not exist",
        "analyze",
        2,
        "no such run directory",
        argv("analyze", "nowhere"),
    ),
    Case(
        "stored-corrupt",
        "a run whose campaign.yaml is corrupt",
        "analyze",
        2,
        "campaign.yaml",
        run_dir(_mutate_campaign_yaml("name: [unclosed\n")),
    ),
    Case(
        "stored-list",
        "a run whose campaign.yaml is a list",
        "analyze",
        2,
        "campaign.yaml",
        run_dir(_mutate_campaign_yaml("- 1\n")),
    ),
    Case(
        "stored-invalid",
        "a run whose campaign.yaml has `threshold_deg: -1`",
        "analyze",
        2,
        "threshold_deg",
        run_dir(_invalid_stored),
    ),
    Case(
        "analysis-inf",
        "`--analysis` with `threshold_deg: .inf`",
        "analyze",
        2,
        "threshold_deg: Input should be a finite number",
        analysis("threshold_deg: .inf\n"),
    ),
    Case(
        "analysis-unknown",
        "`--analysis` with an unknown key",
        "analyze",
        2,
        "thresold_deg: unknown key",
        analysis("thresold_deg: 0.05\n"),
    ),
    Case(
        "report-empty",
        "`report` of an empty directory",
        "report",
        2,
        "not a run directory",
        _report_empty,
    ),
    Case(
        "report-missing",
        "`report` of a directory that does not exist",
        "report",
        2,
        "no such run directory",
        argv("report", "nowhere"),
    ),
    Case(
        "resume-not-run",
        "`--resume` of a directory that is not a run",
        "run",
        2,
        "not a run directory",
        _resume_not_a_run,
    ),
    Case(
        "resume-different",
        "`--resume` with a different campaign",
        "run",
        2,
        "differs from the run's own campaign.yaml",
        _different_campaign,
    ),
    # -- studies and arguments -------------------------------------------------------
    Case(
        "study-points",
        "a study with `points: 1e7`",
        "simulate",
        2,
        "less than or equal to 10000",
        study(lambda s: s["trajectories"][0].update(points=10**7)),
    ),
    Case(
        "study-unknown",
        "a study with an unknown key",
        "simulate",
        2,
        "unknown key",
        study(lambda s: s.update(campaigns_total=5)),
    ),
    Case(
        "schema-kind",
        "`schema bogus`",
        "schema",
        2,
        "unknown kind 'bogus'",
        argv("schema", "bogus"),
    ),
    # -- issue 23: files that are no files ---------------------------------------------
    Case(
        "fifo-campaign",
        "a FIFO as the campaign",
        "check",
        2,
        "is a FIFO (named pipe)",
        fifo("check", "{fifo}"),
    ),
    Case(
        "fifo-samples",
        "a FIFO as samples.csv",
        "analyze",
        2,
        "is a FIFO (named pipe)",
        fifo("analyze", "{fifo}"),
    ),
    Case(
        "fifo-analysis",
        "a FIFO as `--analysis`",
        "analyze",
        2,
        "is a FIFO (named pipe)",
        fifo("analyze", "{run}", "--analysis", "{fifo}"),
    ),
    Case(
        "fifo-gcode",
        "a FIFO as the G-code program",
        "compensate",
        2,
        "is a FIFO (named pipe)",
        fifo("compensate", "{run}", "{fifo}"),
    ),
    Case(
        "fifo-bench",
        "a FIFO as the campaign's bench",
        "check",
        2,
        "is a FIFO (named pipe)",
        _bench_fifo,
    ),
    Case(
        "fifo-study-campaign",
        "a FIFO as a study's campaign",
        "simulate",
        2,
        "is a FIFO (named pipe)",
        _study_fifo,
    ),
    Case(
        "fifo-events",
        "a FIFO as a run's events.jsonl",
        "report",
        2,
        "is a FIFO (named pipe)",
        in_run("events.jsonl", lambda p: os.mkfifo(p), "report", "{run}"),
    ),
    Case(
        "fifo-results",
        "a FIFO as a run's results.json",
        "export",
        2,
        "is a FIFO (named pipe)",
        in_run("results.json", lambda p: os.mkfifo(p), "export", "{run}"),
    ),
    Case(
        "fifo-run-campaign",
        "a FIFO as a run's campaign.yaml",
        "analyze",
        2,
        "is a FIFO (named pipe)",
        in_run("campaign.yaml", lambda p: os.mkfifo(p), "analyze", "{run}"),
    ),
    Case(
        "dev-zero-campaign",
        "`/dev/zero` as the campaign",
        "check",
        2,
        "is a character device",
        argv("check", "/dev/zero"),
    ),
    Case(
        "dev-zero-samples",
        "`/dev/zero` as samples.csv",
        "analyze",
        2,
        "is a character device",
        argv("analyze", "/dev/zero"),
    ),
    Case(
        "dev-zero-gcode",
        "`/dev/zero` as the G-code program",
        "compensate",
        2,
        "is a character device",
        with_run("compensate", "{run}", "/dev/zero"),
    ),
    Case(
        "study-many-trajectories",
        "a sensitivity case with 40 trajectories",
        "simulate",
        2,
        "at most 32 in one case",
        _sensitivity(40),
    ),
    # -- issue 23: paths -----------------------------------------------------------------
    Case(
        "symlink-loop",
        "a symlink loop as the campaign",
        "check",
        2,
        "a loop of symbolic links",
        _symlink_loop,
    ),
    Case(
        "symlink-loop-bench",
        "the campaign's bench a symlink loop",
        "check",
        2,
        "bench: a loop of symbolic links",
        _bench_loop,
    ),
    Case(
        "nul-bench",
        "a NUL byte in the bench path",
        "check",
        2,
        "bench: a NUL character in text",
        campaign(lambda d: d.update(bench="a\0b")),
    ),
    Case(
        "nul-output-dir",
        "a NUL byte in `output.dir`",
        "run",
        2,
        "output.dir: a NUL character in text",
        campaign(lambda d: d.update(output={"dir": "r\0uns"}), "run"),
    ),
    Case(
        "serve-port",
        "`serve --port 99999`",
        "serve",
        2,
        "--port 99999: a TCP port is 0 to 65535",
        argv("serve", "bench-sim.yaml", "--port", "99999"),
    ),
    Case(
        "serve-runs-dir-file",
        "`serve --runs-dir` a file",
        "serve",
        2,
        "a file, not a directory",
        argv("serve", "bench-sim.yaml", "--runs-dir", "campaign-demo.yaml"),
    ),
    Case(
        "submit-not-a-url",
        "`submit --server notaurl`",
        "submit",
        2,
        "not an http:// URL",
        argv("submit", "campaign-demo.yaml", "--server", "notaurl"),
    ),
    Case(
        "simbench-missing-dir",
        "`simbench --write-bench` into a missing directory",
        "simbench",
        2,
        "does not exist; make it first",
        argv("simbench", "bench-sim.yaml", "--write-bench", "nodir/bench.yaml"),
    ),
    Case(
        "report-onto-directory",
        "`report` where report.html is a directory",
        "report",
        1,
        "a directory of that name is in the way",
        in_run("report.html", lambda p: p.mkdir(), "report", "{run}"),
    ),
    # -- issue 23: run files -------------------------------------------------------------
    Case(
        "report-truncated-results",
        "`report` of a truncated results.json",
        "report",
        2,
        "not a readable results document",
        in_run("results.json", lambda p: p.write_text('{"lines": {"x": '), "report", "{run}"),
    ),
    Case(
        "results-lines-list",
        "results.json `lines` a list (export)",
        "export",
        2,
        "lines: a mapping",
        results_edit(lambda d: d.update(lines=[1, 2]), "export", "{run}"),
    ),
    Case(
        "results-u-text",
        'results.json `angles.xy.u_deg: "abc"` (compensate)',
        "compensate",
        2,
        "angles.xy.u_deg: a number expected",
        results_edit(
            lambda d: d["angles"]["xy"].update(u_deg="abc"),
            "compensate",
            "{run}",
            "campaign-demo.yaml",
        ),
    ),
    Case(
        "results-direction-text",
        'results.json `lines.x.stage_direction: "abc"`',
        "export",
        2,
        "lines.x.stage_direction: three numbers expected",
        results_edit(lambda d: d["lines"]["x"].update(stage_direction="abc"), "export", "{run}"),
    ),
    Case(
        "results-matrix-huge",
        "results.json C with 1e300 on its diagonal",
        "export",
        2,
        "condition number",
        results_edit(
            lambda d: d.update(compensation={"matrix": [[1e300, 0, 0], [0, 1, 0], [0, 0, 1]]}),
            "export",
            "{run}",
        ),
    ),
    Case(
        "results-run-text",
        'results.json `run: "x"` (report)',
        "report",
        2,
        "run: a mapping with name and dir",
        results_edit(lambda d: d.update(run="x"), "report", "{run}"),
    ),
    Case(
        "samples-big-field",
        "a 128 KiB field in samples.csv",
        "analyze",
        2,
        "field larger than field limit",
        samples(_big_field),
    ),
    Case(
        "samples-unknown-trajectory",
        "samples of a trajectory the campaign lacks",
        "analyze",
        2,
        "which the campaign does not have",
        run_dir(
            lambda d: (d / "samples.csv").write_text(
                (d / "samples.csv").read_text().replace("\nz,", "\nq,")
            )
        ),
    ),
    Case(
        "resume-outside-plan",
        "`--resume` with 26 points on a 25-point line",
        "run",
        2,
        "is not in the campaign's plan",
        _resume_26,
    ),
    Case(
        "compensate-no-campaign",
        "`compensate` of a run without its campaign.yaml",
        "compensate",
        2,
        "give the bench the program will run on with --bench",
        _nocampaign,
    ),
    # -- issue 23: numbers -----------------------------------------------------------------
    Case(
        "bool-samples-per-point",
        "`samples_per_point: on`",
        "check",
        2,
        "acquisition.samples_per_point: " + BOOL_SAYS,
        campaign(lambda d: d["acquisition"].update(samples_per_point=True)),
    ),
    Case(
        "bool-settle",
        "`settle_s: off`",
        "check",
        2,
        "acquisition.settle_s: " + BOOL_SAYS,
        campaign(lambda d: d["acquisition"].update(settle_s=False)),
    ),
    Case(
        "bool-step",
        "`step_mm: yes`",
        "check",
        2,
        "trajectories[0].step_mm: " + BOOL_SAYS,
        campaign(lambda d: t0(d).update(step_mm=True)),
    ),
    Case(
        "bool-in-vector",
        "`start_mm: [21.4, on, 25]`",
        "check",
        2,
        "trajectories[0].start_mm[1]: " + BOOL_SAYS,
        campaign(lambda d: t0(d).update(start_mm=[21.4, True, 25])),
    ),
    Case(
        "bool-sim-angle",
        "`sim.stage.angles_deg.xy: yes`",
        "check",
        2,
        "sim.stage.angles_deg.xy: " + BOOL_SAYS,
        bench(lambda d: d["sim"]["stage"]["angles_deg"].update(xy=True)),
    ),
    Case(
        "bool-sign",
        "`sign: on` of a sensor channel",
        "devices",
        2,
        "sensors.channels.a.sign: " + BOOL_SAYS,
        hardware(lambda d: d["sensors"]["channels"]["a"].update(sign=True)),
    ),
    Case(
        "bool-analysis-k",
        "`outliers: {k: yes}`",
        "analyze",
        2,
        "outliers.k: " + BOOL_SAYS,
        analysis("outliers: {k: yes}\n"),
    ),
    Case(
        "input-range-empty",
        "`input_range_v: [0, 0]`",
        "check",
        2,
        "the low end must be below the high end",
        bench(lambda d: d["sim"]["sensors"].update(input_range_v=[0, 0])),
    ),
    Case(
        "scale-rel-huge",
        "`sensors: {scale_rel: 1e300}`",
        "analyze",
        2,
        "sensors.scale_rel",
        analysis("sensors: {scale_rel: 1e300}\n"),
    ),
    Case(
        "tolerance-tiny",
        "`--tolerance-mm 1e-300`",
        "compensate",
        2,
        "--tolerance-mm: 1e-300 must be in [1e-06, 1) mm",
        gcode("G1 X11 F100\n", "--tolerance-mm", "1e-300"),
    ),
    Case(
        "arc-huge-offset",
        "an arc with `I100000000000`",
        "compensate",
        2,
        "needs more than 1000000 chords",
        gcode("G2 X10 Y10 I100000000000 J0 F100\n"),
    ),
    Case(
        "arc-huge-p",
        "an arc with `P` 10²³ turns",
        "compensate",
        2,
        "more than 10000 turns",
        gcode("G2 X10 Y10 I1 J0 P100000000000000000000000 F100\n"),
    ),
    Case(
        "square-tiny",
        "`export --square-mm 1e-320`",
        "export",
        2,
        "is not a side of 1 to 10000 mm",
        with_run("export", "{run}", "--format", "klipper", "--square-mm", "1e-320"),
    ),
    # -- the environment (exit 1) ----------------------------------------------------
    Case(
        "out-is-file",
        "`output.dir` that is a file",
        "run",
        1,
        "a file of that name is in the way",
        campaign(lambda d: d.update(output={"dir": "campaign-demo.yaml"}), "run"),
    ),
    Case(
        "out-proc",
        "`output.dir: /proc/orthod-runs`",
        "run",
        1,
        "cannot write /proc/orthod-runs",
        campaign(lambda d: d.update(output={"dir": "/proc/orthod-runs"}), "run"),
    ),
    Case(
        "out-long",
        "`output.dir` with a 300-character name",
        "run",
        1,
        "(ENAMETOOLONG)",
        campaign(lambda d: d.update(output={"dir": "d" * 300}), "run"),
    ),
    # -- G-code that orthod cannot follow (issue 23): refused naming the line
    Case(
        "gcode-m98",
        '`M98 P"park.g"` (a macro), then `G91 G1 X5`',
        "compensate",
        2,
        "prog.gcode:3: 'G91 G1 X5 F300': a relative move of X from a position orthod "
        "does not know (unknown since line 2: M98 runs another program)",
        program('G0 X10 Y10 Z10\nM98 P"park.g"\nG91 G1 X5 F300\n'),
    ),
    Case(
        "gcode-m98-abs",
        '`M98 P"park.g"`, then `G90 G1 X20` (Y, Z unknown)',
        "compensate",
        2,
        "prog.gcode:3: 'G90 G1 X20 F300': a feed move from a position orthod does not "
        "know (Y, Z unknown since line 2",
        program('G0 X10 Y10 Z10\nM98 P"park.g"\nG90 G1 X20 F300\n'),
    ),
    Case(
        "gcode-g65",
        "`G65 P9810` (a macro call), then `G1 X5`",
        "compensate",
        2,
        "unknown since line 2: G65 calls a macro",
        program("G0 X10 Y10 Z10\nG65 P9810 X5\nG1 X5 F300\n"),
    ),
    Case(
        "gcode-oword",
        "an O-word call `o<park> call`, then `G1 Y5`",
        "compensate",
        2,
        "unknown since line 2: an O-word: subprogram flow",
        program("G0 X10 Y10 Z10\no<park> call\nG1 Y5 F300\n"),
    ),
    Case(
        "gcode-f0",
        "`F0`",
        "compensate",
        2,
        "prog.gcode:2: 'G1 X5 F0': F0: a feed rate must be positive",
        program("G0 X1 Y1 Z1\nG1 X5 F0\n"),
    ),
    Case(
        "gcode-f-neg",
        "`F-100`",
        "compensate",
        2,
        "prog.gcode:2: 'G1 X5 F-100': F-100: a feed rate must be positive",
        program("G0 X1 Y1 Z1\nG1 X5 F-100\n"),
    ),
    Case(
        "gcode-r-ij",
        "an arc with both `R` and `I`/`J`",
        "compensate",
        2,
        "prog.gcode:2: 'G2 X20 Y10 R5 I5 J0 F300': an arc with both R and I, J",
        program("G0 X10 Y10 Z10\nG2 X20 Y10 R5 I5 J0 F300\n"),
    ),
    Case(
        "gcode-arc-off",
        "an arc end 0.9 mm off its circle (radius 1000 mm)",
        "compensate",
        2,
        "prog.gcode:2: 'G2 X10 Y10.9 I0 J1000 F300': the arc's end point is 0.9000 mm "
        "off its circle",
        program("G0 X10 Y10 Z10\nG2 X10 Y10.9 I0 J1000 F300\n"),
    ),
]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One completed demo run whose files the data cases copy and corrupt."""
    return completed_demo_run(tmp_path_factory.mktemp("bad-inputs-run"))


def test_there_are_at_least_60_distinct_cases():
    assert len({c.id for c in CASES}) == len(CASES) >= 60


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_a_clear_exit_code_and_no_traceback(case, workdir, cli, finished_run):
    args = case.prepare(workdir, finished_run)
    code, out, err = cli(*args)
    assert code == case.exit, err
    assert "Traceback" not in err and "Traceback" not in out
    assert err.startswith("error:"), err
    assert case.says in err, err
    assert len(err.splitlines()) <= 12, err  # a message, not a dump


def render_table() -> str:
    rows = [
        "# Bad inputs and what orthod answers",
        "",
        "Generated from `tests/test_bad_inputs.py` (each row is a test that runs the",
        "command and checks its exit code, that stderr starts with `error:`, holds the",
        "text shown and no traceback). Exit 2: bad input; exit 1: the environment or",
        "the hardware (docs/reference.md §4). Regenerate with",
        "`ORTHOD_WRITE_BAD_INPUTS=1 pytest tests/test_bad_inputs.py -k table`.",
        "",
        f"{len(CASES)} inputs.",
        "",
        "| # | bad input | command | exit | the message says |",
        "|---|---|---|---|---|",
    ]
    for i, c in enumerate(CASES, start=1):
        says = c.says.replace("|", "\\|")
        rows.append(f"| {i} | {c.what} | `orthod {c.command}` | {c.exit} | `{says}` |")
    return "\n".join(rows) + "\n"


def test_the_table_in_docs_is_generated_from_these_cases():
    table = render_table()
    if os.environ.get("ORTHOD_WRITE_BAD_INPUTS") == "1":
        TABLE.write_text(table, encoding="utf-8")
    assert TABLE.read_text(encoding="utf-8") == table
