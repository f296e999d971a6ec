"""The HTTP JSON API of ``orthod serve`` (docs/reference.md §8), as a FastAPI application.

Handlers read the daemon's state or queue work to its bench worker and await
the result; none of them touches a device. OpenAPI docs are at ``/docs``.

Authentication: with a token, every mutating call needs
``Authorization: Bearer <token>`` (else 401), and so does every read call
unless ``public_read``. ``/docs`` and ``/openapi.json`` stay public.

Before any route, :class:`orthod.daemon.guard.RequestGuard` refuses
requests naming another Host (400), made by another site's page (403),
with a body that is not YAML or JSON (415), too large (413,
:data:`MAX_BODY_BYTES`) or too slow (408). A body that is not valid JSON or
YAML is a 400; a campaign that does not validate is a 422 whose
``problems`` name each field path. Parsing and validation run in worker
threads, never on the event loop.
"""

from __future__ import annotations

import asyncio
import hmac
import json
from collections.abc import AsyncIterator, Callable, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any, Literal, TypeVar

from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, ConfigDict, Field, SerializerFunctionWrapHandler, model_serializer

from orthod.daemon.core import Daemon
from orthod.daemon.errors import DaemonError, HardwareFailed
from orthod.daemon.feed import END, OVERFLOW, FeedItem
from orthod.daemon.guard import BODY_TIMEOUT_S, RequestGuard
from orthod.daemon.intake import parse_campaign_body
from orthod.daemon.page import NoStore, add_page
from orthod.daemon.runs import RunState
from orthod.errors import OrthodError
from orthod.store import Sample, read_run_events, read_samples

#: a campaign is a few kB; anything near this is not one
MAX_BODY_BYTES = 1024 * 1024
#: how long a reading or a move may take before the handler gives up waiting (s)
HARDWARE_TIMEOUT_S = 300.0
#: how long an abort waits for the run to end before answering (s)
ABORT_WAIT_S = 10.0
SSE_KEEPALIVE_S = 15.0
#: a stream writes at most once per this interval (s): events wait at most this long
SSE_COALESCE_S = 0.1


