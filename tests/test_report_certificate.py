"""The report as a certificate: headline first, the budget per pair, honest
straightness, scale factors with their uncertainty, traceability, partial runs."""

from __future__ import annotations

import hashlib
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest
import yaml

from orthod import __version__
from orthod.cli.main import main
from orthod.report import build_report

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
META = {
    "operator": "A. Metrologist",
    "temperature_c": 20.3,
    "stage": "Mill-3 (serial 1234)",
    "artifact": "gauge block GB-30 (cert. 77-2026)",
    "labels": {"order": "PO-42"},
}


class _Page(HTMLParser):
    """Headings in order, and the rows of each table (by its class) with their attributes."""

    def __init__(self) -> None:
        super().__init__()
        self.headings: list[tuple[str, dict, str]] = []
        self.rows: dict[str, list[tuple[dict, list[str]]]] = {}
        self._heading: tuple[str, dict, list[str]] | None = None
        self._tables: list[str] = []
        self._row: tuple[dict, list[str]] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag in ("h1", "h2", "h3"):
            self._heading = (tag, a, [])
        elif tag == "table":
            self._tables.append(a.get("class", ""))
        elif tag == "tr":
            self._row = (a, [])
        elif tag == "td" and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("h1", "h2", "h3") and self._heading is not None:
            t, a, text = self._heading
            self.headings.append((t, a, "".join(text).strip()))
            self._heading = None
        elif tag == "td" and self._row is not None and self._cell is not None:
            self._row[1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None:
            if self._row[1]:
                self.rows.setdefault(self._tables[-1], []).append(self._row)
            self._row = None
        elif tag == "table" and self._tables:
            self._tables.pop()

    def handle_data(self, data: str) -> None:
        if self._heading is not None:
            self._heading[2].append(data)
        if self._cell is not None:
            self._cell.append(data)


def page(run: Path) -> _Page:
    p = _Page()
    p.feed((run / "report.html").read_text(encoding="utf-8"))
    return p


def _run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, edit=None) -> tuple[int, Path]:
    for f in CONFIGS.glob("*.yaml"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    monkeypatch.chdir(tmp_path)
    campaign = yaml.safe_load((tmp_path / "campaign-demo.yaml").read_text())
    if edit is not None:
        edit(campaign)
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(campaign, sort_keys=False))
    code = main(["run", "c.yaml"])
    (run,) = sorted((tmp_path / "runs").iterdir())
    return code, run


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    mp = pytest.MonkeyPatch()
    try:
        code, run = _run(tmp_path_factory.mktemp("demo"), mp, lambda c: c.update(meta=META))
    finally:
        mp.undo()
    assert code == 0
    return run


def test_the_first_heading_is_the_headline_verdict_worst_pair_u_stage(demo: Path) -> None:
    results = json.loads((demo / "results.json").read_text())
    headings = page(demo).headings
    tag, attrs, text = headings[0]
    assert (tag, attrs.get("id")) == ("h1", "headline")
    worst = max(results["angles"], key=lambda p: abs(results["angles"][p]["deviation_deg"]))
    a = results["angles"][worst]
    assert worst == "xy"  # the demo bench: 89.85°, 90.12°, 89.93°
    assert results["verdict"] == "non-orthogonal" and "not orthogonal" in text.lower()
    assert f"worst pair {worst}" in text
    assert f"{a['deviation_deg']:+.4f}° ± {a['U_deg']:.4f}°" in text
    assert f"{a['deviation_um_per_m']:+.0f} ± {a['U_um_per_m']:.0f} µm/m" in text
    assert f"{META['stage']} (demo)" in text  # the stage, then the campaign
    assert results["meta"]["run"]["started_utc"][:10] in text
    assert attrs["data-verdict"] == "non-orthogonal" and attrs["data-worst"] == worst


def test_certificate_squareness_in_degrees_and_um_per_m(demo: Path) -> None:
    results = json.loads((demo / "results.json").read_text())
    rows = page(demo).rows["certificate"]
    assert [a["data-pair"] for a, _ in rows] == ["xy", "xz", "yz"]
    for attrs, cells in rows:
        a = results["angles"][attrs["data-pair"]]
        # ISO 230-1: µm per metre of travel, = µrad for angles this small
        assert a["deviation_um_per_m"] == pytest.approx(a["deviation_urad"], rel=1e-5)
        assert float(cells[2]) == pytest.approx(a["deviation_deg"], abs=0.5e-4)
        assert float(cells[3]) == pytest.approx(a["deviation_um_per_m"], abs=0.5)
        assert float(cells[7]) == pytest.approx(a["U_um_per_m"], abs=0.5)
        assert cells[8] == a["verdict"]


