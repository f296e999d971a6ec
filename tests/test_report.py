"""report.html: every figure a valid PNG of its kind, tables equal to results.json,
a report for runs that have no results, and the paper's Table 4 campaign."""

from __future__ import annotations

import base64
import io
import json
import math
import shutil
import struct
import zlib
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import yaml

from orthod.cli.main import main
from orthod.documents.events import OtherEvent, parse_event
from orthod.estimate.results import LineRecord
from orthod.report import build_report, line_residuals, run_status, trajectory_groups
from orthod.store import read_samples, to_trajectories

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# pixel size of each figure kind (inches × 100 dpi, see orthod.report)
FIGURE_SIZE = {"points-3d": (600, 520), "polar": (440, 420), "straightness": (600, 460)}
TABLE4_THETA = {"g1": 90.0, "g2": 88.578, "g3": 87.137, "g4": 85.682, "g5": 84.213, "g6": 82.728}


# -- helpers -------------------------------------------------------------------
class _Doc(HTMLParser):
    """Images and table rows (by data-* attribute) of a report."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[dict[str, str]] = []
        self.rows: list[tuple[dict[str, str], list[str]]] = []
        self.tables: list[str] = []
        self._row: tuple[dict[str, str], list[str]] | None = None
        self._cell: list[str] | None = None
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag == "img":
            self.images.append(a)
        elif tag == "table":
            self.tables.append(a.get("class", ""))
        elif tag == "tr":
            self._row = (a, [])
        elif tag == "td" and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag == "td" and self._row is not None and self._cell is not None:
            self._row[1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self._row[0]["_table"] = self.tables[-1] if self.tables else ""
            if self._row[1]:  # header rows have no td cells
                self.rows.append(self._row)
            self._row = None

    def handle_data(self, data: str) -> None:
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)


def parse(path: Path) -> _Doc:
    doc = _Doc()
    doc.feed(path.read_text(encoding="utf-8"))
    return doc


def png_size(data: bytes) -> tuple[int, int]:
    """(width, height) of a PNG after checking signature, IHDR and its CRC; decodes it too."""
    assert data[:8] == PNG_SIGNATURE
    length = struct.unpack(">I", data[8:12])[0]
    assert data[12:16] == b"IHDR" and length == 13
    crc = struct.unpack(">I", data[16 + length : 20 + length])[0]
    assert zlib.crc32(data[12 : 16 + length]) == crc
    width, height = struct.unpack(">II", data[16:24])
    assert data.endswith(b"IEND\xaeB`\x82")
    import matplotlib.image

    pixels = matplotlib.image.imread(io.BytesIO(data), format="png")
    assert pixels.shape[:2] == (height, width)
    assert float(pixels[..., :3].std()) > 0.01  # not a blank canvas
    return width, height


def embedded(img: dict[str, str]) -> bytes:
    prefix = "data:image/png;base64,"
    assert img["src"].startswith(prefix), img["src"][:40]
    return base64.b64decode(img["src"][len(prefix) :], validate=True)


def run_campaign(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str) -> Path:
    for f in CONFIGS.glob("*.yaml"):
        shutil.copy(f, tmp_path / f.name)
    monkeypatch.chdir(tmp_path)
    assert main(["run", name]) == 0
    (run,) = sorted((tmp_path / "runs").iterdir())
    return run


@pytest.fixture
def demo_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    return run_campaign(tmp_path, monkeypatch, "campaign-demo.yaml")


def check_figures(run: Path, doc: _Doc, trajectories: list[str], n_3d: int) -> None:
    """Every image is embedded, a valid PNG of its kind's size, equal to its file beside."""
    by_kind: dict[str, list[str]] = {}
    for img in doc.images:
        data = embedded(img)
        kind = img["data-kind"]
        assert png_size(data) == FIGURE_SIZE[kind]
        assert (run / img["data-file"]).read_bytes() == data
        assert img["data-subject"] in img["alt"]
        by_kind.setdefault(kind, []).append(img["data-subject"])
    assert sorted(by_kind) == ["points-3d", "polar", "straightness"]
    assert len(by_kind["points-3d"]) == n_3d
    assert by_kind["polar"] == trajectories  # one per trajectory, in campaign order
    assert by_kind["straightness"] == trajectories
    assert sorted(p.name for p in run.glob("fig-*.png")) == sorted(
        img["data-file"] for img in doc.images
    )


# -- the demo ------------------------------------------------------------------
def test_demo_report_embeds_one_valid_png_per_figure_and_trajectory(demo_run: Path) -> None:
    doc = parse(demo_run / "report.html")
    check_figures(demo_run, doc, ["x", "y", "z"], n_3d=1)
    assert len(doc.images) == 1 + 3 + 3