# -- response and request models (they are the OpenAPI docs) -------------------
class ProgressOut(BaseModel):
    done: int = Field(description="points acquired")
    total: int = Field(description="points planned (until: decided: the planned maximum)")
    may_end_early: bool | None = Field(
        None,
        description="present (true) for a campaign with until: decided: the run ends once "
        "every pair is decided, possibly before total",
    )

    @model_serializer(mode="wrap")
    def _only_when_early(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        out: dict[str, Any] = handler(self)
        if out.get("may_end_early") is None:
            out.pop("may_end_early", None)
        return out


class StatusOut(BaseModel):
    state: Literal["idle", "running", "paused", "error"]
    run: str | None = Field(description="id of the active run")
    progress: ProgressOut
    error: str | None = Field(None, description="why the state is error")


class RunOut(BaseModel):
    id: str = Field(description="the run directory's name under --runs-dir")
    state: RunState
    progress: ProgressOut
    created: str = Field(description="UTC, ISO 8601")
    name: str = Field(description="the campaign's name")
    reason: str = Field("", description="why a run failed or was aborted")


class SubmitOut(BaseModel):
    id: str


class MoveIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    to_mm: tuple[float, float, float] = Field(description="target, mm")
    frame: Literal["stage", "orthogonal"] = Field(
        "stage",
        description="stage: machine coordinates. orthogonal: r in O-XGH of the "
        "compensation run (origin at the stage's machine zero); the stage command is C·r",
    )
    compensation: str | None = Field(
        None, description="id of a run whose results.json holds compensation.matrix C"
    )


class MoveOut(BaseModel):
    frame: str
    to_mm: list[float]
    compensation: str | None
    command_mm: list[float] = Field(description="stage command sent (machine coordinates, mm)")
    in_position: bool = Field(description="encoders within 0.001 mm of the command on every axis")
    corrections: int = Field(description="closed-loop correction moves made")
    error_mm: list[float] | None = Field(description="command − encoders after the move")
    encoders: dict[str, float] | None
    stage: dict[str, float]


class CompensationIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    run: str = Field(description="id of a completed run whose results.json holds a compensation")
    profile: str | None = Field(None, description="profile name (default orthod_<run id>)")
    save: bool = Field(
        False, description="SAVE_CONFIG: keep it in printer.cfg (Klipper restarts, homing lost)"
    )


class CompensationOut(BaseModel):
    controller: str = Field(description="the bench's stage driver (klipper)")
    profile: str
    in_force: dict[str, float] = Field(description="xy, xz, yz read back from the controller")
    saved: bool
    before: dict[str, float] | None = Field(description="in force before; null: none")
    run: str


class ReadingsOut(BaseModel):
    sensors: dict[str, float | None] | None = Field(
        None, description="mm per sensor; null when out of range"
    )
    encoders: dict[str, float] | None = None
    stage: dict[str, float] | None = None
    errors: list[str] | None = Field(None, description="sensors out of range")


_CAMPAIGN_BODY = {
    "requestBody": {
        "required": True,
        "description": "a campaign (docs/reference.md §5) as YAML or JSON; its bench key may be left "
        "out and is ignored if present (the run uses the daemon's bench)",
        "content": {
            "application/yaml": {"schema": {"type": "string"}},
            "application/json": {"schema": {"type": "object"}},
        },
    }
}


def _guard(token: str) -> Callable[..., None]:
    """A dependency refusing (401) a request without ``Authorization: Bearer <token>``."""
    bearer = HTTPBearer(auto_error=False)

    def check(creds: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
        given = creds.credentials if creds is not None else ""
        if not hmac.compare_digest(given.encode(), token.encode()):
            raise HTTPException(
                401,
                "missing or wrong token: send Authorization: Bearer <token>",
                headers={"WWW-Authenticate": "Bearer"},
            )

    return check


T = TypeVar("T")


async def _await(fut: Future[T], what: str) -> T:
    try:
        return await asyncio.wait_for(asyncio.wrap_future(fut), HARDWARE_TIMEOUT_S)
    except TimeoutError:
        raise HardwareFailed(f"{what}: no answer from the bench worker") from None
    except DaemonError:
        raise
    except Exception as exc:
        raise HardwareFailed(f"{what} failed: {exc}") from None


def _stored_samples(path: Path) -> list[Sample]:
    """A finished run's samples for its event stream ([] when they cannot be read:
    the stream still gives the events and the final state)."""
    if not path.is_file():
        return []
    try:
        return read_samples(path)
    except OrthodError:
        return []


def create_app(
    daemon: Daemon,
    *,
    token: str | None = None,
    public_read: bool = False,
    campaigns_dir: Path | None = None,
    allowed_hosts: Sequence[str] = (),
    body_timeout_s: float = BODY_TIMEOUT_S,
) -> FastAPI:
    """The API of one daemon. ``token`` None: no authentication (loopback only).

    ``campaigns_dir``: the campaign files the operator's page offers (docs/reference.md §10).
    ``allowed_hosts``: Host names answered besides the loopback names and the
    address served (``--allowed-host``; ``name`` or ``name:port``).
    """
    app = FastAPI(
        title="orthod",
        summary="Instrument daemon of one three-axis stage bench (docs/reference.md §8)",
        version="1",
        max_body_size=MAX_BODY_BYTES,
    )
    app.add_middleware(
        RequestGuard,
        allowed_hosts=allowed_hosts,
        max_body_bytes=MAX_BODY_BYTES,
        body_timeout_s=body_timeout_s,
    )
    write_auth = [Depends(_guard(token))] if token else []
    read_auth = [] if public_read else write_auth

    @app.exception_handler(DaemonError)
    async def daemon_error(request: Request, exc: DaemonError) -> JSONResponse:
        return JSONResponse({"detail": exc.detail, **exc.extra}, status_code=exc.status_code)

    @app.get("/v1/status", response_model=StatusOut, dependencies=read_auth)
    async def status() -> Response:
        """The daemon's state, its active run and that run's progress."""
        # the most polled call: encoded directly, skipping response validation
        return Response(json.dumps(daemon.status()), media_type="application/json")

    @app.post(
        "/v1/runs",
        status_code=202,
        response_model=SubmitOut,
        dependencies=write_auth,
        openapi_extra=_CAMPAIGN_BODY,
        responses={409: {"description": "a run is active"}, 422: {"description": "bad campaign"}},
    )
    async def submit(request: Request) -> dict[str, Any]:
        """Submit a campaign; it runs on the daemon's bench. 202 with the run's id."""
        daemon.refuse_if_busy()  # before reading, parsing or validating anything
        body = await request.body()
        ctype = request.headers.get("content-type", "")
        data = await asyncio.to_thread(parse_campaign_body, body, ctype)
        rec = await asyncio.to_thread(daemon.submit, data)
        return {"id": rec.id}

    @app.get("/v1/runs", response_model=list[RunOut], dependencies=read_auth)
    async def list_runs() -> list[dict[str, Any]]:
        """Every run under --runs-dir, oldest first (also those of earlier daemons)."""
        return daemon.list_runs()

    @app.get("/v1/runs/{run_id}", response_model=RunOut, dependencies=read_auth)
    async def get_run(run_id: str) -> dict[str, Any]:
        return daemon.get_run(run_id)

    @app.get("/v1/runs/{run_id}/results", dependencies=read_auth)
    async def results(run_id: str) -> Response:
        """The run's results.json as written (404 until it exists)."""
        path = daemon.results_path(run_id)
        data = await asyncio.to_thread(path.read_bytes)
        return Response(data, media_type="application/json")

    @app.get("/v1/runs/{run_id}/events", dependencies=read_auth)
    async def events(run_id: str) -> StreamingResponse:
        """Server-sent events: the run's events so far, then live ones.

        Types: ``state`` (the run object, on every change), ``progress``,
        ``sample`` (each point), and every events.jsonl record by its kind
        (``start``, ``trajectory_start``, ``fault``, ``retry``, ``pause``,
        ``stop``, ``warning`` …). The stream ends with ``end`` when the run does.
        """
        feed, record = daemon.feed_for(run_id)
        loop = asyncio.get_running_loop()

        async def stream() -> AsyncIterator[str]:
            if feed is None:
                run_dir = daemon.run_dir(run_id)
                events = await asyncio.to_thread(read_run_events, run_dir / "events.jsonl")
                for i, ev in enumerate(events, start=1):
                    yield FeedItem(i, ev.event or "event", ev.to_json()).encode()
                # then every sample, as the live stream gave them (samples.csv keeps
                # them; events.jsonl does not)
                samples = await asyncio.to_thread(_stored_samples, run_dir / "samples.csv")
                for j, sample in enumerate(samples, start=1):
                    data = {"sample": sample.as_dict(), "done": j, "total": len(samples)}
                    yield FeedItem(len(events) + j, "sample", data).encode()
                yield FeedItem(0, "state", record).encode()
                yield END.encode()
                return
            sub, history, closed = feed.subscribe(loop)
            try:
                if history:
                    yield "".join(item.wire for item in history)
                if closed:
                    yield END.wire
                    return
                while True:
                    # everything that arrived while this stream waited, in one write
                    items = await sub.batch(SSE_KEEPALIVE_S)
                    if not items:
                        yield ": keep-alive\n\n"
                        continue
                    yield "".join(item.wire for item in items)
                    if items[-1] is END or items[-1] is OVERFLOW:
                        return
                    # let events gather: a few writes per second per client, however
                    # fast the run produces them (CPU the run needs, with many clients)
                    await asyncio.sleep(SSE_COALESCE_S)
            finally:
                feed.unsubscribe(sub)

        return StreamingResponse(
            stream(),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @app.post("/v1/runs/{run_id}/pause", response_model=RunOut, dependencies=write_auth)
    async def pause(run_id: str) -> dict[str, Any]:
        """Pause the active run at its next checkpoint (between points)."""
        return daemon.pause(run_id)

    @app.post("/v1/runs/{run_id}/resume", response_model=RunOut, dependencies=write_auth)
    async def resume(run_id: str) -> dict[str, Any]:
        """Resume a paused run; or continue a failed (e.g. interrupted) or aborted run
        in its own directory, on this daemon's bench."""
        return await asyncio.to_thread(daemon.resume, run_id)

    @app.post("/v1/runs/{run_id}/abort", response_model=RunOut, dependencies=write_auth)
    async def abort(run_id: str) -> dict[str, Any]:
        """Abort the active run: the stage stops at once, data so far is kept."""
        active = await asyncio.to_thread(daemon.abort, run_id)
        await asyncio.to_thread(active.finished.wait, ABORT_WAIT_S)
        return daemon.get_run(run_id)

    @app.get(
        "/v1/readings",
        response_model=ReadingsOut,
        response_model_exclude_unset=True,
        dependencies=read_auth,
    )
    async def readings() -> dict[str, Any]:
        """One reading of every sensor and encoder and the stage position (moves nothing).

        409 while a run is active.
        """
        return await _await(daemon.read(), "reading")

    @app.post(
        "/v1/stage/move",
        response_model=MoveOut,
        dependencies=write_auth,
        responses={409: {"description": "a run is active"}, 422: {"description": "bad target"}},
    )
    async def move(req: MoveIn) -> dict[str, Any]:
        """Move the stage; 200 once in position.

        ``frame: orthogonal`` takes ``to_mm`` as r in the O-XGH frame of run
        ``compensation`` — origin at the stage's machine zero, X along the stage
        X, G in the stage's XY plane — and commands C·r, C being that run's
        ``compensation.matrix``. The command is checked against travel before
        anything moves (422 naming the axis). Closed loop on the encoders.
        """
        plan = await asyncio.to_thread(daemon.plan_move, req.to_mm, req.frame, req.compensation)
        return await _await(daemon.move(plan), "move")

    @app.post(
        "/v1/stage/compensation",
        response_model=CompensationOut,
        dependencies=write_auth,
        responses={
            409: {"description": "a run is active"},
            422: {"description": "no such run, or a controller that cannot hold a compensation"},
        },
    )
    async def apply_compensation(req: CompensationIn) -> dict[str, Any]:
        """Write run ``run``'s skew correction into the controller and read it back
        (``orthod apply``, docs/reference.md §12); 200 with what is in force before and after.

        A controller that cannot hold one (GRBL, Zaber) is 422 pointing to ``orthod
        compensate``. ``save`` makes Klipper write printer.cfg and restart.
        """
        fut = await asyncio.to_thread(daemon.apply_compensation, req.run, req.profile, req.save)
        return await _await(fut, "applying the compensation")

    add_page(app, daemon, read_auth=read_auth, write_auth=write_auth, campaigns_dir=campaigns_dir)
    app.add_middleware(NoStore)
    return app
