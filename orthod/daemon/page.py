"""The operator's page (docs/reference.md §10) and the calls it needs beyond docs/reference.md §8.

- ``GET /`` and ``GET /static/{name}``: the page, from package data
  (``orthod/daemon/static``); no build step, nothing fetched from elsewhere
  (its Content-Security-Policy allows only this origin). Public: the page
  holds no data; every call it makes carries the token.
- ``GET /v1/readings/stream?hz=``: live readings (:mod:`orthod.daemon.readings`).
- ``GET /v1/bench``: what the page draws readings against — each sensor's
  range and mid-range target (mm), the stage travel (mm, machine
  coordinates), which devices the bench has.
- ``GET /v1/campaigns``, ``GET /v1/campaigns/{file}``: the campaign files
  directly inside ``--campaigns-dir`` (nothing else, nothing below it).
- ``POST /v1/check``: ``orthod check`` of a campaign body on the daemon's
  bench — the plan, the predicted duration, and the reasons a run would be
  refused; moves nothing.
- ``GET /v1/history``: every run with its verdict and angle deviations
  (from its results.json) and which of its files exist.
- ``GET /v1/runs/{id}/estimate``: the live analysis of the points so far
  (the real estimator on the complete rows of samples.csv, closed-form
  uncertainty), computed once per new row however many pages ask.
- ``GET /v1/runs/{id}/files/{name}``: a file of a run directory, read-only
  (report.html, results.json, samples.csv …); a name that is not a plain
  file directly inside that run's directory is a 404 that names no path.

Every answer of the daemon carries ``Cache-Control: no-store`` (a second
user of the browser finds nothing in its cache).
"""

from __future__ import annotations

import asyncio
import json
import re
import threading
from collections.abc import Awaitable, Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import FastAPI, HTTPException, Query, Request, params
from fastapi.responses import Response, StreamingResponse
from starlette.types import Message, Receive, Scope, Send

from drivers.base import AXES
from orthod.campaign.live import CENTRED_FRACTION, NEAR_LIMIT_FRACTION, sensor_ranges
from orthod.daemon.core import Daemon
from orthod.daemon.errors import Conflict, Invalid, NotFound
from orthod.daemon.intake import parse_campaign_body
from orthod.daemon.readings import DEFAULT_HZ, MAX_HZ, ReadingsHub

#: campaign files the page may list and load from --campaigns-dir
CAMPAIGN_SUFFIXES = (".yaml", ".yml", ".json")
#: a run file name: no separators, no leading dot
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,200}$")
MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".json": "application/json",
    ".jsonl": "application/x-ndjson",
    ".csv": "text/csv; charset=utf-8",
    ".yaml": "application/yaml",
    ".yml": "application/yaml",
    ".png": "image/png",
    ".svg": "image/svg+xml",
    ".txt": "text/plain; charset=utf-8",
}
PAGE_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
    "connect-src 'self'; form-action 'none'; base-uri 'none'; frame-ancestors 'none'"
)


class NoStore:
    """ASGI middleware: ``Cache-Control: no-store`` and ``nosniff`` on every answer."""

    def __init__(self, app: Callable[..., Awaitable[None]]) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_no_store(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = [
                    (k, v)
                    for k, v in message.get("headers", [])
                    if k.lower() not in (b"cache-control", b"x-content-type-options")
                ]
                headers += [
                    (b"cache-control", b"no-store"),
                    (b"x-content-type-options", b"nosniff"),
                ]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_no_store)


def _static_files() -> dict[str, bytes]:
    """The page's files, read once from package data."""
    root = resources.files("orthod.daemon") / "static"
    out = {}
    for entry in root.iterdir():
        if entry.is_file() and _SAFE_NAME.match(entry.name):
            out[entry.name] = entry.read_bytes()
    return out


def _media_type(name: str) -> str:
    return MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")


def bench_document(daemon: Daemon, campaigns_dir: Path | None) -> dict[str, Any]:
    """``GET /v1/bench``."""
    bench = daemon.bench
    return {
        "name": daemon.bench_cfg.name,
        "simulated": daemon.bench_cfg.sim is not None,
        "sensors": (
            {k: r.to_json() for k, r in sensor_ranges(daemon.bench_cfg).items()}
            if bench.sensors is not None
            else None
        ),
        # where the page's gauges turn "centred" and "near the limit" (orthod.campaign.live)
        "centred_fraction": CENTRED_FRACTION,
        "near_limit_fraction": NEAR_LIMIT_FRACTION,
        "encoders": list(AXES) if bench.encoders is not None else None,
        "stage": (
            {"travel_mm": {k: list(v) for k, v in daemon.travel_mm().items()}}
            if bench.stage is not None
            else None
        ),
        "campaigns_dir": campaigns_dir is not None,
    }