def test_straightness_is_reported_noise_limited_with_its_floor(demo: Path) -> None:
    results = json.loads((demo / "results.json").read_text())
    rows = page(demo).rows["straightness"]
    assert [a["data-line"] for a, _ in rows] == ["x", "y", "z"]
    for attrs, cells in rows:
        ln = results["lines"][attrs["data-line"]]
        su = ln["straightness_u"]
        assert attrs["data-noise-limited"] == "True" and cells[5] == "noise-limited"
        # 11–16 µm read where the axes are straight to 0.5 µm: the sensors' noise
        assert 10 < ln["straightness_um"]["lsq"] < 18
        assert float(cells[1]) == pytest.approx(ln["straightness_um"]["lsq"], abs=0.05)
        assert float(cells[2]) == pytest.approx(su["U_lsq_mm"] * 1000, abs=0.05)
        assert float(cells[3]) == pytest.approx(su["noise_floor_lsq_mm"] * 1000, abs=0.05)


def test_every_pair_has_a_budget_table_adding_up_to_u(demo: Path) -> None:
    results = json.loads((demo / "results.json").read_text())
    budget = page(demo).rows["budget"]
    by_pair: dict[str, list[list[str]]] = {}
    for attrs, cells in budget:
        by_pair.setdefault(attrs["data-pair"], []).append(cells)
    assert list(by_pair) == list(results["angles"])
    for pair, rows in by_pair.items():
        comps = [r for r in rows if not r[0].startswith(("combined", "expanded"))]
        names = [r[0] for r in comps]
        assert names[:2] == ["sensor noise (line fit)", "scale calibration"]
        assert "artifact (gauge-block face squareness)" in names
        combined = next(r for r in rows if r[0].startswith("combined"))
        expanded = next(r for r in rows if r[0].startswith("expanded"))
        a = results["angles"][pair]
        assert float(combined[6]) == pytest.approx(a["u_deg"], abs=0.5e-5)
        assert float(expanded[6]) == pytest.approx(a["U_deg"], abs=0.5e-5)
        total = math.sqrt(sum(float(r[6]) ** 2 for r in comps))
        assert total == pytest.approx(a["u_deg"], rel=0.01)


def test_scale_factors_with_uncertainty_and_no_gain_error_within_it(demo: Path) -> None:
    results = json.loads((demo / "results.json").read_text())
    cal = results["calibration"]
    rows = {a["data-sensor"]: cells for a, cells in page(demo).rows["scale"]}
    assert list(rows) == ["u", "v", "w"]
    for ax, cells in rows.items():
        assert float(cells[1]) == pytest.approx(cal["scale_factors"][ax], abs=0.5e-6)
        assert float(cells[2]) == pytest.approx(cal["scale_factor_u"][ax], abs=0.5e-6)
        assert "gain error" not in cells[4]
    # v reads k < 1 but within its U of 1: not a gain error, no tilt resolved
    assert cal["scale_factors"]["v"] < 1 < cal["scale_factors"]["v"] + cal["scale_factor_U"]["v"]
    assert rows["v"][4].startswith("not resolved")
    # the demo's tilts (about 1.1°) are at the edge of what 7 mm of travel resolves:
    # an interval holding the true tilt where k ± U excludes 1, else a bound above it
    true_tilt = {"u": (1.0, 0.5), "v": (-0.8, 0.6), "w": (0.7, -0.9)}
    for ax in "uvw":
        t1, t2 = (math.tan(math.radians(t)) for t in true_tilt[ax])
        tilt = math.degrees(math.atan(math.hypot(t1, t2)))
        if ax in cal["tilt_interval_deg"]:
            lo, hi = cal["tilt_interval_deg"][ax]
            assert lo <= tilt <= hi
            assert rows[ax][4] == f"{lo:.2f}° to {hi:.2f}°"
        else:
            bound = cal["tilt_upper_bound_deg"][ax]
            assert tilt <= bound
            assert f"tilt ≤ {bound:.2f}°" in rows[ax][4]