def test_angle_line_and_compensation_tables_equal_results_json(demo_run: Path) -> None:
    results = json.loads((demo_run / "results.json").read_text())
    doc = parse(demo_run / "report.html")
    rows = {a["data-pair"]: cells for a, cells in doc.rows if a["_table"] == "angles"}
    assert list(rows) == ["xy", "xz", "yz"]
    bench = yaml.safe_load((CONFIGS / "bench-sim.yaml").read_text())["sim"]["stage"]["angles_deg"]
    for pair, cells in rows.items():
        a = results["angles"][pair]
        assert cells[0] == pair
        assert float(cells[1]) == pytest.approx(a["angle_deg"], abs=0.5e-5)
        assert float(cells[2]) == pytest.approx(a["deviation_deg"], abs=0.5e-5)
        assert float(cells[3]) == pytest.approx(a["deviation_urad"], abs=0.05)
        assert float(cells[4]) == pytest.approx(a["deviation_arcsec"], abs=0.005)
        assert float(cells[5]) == pytest.approx(a["U_deg"], abs=0.5e-5)
        assert cells[6] == str(a["k"])
        assert cells[7] == a["verdict"]
        # the simulated truth of the demo bench, and the error against it
        assert float(cells[8]) == pytest.approx(bench[pair], abs=0.5e-5)
        assert float(cells[9]) == pytest.approx(a["angle_deg"] - bench[pair], abs=1e-5)
    # deviation sign: the obtuse pair xz is positive, the acute xy negative
    assert float(rows["xz"][2]) > 0 > float(rows["xy"][2])
    lines = [cells for a, cells in doc.rows if a["_table"] == "lines"]
    assert [c[0] for c in lines] == ["x", "y", "z"]
    for cells in lines:
        ln = results["lines"][cells[0]]
        assert int(cells[1]) == ln["points"] and int(cells[2]) == ln["used"]
        assert cells[3] == (", ".join(str(i) for i in ln["rejected"]) or "none")
        assert float(cells[4]) == pytest.approx(ln["rms_residual_mm"] * 1000, abs=0.005)
        assert float(cells[6]) == pytest.approx(ln["straightness_mm"]["lsq"] * 1000, abs=0.005)
        assert float(cells[7]) == pytest.approx(ln["straightness_mm"]["min_zone"] * 1000, abs=0.005)
    matrix_cells = [float(c) for a, cells in doc.rows if a["_table"] == "matrix" for c in cells]
    c = np.array(results["compensation"]["matrix"]).ravel()
    m = np.array(results["compensation"]["axes"]).ravel()
    assert np.allclose(matrix_cells, np.concatenate([c, m]), atol=0.5e-9)
    text = "".join(doc.text)
    assert "positive means obtuse" in text and "command the stage to C·r" in text
    assert "completed" in text and "75 of 75" in text


def test_report_is_rebuilt_byte_for_byte(demo_run: Path) -> None:
    first = {p.name: p.read_bytes() for p in demo_run.glob("fig-*.png")}
    assert main(["report", str(demo_run)]) == 0
    assert {p.name: p.read_bytes() for p in demo_run.glob("fig-*.png")} == first


def test_residuals_are_recomputed_when_results_lack_them(demo_run: Path) -> None:
    """An older results.json (no residuals, no straightness): same σ, η and straightness."""
    results = json.loads((demo_run / "results.json").read_text())
    trajs = {t.name: t for t in to_trajectories(read_samples(demo_run / "samples.csv"))}
    k = results["calibration"]["scale_factors"]
    factors = np.array([k["u"], k["v"], k["w"]])
    stripped = json.loads(json.dumps(results))
    for ln in stripped["lines"].values():
        del ln["residuals"], ln["straightness_mm"]
    for name, ln in results["lines"].items():
        mine = line_residuals(
            trajs[name], LineRecord.model_validate(stripped["lines"][name]), factors
        )
        assert np.allclose(mine.sigma_mm, ln["residuals"]["sigma_mm"], atol=1e-12)
        d_eta = (mine.eta_deg - np.array(ln["residuals"]["eta_deg"]) + 180) % 360 - 180
        assert np.abs(d_eta).max() < 1e-6
    (demo_run / "results.json").write_text(json.dumps(stripped))
    doc = parse(build_report(demo_run))
    check_figures(demo_run, doc, ["x", "y", "z"], n_3d=1)
    for a, cells in doc.rows:
        if a["_table"] == "lines":
            st = results["lines"][cells[0]]["straightness_mm"]
            assert float(cells[6]) == pytest.approx(st["lsq"] * 1000, abs=0.005)
            assert float(cells[7]) == pytest.approx(st["min_zone"] * 1000, abs=0.005)


