"""A real browser for the tests: Debian's ``chromium`` driven by Playwright for Python.

Fixtures (registered in conftest.py):

- ``browser_page``: a fresh Playwright page (its own new user-data directory,
  so no storage or cache is shared between tests) in headless Chromium.
  ``browser_page.shot(name)`` saves a screenshot in the test's tmp_path.
- ``orthod_serve``: a factory starting a real ``orthod serve`` (child
  process) on the simulated bench — virtual clock, stage at home where every
  sensor reads mid-range — on an ephemeral loopback port, with
  ``--campaigns-dir`` holding a small demo campaign. Keyword arguments
  change ``sim.`` keys (dotted) and add a token.
- ``orthod_page``: both, the page opened on the daemon's ``GET /``.

Without ``/usr/bin/chromium`` or the ``playwright`` package the tests skip
saying how to install them; with ``ORTHOD_REQUIRE_BROWSER=1`` (``.ci/run``
sets it) they fail instead. The browser is never downloaded: Playwright is
pointed at Debian's executable (``playwright install`` is not used).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import yaml
from benchfiles import SHIPPED_SIM_BENCH, sim_bench
from serve_process import ServeProcess

from orthod.daemon.client import DaemonClient

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path(os.environ.get("ORTHOD_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
INSTALL_HINT = (
    "browser tests need Debian's chromium and Playwright for Python: "
    "`apt-get install -y chromium` and `pip install -e '.[test]'` "
    "(Playwright drives /usr/bin/chromium; do not run `playwright install`)"
)
#: the desktop the page is designed for (docs/reference.md §10: readable at 1280×800)
VIEWPORT = {"width": 1280, "height": 800}
TABLET = {"width": 820, "height": 1180}
#: how long a browser expectation waits before failing (ms)
EXPECT_MS = 20_000


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if importlib.util.find_spec("playwright") is None:
        return f"the playwright package is not installed; {INSTALL_HINT}"
    if not (CHROMIUM.is_file() and os.access(CHROMIUM, os.X_OK)):
        return f"{CHROMIUM} is missing; {INSTALL_HINT}"
    return None


def _need_browser() -> None:
    why = browser_missing()
    if why is None:
        return
    if os.environ.get("ORTHOD_REQUIRE_BROWSER") == "1":
        pytest.fail(why)
    pytest.skip(why)


@pytest.fixture(scope="session")
def _playwright() -> Iterator[Any]:
    _need_browser()
    from playwright.sync_api import expect, sync_playwright

    expect.set_options(timeout=EXPECT_MS)
    with sync_playwright() as pw:
        yield pw


@dataclass
class BrowserPage:
    """One page in a fresh headless Chromium; ``page`` is Playwright's Page."""

    page: Any
    context: Any
    shots: Path
    taken: list[Path] = field(default_factory=list)

    def shot(self, name: str, *, full_page: bool = True) -> Path:
        """A PNG screenshot of the page now, in the test's tmp_path/screens."""
        path = self.shots / f"{len(self.taken):02d}-{name}.png"
        self.page.screenshot(path=str(path), full_page=full_page)
        self.taken.append(path)
        return path


@pytest.fixture
def browser_page(_playwright: Any, tmp_path: Path) -> Iterator[BrowserPage]:
    """A fresh page (new profile: no storage, cache or cookies from elsewhere)."""
    profile = Path(tempfile.mkdtemp(prefix="orthod-chromium-"))
    context = _playwright.chromium.launch_persistent_context(
        str(profile),
        executable_path=str(CHROMIUM),
        headless=True,
        args=CHROMIUM_ARGS,
        viewport=VIEWPORT,
        accept_downloads=False,
    )
    context.set_default_timeout(EXPECT_MS)
    shots = tmp_path / "screens"
    shots.mkdir(exist_ok=True)
    try:
        page = context.pages[0] if context.pages else context.new_page()
        yield BrowserPage(page, context, shots)
    finally:
        context.close()
        shutil.rmtree(profile, ignore_errors=True)


# -- the daemon ----------------------------------------------------------------
#: a small campaign: three lines of 6 points, quick on the virtual clock
SMALL_CAMPAIGN = {
    "name": "small",
    "trajectories": [
        {"name": "x", "direction": "x", "start_mm": [23.5, 25, 25], "step_mm": 0.6, "points": 6},
        {"name": "y", "direction": "y", "start_mm": [25, 23.5, 25], "step_mm": 0.6, "points": 6},
        {"name": "z", "direction": "z", "start_mm": [25, 25, 23.5], "step_mm": 0.6, "points": 6},
    ],
    "acquisition": {"settle_s": 0.2, "samples_per_point": 4},
}


@dataclass
class Daemon:
    """A running ``orthod serve``: ``url``, an API ``client``, its directories."""

    proc: ServeProcess
    url: str
    client: DaemonClient
    runs_dir: Path
    campaigns_dir: Path
    bench_file: Path


def sim_bench_file(path: Path, **changes: Any) -> Path:
    """configs/bench-sim.yaml with the stage at home mid-range and ``sim.`` keys changed."""
    changes = {"stage.home_mm": [25.0, 25.0, 25.0], "time_scale": 0, **changes}
    return sim_bench(path.parent, path.name, source=SHIPPED_SIM_BENCH, **changes)


@pytest.fixture
def orthod_serve(tmp_path: Path) -> Iterator[Callable[..., Daemon]]:
    """Factory: ``orthod_serve(token=None, campaigns=None, **sim_changes)`` → Daemon.

    ``campaigns``: {file name: campaign mapping} for --campaigns-dir (default:
    small.yaml, :data:`SMALL_CAMPAIGN`). Stopped (SIGTERM) after the test.
    """
    started: list[ServeProcess] = []

    def start(
        *, token: str | None = None, campaigns: dict[str, dict] | None = None, **changes: Any
    ) -> Daemon:
        n = len(started)
        base = tmp_path / f"daemon{n}"
        base.mkdir()
        bench = sim_bench_file(
            base / "bench.yaml", **{k.replace("__", "."): v for k, v in changes.items()}
        )
        cdir = base / "campaigns"
        cdir.mkdir()
        for name, doc in (campaigns or {"small.yaml": SMALL_CAMPAIGN}).items():
            (cdir / name).write_text(yaml.safe_dump(doc, sort_keys=False))
        extra = ["--campaigns-dir", str(cdir)]
        if token is not None:
            token_file = base / "token"
            token_file.write_text(token + "\n")
            token_file.chmod(0o600)
            extra += ["--token-file", str(token_file)]
        proc = ServeProcess(bench, base / "runs", *extra, token=token, cwd=base)
        started.append(proc)
        proc.wait_ready()
        return Daemon(proc, proc.url, proc.client, base / "runs", cdir, bench)

    yield start
    for proc in started:
        proc.terminate()


@dataclass
class OrthodPage(BrowserPage):
    daemon: Daemon | None = None


@pytest.fixture
def orthod_page(
    orthod_serve: Callable[..., Daemon], browser_page: BrowserPage
) -> Callable[..., OrthodPage]:
    """Factory: start a daemon (same arguments as ``orthod_serve``), open its page.

    (The browser is set up after the daemon, so it closes first: the daemon
    then stops without open streams.)"""

    def open_page(**kw: Any) -> OrthodPage:
        daemon = orthod_serve(**kw)
        page = OrthodPage(
            browser_page.page, browser_page.context, browser_page.shots, browser_page.taken, daemon
        )
        page.page.goto(daemon.url + "/")
        return page

    return open_page
