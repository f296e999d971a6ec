"""report.html in headless Chromium: it renders, the headline is the first heading and
on the first screen, and printed the certificate is one A4 page before the details.

Uses the shared headless-Chromium fixture (``browser_page``, tests/browser.py):
skipped, or failed under ``ORTHOD_REQUIRE_BROWSER=1``, without it."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest
import yaml
from browser import BrowserPage

from orthod.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
A4_MM = (210.0, 297.0)
MARGIN_MM = 12.0  # the report's @page margin
PX_PER_MM = 96 / 25.4


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("browser")
    for f in CONFIGS.glob("*.yaml"):
        shutil.copy(f, tmp / f.name)
    campaign = yaml.safe_load((tmp / "campaign-demo.yaml").read_text())
    campaign["meta"] = {"operator": "A. Metrologist", "temperature_c": 20.1}
    (tmp / "c.yaml").write_text(yaml.safe_dump(campaign))
    mp = pytest.MonkeyPatch()
    try:
        mp.chdir(tmp)
        assert main(["run", "c.yaml"]) == 0
    finally:
        mp.undo()
    (run,) = sorted((tmp / "runs").iterdir())
    return run / "report.html"


def _pages(pdf: bytes) -> int:
    return len(re.findall(rb"/Type\s*/Page[^s]", pdf))


def test_report_renders_with_the_headline_first_and_on_the_first_screen(
    browser_page: BrowserPage, report: Path
) -> None:
    page = browser_page.page  # 1280 × 800
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(report.as_uri())
    first = page.evaluate(
        "() => { const h = document.querySelector('h1,h2,h3,h4,h5,h6');"
        " return {id: h.id, text: h.innerText}; }"
    )
    assert first["id"] == "headline"
    assert "NOT ORTHOGONAL" in first["text"] and "worst pair xy" in first["text"]
    assert "bench-sim" in first["text"]
    box = page.locator("#headline").bounding_box()
    assert box is not None and box["y"] + box["height"] <= 800
    # the squareness table is on the first screen too
    row = page.locator('table.certificate tr[data-pair="xy"]').bounding_box()
    assert row is not None and row["y"] + row["height"] <= 800
    # every figure decoded (embedded PNGs)
    widths = page.evaluate("() => [...document.images].map(i => i.naturalWidth)")
    assert len(widths) == 7 and all(w > 0 for w in widths)
    assert errors == []
    browser_page.shot("report-first-screen", full_page=False)


def test_printed_the_certificate_is_one_a4_page_and_the_details_follow(
    browser_page: BrowserPage, report: Path
) -> None:
    page = browser_page.page
    page.goto(report.as_uri())
    page.emulate_media(media="print")
    whole = page.pdf(format="A4", print_background=True)
    n_whole = _pages(whole)
    assert n_whole >= 2
    # the certificate alone is one page ...
    page.add_style_tag(content="#details, ul.note { display: none !important; }")
    assert _pages(page.pdf(format="A4")) == 1
    # ... and fits the printable area of A4 as laid out for print
    width_px = (A4_MM[0] - 2 * MARGIN_MM) * PX_PER_MM
    height_px = (A4_MM[1] - 2 * MARGIN_MM) * PX_PER_MM
    page.set_viewport_size({"width": round(width_px), "height": round(height_px)})
    box = page.locator("#certificate").bounding_box()
    assert box is not None and box["height"] <= height_px
    scroll_w = page.evaluate("document.getElementById('certificate').scrollWidth")
    assert scroll_w <= width_px + 1
    # the details start on a page of their own: without the certificate, one page less
    page.add_style_tag(
        content="#details { display: block !important; } #certificate { display: none; }"
    )
    assert _pages(page.pdf(format="A4")) == n_whole - 1
