"""The operator's page: "Apply to the controller" on a completed run (issue 21).

A real ``orthod serve`` on a simulated Klipper bench (the Moonraker emulator
in this process), the page in headless chromium (tests/browser.py).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml
from benchfiles import demo_campaign
from browser import OrthodPage
from serve_process import ServeProcess

from orthod.machine.transform import load_compensation
from sim_backends.config import SimConfig
from sim_backends.wire.bench import WireBench

pytestmark = pytest.mark.browser
ROOT = Path(__file__).resolve().parents[1]


def test_apply_to_the_controller_shows_before_and_after(
    tmp_path: Path, browser_page, cli, monkeypatch: pytest.MonkeyPatch
) -> None:
    from playwright.sync_api import expect

    monkeypatch.chdir(tmp_path)
    campaign = demo_campaign(tmp_path, ROOT / "configs" / "bench-sim.yaml", "measured", points=5)
    assert cli("run", str(campaign))[0] == 0
    (run,) = (tmp_path / "runs" / "measured").iterdir()
    runs = tmp_path / "d-runs"
    runs.mkdir()
    shutil.copytree(run, runs / run.name)
    sim = yaml.safe_load((ROOT / "configs" / "bench-sim.yaml").read_text())["sim"]
    sim["stage"]["controller"] = "klipper"
    wire = WireBench(SimConfig.model_validate(sim), name="klipper").start()
    proc = None
    try:
        bench = tmp_path / "klipper-bench.yaml"
        bench.write_text(yaml.safe_dump(wire.bench_dict(), sort_keys=False))
        proc = ServeProcess(bench, runs, cwd=tmp_path)
        proc.wait_ready()
        p = OrthodPage(
            browser_page.page, browser_page.context, browser_page.shots, browser_page.taken
        )
        p.page.goto(proc.url + "/")
        row = p.page.locator(f"#history-table tr[data-run='{run.name}']")
        button = row.get_by_role("button", name="Apply to the controller")
        expect(button).to_be_visible()
        button.click()
        status = row.get_by_role("status")
        expect(status).to_contain_text("in force now")
        f = load_compensation(run).factors()
        text = status.inner_text()
        assert text.startswith("before: none;")
        assert f"xy {f.xy:+.9f}" in text and f"yz {f.yz:+.9f}" in text
        assert wire.klipper.host_state.skew == pytest.approx(f.as_dict(), abs=1e-9)
        applied = json.loads((runs / run.name / "applied_to_controller.json").read_text())
        assert applied["profile"] in text
        p.shot("applied")
    finally:
        if proc is not None:
            proc.terminate()
        wire.stop()