class CampaignsDir:
    """The campaign files directly inside ``--campaigns-dir`` (None: no such option)."""

    def __init__(self, path: Path | None) -> None:
        self.path = None if path is None else Path(path).resolve()

    def names(self) -> list[str]:
        if self.path is None or not self.path.is_dir():
            return []
        return sorted(
            p.name
            for p in self.path.iterdir()
            if p.suffix.lower() in CAMPAIGN_SUFFIXES
            and _SAFE_NAME.match(p.name)
            and p.is_file()
            and p.resolve().parent == self.path  # a symlink out of the directory is not listed
        )

    def read(self, name: str) -> bytes:
        if self.path is None:
            raise NotFound("the daemon has no --campaigns-dir")
        if name not in self.names():
            raise NotFound(f"no campaign file {name!r} in --campaigns-dir")
        return (self.path / name).read_bytes()


#: planned points one ``POST /v1/check`` may ask for: planning costs ~70 µs of CPU
#: a point, so this bounds a check to under a second (a campaign of 32 × 3125
#: points, the most a campaign file may have, took 7 s)
MAX_CHECK_POINTS = 10_000


def refuse_large_check(data: Any) -> None:
    """422 for a check of more than :data:`MAX_CHECK_POINTS` points, counted from the
    body before anything is validated or planned (each trajectory's ``points`` or
    ``positions_mm``, times ``acquisition.passes``)."""
    if not isinstance(data, dict) or not isinstance(data.get("trajectories"), list):
        return  # validation says what is wrong with it
    passes = (data.get("acquisition") or {}) if isinstance(data.get("acquisition"), dict) else {}
    npasses = passes.get("passes", 1)
    npasses = npasses if isinstance(npasses, int) and 1 <= npasses <= 2 else 1
    total = 0
    for t in data["trajectories"]:
        if not isinstance(t, dict):
            continue
        n = t.get("points", 0)
        if isinstance(t.get("positions_mm"), list):
            n = len(t["positions_mm"])
        if isinstance(n, int) and not isinstance(n, bool) and n > 0:
            total += n * npasses
    if total > MAX_CHECK_POINTS:
        raise Invalid(
            f"the campaign plans {total} points; POST /v1/check plans at most "
            f"{MAX_CHECK_POINTS} per request (use `orthod check` for larger ones)",
            problems=[{"path": "trajectories", "line": None, "reason": "too many points"}],
        )


def check_document(daemon: Daemon, data: Any) -> dict[str, Any]:
    """``POST /v1/check``: the plan of a submission on the daemon's bench; moves nothing.

    The same validation as ``POST /v1/runs`` (422 naming the field for a
    campaign that does not validate; a ``compensation`` key plans a
    verification run through that run's C). A valid campaign that cannot run
    answers 200 with ``ok: false``, its plan, and each problem with its field path.
    """
    from orthod.campaign.problems import problem_bodies
    from orthod.daemon.intake import plan_submission

    # the same validation and plan as a submission, so a check that says
    # "can run" is never refused by POST /v1/runs
    data, comp = daemon.split_compensation(data)
    refuse_large_check(data)
    sub = plan_submission(data, daemon.bench_cfg, comp.command_for if comp else None)
    campaign, plan, ignored_bench = sub.loaded.campaign, sub.plan, sub.ignored_bench
    warnings = [w.message for w in plan.warnings]
    if ignored_bench:
        warnings.append(
            f"the campaign's bench key is ignored: it runs on the daemon's bench "
            f"{daemon.bench_cfg.name!r}"
        )
    return {
        "ok": not plan.problems,
        "name": campaign.name,
        "bench": daemon.bench_cfg.name,
        "trajectories": [
            {
                "name": t.name,
                "points": len(t.points),
                "first_mm": list(t.points[0].target),
                "last_mm": list(t.points[-1].target),
                "approach_mm": None if t.approach is None else list(t.approach.target),
            }
            for t in plan.trajectories
        ],
        "total_points": plan.total_points,
        "duration_s": plan.duration_s,
        "until": campaign.acquisition.until,
        "looks": campaign.acquisition.looks_planned if campaign.acquisition.decided else None,
        "notes": list(plan.notes),
        "warnings": warnings,
        "problems": problem_bodies(plan.problems, with_line=False),
    }