def test_a_meta_field_of_the_wrong_type_is_bad_input_naming_it(
    demo_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = json.loads((demo_run / "results.json").read_text())
    results["meta"]["conditions"] = {"temperature_c": "warm"}
    (demo_run / "results.json").write_text(json.dumps(results))
    assert main(["report", str(demo_run)]) == 2
    assert "results.json: meta: conditions.temperature_c" in capsys.readouterr().err


def test_results_without_meta_get_the_traceability_rebuilt_from_the_run(demo_run: Path) -> None:
    """A results.json older than its meta: versions, files and times from the run's events."""
    results = json.loads((demo_run / "results.json").read_text())
    meta = results.pop("meta")
    (demo_run / "results.json").write_text(json.dumps(results))
    text = build_report(demo_run).read_text()
    assert meta["bench"]["sha256"] in text and meta["campaign"]["sha256"] in text
    assert meta["run"]["started_utc"] in text


# -- runs without results --------------------------------------------------------
def test_failed_run_gets_a_report_of_what_exists(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    campaign = yaml.safe_load((CONFIGS / "campaign-demo.yaml").read_text())
    bench = yaml.safe_load((CONFIGS / "bench-sim.yaml").read_text())
    # a sensor that goes out of range for good after 30 points × 8 reads
    bench["sim"]["faults"] = {"sensor_out_of_range_after_reads": 240}
    campaign["bench"] = bench
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(campaign))
    assert main(["run", "c.yaml"]) == 1
    (run,) = sorted((tmp_path / "runs").iterdir())
    assert not (run / "results.json").exists()
    acquired = len(read_samples(run / "samples.csv"))
    assert acquired == 30
    doc = parse(build_report(run))
    text = "".join(doc.text)
    assert "failed" in text and f"{acquired} of 75" in text
    stop = [json.loads(x) for x in (run / "events.jsonl").read_text().splitlines()][-1]
    assert stop["status"] == "failed" and stop["reason"] in text
    acq = {cells[0]: int(cells[1]) for a, cells in doc.rows if a["_table"] == "acquired"}
    assert acq == {"x": 25, "y": 5}
    assert "angles" not in doc.tables
    # what was measured is still drawn: the points, without lines
    (img,) = doc.images
    assert img["data-kind"] == "points-3d" and png_size(embedded(img)) == FIGURE_SIZE["points-3d"]


def test_killed_run_and_hostile_text_are_reported_escaped(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(CONFIGS / "campaign-demo.yaml", run / "campaign.yaml")
    (run / "events.jsonl").write_text(
        json.dumps({"t": "2026-01-01T00:00:00+00:00", "event": "start", "total_points": 75})
        + "\n"
        + json.dumps({"event": "fault", "device": "<img src=x onerror=alert(1)>", "error": "&"})
        + "\n"
        + '{"event": "torn'
    )
    (run / "samples.csv").write_text("not a samples file\n")
    html_text = build_report(run).read_text()
    assert "<img src=x" not in html_text and "&lt;img src=x onerror=alert(1)&gt;" in html_text
    doc = parse(run / "report.html")
    text = "".join(doc.text)
    assert "incomplete" in text and "no results.json" in text
    assert "0 of 75" in text and "not an orthod samples.csv" in text
    assert doc.images == []


def test_run_status_times_and_counts_events() -> None:
    # starts without their other fields: OtherEvents, read for what they say
    records = [
        {"t": "2026-01-01T00:00:00.000+00:00", "event": "start", "total_points": 6},
        {"t": "2026-01-01T00:00:01.000+00:00", "event": "correction"},
        {"t": "2026-01-01T00:00:02.000+00:00", "event": "correction"},
        {"t": "2026-01-01T00:00:03.000+00:00", "event": "resume_run", "total_points": 6},
        {"t": "2026-01-01T00:01:30.500+00:00", "event": "stop", "status": "completed"},
    ]
    events = [parse_event(r) for r in records]
    st = run_status(events, samples_count=6, last_time_s=12.5)
    assert (st.status, st.total_points, st.acquired, st.resumes) == ("completed", 6, 6, 1)
    assert st.wall_s == pytest.approx(90.5)
    assert st.counts["correction"] == 2


def test_a_stop_or_fault_that_does_not_fit_its_model_still_counts() -> None:
    records = [
        {"t": "2026-01-01T00:00:00.000+00:00", "event": "fault", "error": None, "index": 3},
        {"t": "2026-01-01T00:00:01.000+00:00", "event": "stop", "reason": "killed"},
    ]
    events = [parse_event(r) for r in records]
    assert all(isinstance(ev, OtherEvent) for ev in events)
    st = run_status(events, samples_count=0, last_time_s=None)
    assert (st.status, st.reason, st.ended) == ("unknown", "killed", records[1]["t"])
    assert st.faults == [events[0]]


def test_groups_are_found_by_name_prefix_before_an_axis_letter() -> None:
    names = ["g1x", "g1y", "g1z", "g2x", "g2y", "g2z", "ref-x", "ref-y", "lonely_z"]
    assert trajectory_groups(names) == {
        "g1": ["g1x", "g1y", "g1z"],
        "g2": ["g2x", "g2y", "g2z"],
        "ref": ["ref-x", "ref-y"],
    }
    assert trajectory_groups(["x", "y", "z"]) == {}


# -- the paper's Table 4 -------------------------------------------------------
def test_table4_directions_give_each_groups_angle_exactly() -> None:
    campaign = yaml.safe_load((CONFIGS / "campaign-paper-table4.yaml").read_text())
    trajs = {t["name"]: t for t in campaign["trajectories"]}
    assert list(trajs) == [f"g{g}{a}" for g in range(1, 7) for a in "xyz"]
    for g, theta in TABLE4_THETA.items():
        d = {a: np.array(trajs[g + a]["direction"], float) for a in "xyz"}
        for a, b in ("xy", "xz", "yz"):
            cos = d[a] @ d[b] / np.linalg.norm(d[a]) / np.linalg.norm(d[b])
            assert math.degrees(math.acos(cos)) == pytest.approx(theta, abs=1e-9)
        for a in "xyz":
            t = trajs[g + a]
            assert (t["points"], t["step_mm"]) == (25, 0.3)
            # centred on the bench's zero point (25, 25, 25) mm
            mid = np.array(t["start_mm"]) + 3.6 * d[a] / np.linalg.norm(d[a])
            assert np.allclose(mid, 25.0, atol=1e-4)


def test_table4_campaign_runs_all_six_groups_and_the_report_shows_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for f in CONFIGS.glob("*.yaml"):
        shutil.copy(f, tmp_path / f.name)
    monkeypatch.chdir(tmp_path)
    assert main(["check", "campaign-paper-table4.yaml"]) == 0
    run = run_campaign(tmp_path, monkeypatch, "campaign-paper-table4.yaml")
    results = json.loads((run / "results.json").read_text())
    names = [f"g{g}{a}" for g in range(1, 7) for a in "xyz"]
    assert list(results["lines"]) == names
    assert len(results["angles"]) == 18 * 17 // 2
    assert len(read_samples(run / "samples.csv")) == 18 * 25
    doc = parse(run / "report.html")
    rows = [(a, cells) for a, cells in doc.rows if a["_table"] == "groups"]
    assert [a["data-group"] for a, _ in rows] == [g for g in TABLE4_THETA for _ in range(3)]
    for a, cells in rows:
        g, pair = a["data-group"], a["data-pair"]
        rec = results["angles"][pair]
        assert pair[: len(g)] == g and cells[1] == f"{pair[:3]}–{pair[3:]}"
        assert float(cells[2]) == pytest.approx(TABLE4_THETA[g], abs=0.0005)
        assert float(cells[3]) == pytest.approx(rec["angle_deg"], abs=0.0005)
        err = rec["angle_deg"] - TABLE4_THETA[g]
        assert float(cells[4]) == pytest.approx(err, abs=0.0006)
        # an orthogonal stage with 10 µm sensors: the paper's Table 4 saw up to 0.245°
        assert abs(err) < 4 * rec["u_deg"] and rec["U_deg"] < 0.07
    # the certificate lists (and the headline names) only each group's own pairs
    own = {g + a + g + b for g in TABLE4_THETA for a, b in ("xy", "xz", "yz")}
    cert = [a["data-pair"] for a, _ in doc.rows if a["_table"] == "certificate"]
    assert 0 < len(cert) <= 12 and set(cert) <= own
    worst = max(own, key=lambda p: abs(results["angles"][p]["deviation_deg"]))
    assert cert[0] == worst
    assert f"worst pair {worst}:" in (run / "report.html").read_text(encoding="utf-8")
    summary = {cells[0]: float(cells[2]) for a, cells in doc.rows if a["_table"] == "group-summary"}
    assert list(summary) == list(TABLE4_THETA)
    check_figures(run, doc, names, n_3d=6)