def test_traceability_names_version_files_hashes_people_and_times(demo: Path) -> None:
    results = json.loads((demo / "results.json").read_text())
    meta = results["meta"]
    bench_sha = hashlib.sha256((CONFIGS / "bench-sim.yaml").read_bytes()).hexdigest()
    assert meta["orthod_version"] == __version__
    assert meta["bench"]["file"] == "bench-sim.yaml" and meta["bench"]["sha256"] == bench_sha
    assert meta["campaign"]["file"] == "c.yaml"
    assert meta["conditions"]["operator"] == META["operator"]
    assert meta["conditions"]["temperature_c"] == META["temperature_c"]
    assert meta["devices"]["kind"] == "simulated" and meta["devices"]["seed"] == 20261212
    events = [json.loads(x) for x in (demo / "events.jsonl").read_text().splitlines()]
    assert meta["run"]["started_utc"] == events[0]["t"]
    assert meta["run"]["started_utc"] <= meta["run"]["ended_utc"] <= events[-1]["t"]
    rows = {cells[0]: cells[1] for _, cells in page(demo).rows["kv traceability"]}
    assert bench_sha in rows["bench"] and "bench-sim.yaml" in rows["bench"]
    assert rows["orthod"] == __version__
    assert rows["operator"] == META["operator"] and rows["temperature"] == "20.3 °C"
    assert rows["order"] == "PO-42"
    assert rows["run started (UTC)"] == meta["run"]["started_utc"]


def test_planes_are_named_by_the_axes_they_contain(demo: Path) -> None:
    html_text = (demo / "report.html").read_text(encoding="utf-8")
    assert "LSQ e1" not in html_text
    lines = {cells[0]: cells for _, cells in page(demo).rows["lines"]}
    # x runs along U: its planes hold V and W; y along V: U and W; z along W: U and V
    expected = {"x": {"x–V", "x–W"}, "y": {"y–U", "y–W"}, "z": {"z–U", "z–V"}}
    for name, planes in expected.items():
        cell = lines[name][11]
        assert {part.split(":")[0] for part in cell.split("; ")} == planes


def test_an_interrupted_run_shows_the_angle_of_its_two_complete_lines(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def fail_in_z(c: dict) -> None:
        bench = yaml.safe_load((CONFIGS / "bench-sim.yaml").read_text())
        # out of range for good after 55 points × 8 reads: x and y are complete
        bench["sim"]["faults"] = {"sensor_out_of_range_after_reads": 440}
        c["bench"] = bench

    code, run = _run(tmp_path, monkeypatch, fail_in_z)
    assert code == 1 and not (run / "results.json").exists()
    p = page(run)
    _tag, attrs, text = p.headings[0]
    assert attrs.get("id") == "headline" and "partial: lines x, y only" in text
    assert "worst pair xy" in text
    rows = p.rows["certificate"]
    assert [a["data-pair"] for a, _ in rows] == ["xy"]
    # the same angle as analysing those two lines of samples.csv
    from orthod.estimate.analysis import analyze
    from orthod.store import read_samples, to_trajectories

    trajs = [t for t in to_trajectories(read_samples(run / "samples.csv")) if t.name != "z"]
    expected = analyze(trajs).to_json()["angles"]["xy"]
    assert float(rows[0][1][1]) == pytest.approx(expected["angle_deg"], abs=0.5e-4)
    assert {c[0]: int(c[1]) for _, c in p.rows["acquired"]} == {"x": 25, "y": 25, "z": 5}
    assert re.search(r"Partial result: the run did not complete", (run / "report.html").read_text())


def test_a_run_without_meta_says_operator_and_temperature_were_not_given(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    code, run = _run(tmp_path, monkeypatch)
    assert code == 0
    rows = {cells[0]: cells[1] for _, cells in page(run).rows["kv traceability"]}
    assert rows["operator"].startswith("not given")
    assert rows["temperature"].startswith("not given")
    # the report of an older run (no meta in results.json) rebuilds it from the events
    results = json.loads((run / "results.json").read_text())
    del results["meta"]
    (run / "results.json").write_text(json.dumps(results))
    build_report(run)
    rows = {cells[0]: cells[1] for _, cells in page(run).rows["kv traceability"]}
    assert hashlib.sha256((CONFIGS / "bench-sim.yaml").read_bytes()).hexdigest() in rows["bench"]


def test_campaign_meta_keys_are_checked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    for f in CONFIGS.glob("*.yaml"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    monkeypatch.chdir(tmp_path)
    campaign = yaml.safe_load((tmp_path / "campaign-demo.yaml").read_text())
    campaign["meta"] = {"operator": "B", "temprature_c": 21}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(campaign))
    assert main(["check", "c.yaml"]) == 2
    err = capsys.readouterr().err
    assert "meta.temprature_c" in err and "unknown key" in err
    campaign["meta"] = {"temperature_c": float("nan")}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(campaign))
    assert main(["check", "c.yaml"]) == 2
    assert "meta.temperature_c" in capsys.readouterr().err