class RunFiles:
    """Read-only access to files of run directories, and what the page shows of them."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self._lock = threading.Lock()
        self._summaries: dict[str, tuple[tuple[int, int], dict[str, Any]]] = {}
        self._estimates: dict[str, tuple[tuple[int, int], dict[str, Any]]] = {}

    def run_dir(self, run_id: str) -> Path:
        try:
            return self.daemon.run_dir(run_id)
        except NotFound:
            raise NotFound(f"no run {run_id!r}") from None  # without the runs directory's path

    def file(self, run_id: str, name: str) -> Path:
        """A plain file directly inside the run's directory; 404 otherwise."""
        missing = NotFound(f"run {run_id!r} has no file {name!r}")
        if not _SAFE_NAME.match(name):
            raise missing
        run_dir = self.run_dir(run_id).resolve()
        path = run_dir / name
        try:
            real = path.resolve(strict=True)
        except (OSError, RuntimeError):
            raise missing from None
        if real.parent != run_dir or not real.is_file():
            raise missing
        return real

    @staticmethod
    def _key(path: Path) -> tuple[int, int] | None:
        try:
            st = path.stat()
        except OSError:
            return None
        return (st.st_mtime_ns, st.st_size)

    def summary(self, rec: dict[str, Any]) -> dict[str, Any]:
        """A run record with its verdict, angle deviations and files."""
        run_dir = self.run_dir(rec["id"])
        results = run_dir / "results.json"
        key = self._key(results)
        doc: dict[str, Any] = {**rec, "verdict": None, "angles": {}, "compensation": False}
        doc["files"] = [
            n for n in ("report.html", "results.json", "samples.csv") if (run_dir / n).is_file()
        ]
        if key is None:
            return doc
        with self._lock:
            cached = self._summaries.get(rec["id"])
        if cached is None or cached[0] != key:
            try:
                res = json.loads(results.read_text(encoding="utf-8"))
                part = {
                    "verdict": res.get("verdict"),
                    "angles": {
                        pair: {
                            k: a.get(k) for k in ("angle_deg", "deviation_deg", "U_deg", "verdict")
                        }
                        for pair, a in (res.get("angles") or {}).items()
                    },
                    "compensation": bool((res.get("compensation") or {}).get("matrix")),
                }
            except (OSError, ValueError, AttributeError):
                part = {"verdict": None, "angles": {}, "compensation": False}
            cached = (key, part)
            with self._lock:
                self._summaries[rec["id"]] = cached
        return {**doc, **cached[1]}

    def estimate(self, run_id: str) -> dict[str, Any]:
        """The analysis of the run's complete rows so far (see module doc)."""
        run_dir = self.run_dir(run_id)
        samples = run_dir / "samples.csv"
        key = self._key(samples)
        if key is None:
            return {"run": run_id, "rows": 0, "lines": {}, "angles": {}, "verdict": None}
        with self._lock:
            cached = self._estimates.get(run_id)
        if cached is not None and cached[0] == key:
            return cached[1]
        doc = _live_analysis(run_dir)
        doc["run"] = run_id
        with self._lock:
            self._estimates[run_id] = (key, doc)
        return doc


def _live_analysis(run_dir: Path) -> dict[str, Any]:
    """Lines, σ/η residuals and angles of the complete rows so far (closed-form U)."""
    import yaml

    from orthod.campaign.reanalysis import analyze_partial
    from orthod.config import campaign_from_data
    from orthod.errors import OrthodError
    from orthod.store import read_samples, to_trajectories

    analysis = None
    try:
        stored = yaml.safe_load((run_dir / "campaign.yaml").read_text(encoding="utf-8"))
        stored = {k: v for k, v in stored.items() if k != "bench"}
        analysis = campaign_from_data(stored, source="campaign.yaml").analysis
        # Monte Carlo on every new point would cost the bench's CPU; the final
        # results use the campaign's own method.
        unc = analysis.uncertainty.model_copy(update={"method": "closed-form"})
        analysis = analysis.model_copy(update={"uncertainty": unc})
    except (OSError, AttributeError, ValueError, OrthodError):
        analysis = None
    try:
        samples = read_samples(run_dir / "samples.csv")
        results = analyze_partial(to_trajectories(samples), analysis)
    except (OrthodError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return {"rows": 0, "lines": {}, "angles": {}, "verdict": None, "reason": str(exc)}
    lines = {
        name: {
            "points": line.points,
            "used": line.used,
            "rms_residual_mm": line.rms_residual_mm,
            "residuals": {
                "index": line.residuals.index,
                "sigma_mm": line.residuals.sigma_mm,
                "eta_deg": line.residuals.eta_deg,
            }
            if line.residuals is not None
            else None,
            "point_mm": line.point_mm,
            "direction": line.direction,
        }
        for name, line in results.lines.items()
    }
    angles = {
        pair: {
            "angle_deg": a.angle_deg,
            "deviation_deg": a.deviation_deg,
            "U_deg": a.U_deg,
            "verdict": a.verdict,
        }
        for pair, a in results.angles.items()
    }
    doc: dict[str, Any] = {
        "rows": len(samples),
        "lines": lines,
        "angles": angles,
        "verdict": results.verdict,
        "incomplete": results.incomplete or {},
    }
    if results.reason:
        doc["reason"] = results.reason
    return doc


async def _body_data(request: Request) -> Any:
    body = await request.body()
    ctype = request.headers.get("content-type", "")
    return await asyncio.to_thread(parse_campaign_body, body, ctype)


def add_page(
    app: FastAPI,
    daemon: Daemon,
    *,
    read_auth: Sequence[params.Depends],
    write_auth: Sequence[params.Depends],
    campaigns_dir: Path | None = None,
) -> None:
    """Register the page and its calls on the daemon's app (see module doc)."""
    static = _static_files()
    campaigns = CampaignsDir(campaigns_dir)
    files = RunFiles(daemon)
    hubs: list[ReadingsHub] = []  # made on the event loop, at the first stream
    # one plan at a time: concurrent checks share one core instead of all of them
    check_lock = asyncio.Lock()

    @app.get("/", include_in_schema=False)
    async def page() -> Response:
        return Response(
            static["index.html"],
            media_type="text/html; charset=utf-8",
            headers={"Content-Security-Policy": PAGE_CSP, "Referrer-Policy": "no-referrer"},
        )

    @app.get("/static/{name}", include_in_schema=False)
    async def static_file(name: str) -> Response:
        if name not in static or name == "index.html":
            raise HTTPException(404, f"no file {name!r}")
        return Response(static[name], media_type=_media_type(name))

    @app.get("/v1/readings/stream", dependencies=read_auth)
    async def readings_stream(
        hz: float = Query(DEFAULT_HZ, gt=0, le=MAX_HZ, description="readings per second"),
    ) -> StreamingResponse:
        """Server-sent live readings: ``reading`` documents (as ``GET /v1/readings``)
        at up to ``hz`` while idle; the active campaign's ``sample`` points while one runs."""
        if not hubs:
            hubs.append(ReadingsHub(daemon))
        return StreamingResponse(
            hubs[0].stream(hz),
            media_type="text/event-stream",
            headers={"X-Accel-Buffering": "no"},
        )

    @app.get("/v1/bench", dependencies=read_auth)
    async def bench() -> dict[str, Any]:
        """The bench's sensors (range, mid-range target, mm), encoders and stage travel."""
        return bench_document(daemon, campaigns_dir)

    @app.get("/v1/campaigns", dependencies=read_auth)
    async def list_campaigns() -> dict[str, Any]:
        """Campaign files directly inside --campaigns-dir."""
        return {"campaigns": await asyncio.to_thread(campaigns.names)}

    @app.get("/v1/campaigns/{name}", dependencies=read_auth)
    async def get_campaign(name: str) -> Response:
        """One campaign file of --campaigns-dir, as it is."""
        data = await asyncio.to_thread(campaigns.read, name)
        return Response(data, media_type=_media_type(name))

    @app.post(
        "/v1/check",
        dependencies=write_auth,
        responses={422: {"description": "bad campaign"}},
    )
    async def check(request: Request) -> dict[str, Any]:
        """``orthod check`` of a campaign (YAML or JSON body) on this bench; moves nothing.

        409 while a run is active (decided before the body is read or parsed: a
        plan is CPU work that would slow the run); 422 for more than
        ``MAX_CHECK_POINTS`` planned points; one check at a time."""
        try:
            daemon.refuse_if_busy()
        except Conflict as exc:
            raise Conflict(
                f"{exc.detail}: POST /v1/check plans campaigns while no run is active",
                **exc.extra,
            ) from None
        data = await _body_data(request)
        async with check_lock:
            return await asyncio.to_thread(check_document, daemon, data)

    @app.get("/v1/history", dependencies=read_auth)
    async def history() -> list[dict[str, Any]]:
        """Every run, newest first, with its verdict, angle deviations and files."""

        def build() -> list[dict[str, Any]]:
            out = []
            for rec in reversed(daemon.list_runs()):
                try:
                    out.append(files.summary(rec))
                except NotFound:  # removed meanwhile
                    continue
            return out

        return await asyncio.to_thread(build)

    @app.get("/v1/runs/{run_id}/estimate", dependencies=read_auth)
    async def estimate(run_id: str) -> dict[str, Any]:
        """The run's lines, σ/η residuals and angles from its points so far."""
        return await asyncio.to_thread(files.estimate, run_id)

    @app.get("/v1/runs/{run_id}/files/{name}", dependencies=read_auth)
    async def run_file(run_id: str, name: str) -> Response:
        """A file of the run's directory (report.html, results.json, …), read-only."""
        path = await asyncio.to_thread(files.file, run_id, name)
        data = await asyncio.to_thread(path.read_bytes)
        return Response(data, media_type=_media_type(name))
