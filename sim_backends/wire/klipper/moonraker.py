"""Moonraker's HTTP API in front of the emulated Klipper host, on loopback.

Written from Moonraker's documentation (docs/external_api/introduction.md,
printer.md, server.md, authorization.md):

- **Envelope** (introduction.md): a successful request answers
  ``{"result": …}``; an error answers its HTTP status with
  ``{"error": {"code": N, "message": "…"}}``. A G-code error is 400 with
  Klipper's own message; a request while Klippy is restarting is 503.
- **Arguments** (introduction.md): from the query string or a JSON body,
  the body winning. ``/printer/objects/query?toolhead&motion_report=live_position``
  asks for all of ``toolhead`` and one attribute of ``motion_report``;
  objects or attributes that do not exist are left out, no error
  (printer.md).
- **Endpoints** (printer.md, server.md): ``GET /printer/info``, ``POST
  /printer/gcode/script`` (``script``; returns "ok" once the script has been
  processed), ``GET|POST /printer/objects/query``, ``GET
  /printer/objects/list``, ``POST /printer/emergency_stop``, ``POST
  /printer/restart``, ``POST /printer/firmware_restart``, ``GET
  /server/info`` (``klippy_state``), ``GET /server/gcode_store?count=N``
  (the console's last responses, ``{"gcode_store": [{"message", "time",
  "type"}]}``).
- **API key** (authorization.md): with a key configured, a request without
  the header ``X-Api-Key: <key>`` is 401 Unauthorized.

The server is the standard library's threaded HTTP server (one thread per
request, as Moonraker serves requests concurrently: a status query is
answered while an ``M400`` waits). Nothing listens beyond ``127.0.0.1``
unless a caller asks.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Self
from urllib.parse import parse_qsl, urlsplit

from drivers.base import Clock
from sim_backends.bench import BenchModel
from sim_backends.wire.faults import KlipperFaults
from sim_backends.wire.klipper.printer import (
    ESTOP_REASON,
    KlipperCommandError,
    KlipperConfig,
    KlippyHost,
    KlippyNotReady,
)
from sim_backends.wire.loopback import LOOPBACK, LoopbackServer

#: responses kept for /server/gcode_store (Moonraker keeps 1000 by default)
GCODE_STORE_SIZE = 1000


class _HttpError(Exception):
    def __init__(self, code: int, message: str) -> None:
        self.code = code
        self.message = message
        super().__init__(message)


class MoonrakerEmulator(LoopbackServer):
    """Moonraker + Klipper on ``http://127.0.0.1:PORT``, on one bench model."""

    name = "moonraker"

    def __init__(
        self,
        model: BenchModel,
        config: KlipperConfig,
        *,
        clock: Clock,
        faults: KlipperFaults | None = None,
        api_key: str | None = None,
        homed: bool = False,
        restart_s: float = 0.2,
        host: str = LOOPBACK,
        port: int = 0,
    ) -> None:
        super().__init__(host=host, port=port)
        self.api_key = api_key
        self.gcode_store: deque[dict[str, Any]] = deque(maxlen=GCODE_STORE_SIZE)
        self.requests: list[tuple[str, str]] = []  # (method, path with query), in order
        self.host_state = KlippyHost(
            model,
            config,
            clock,
            faults=faults,
            homed=homed,
            restart_s=restart_s,
            on_response=self._respond,
        )
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._motion_thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def faults(self) -> KlipperFaults:
        return self.host_state.faults

    @faults.setter
    def faults(self, value: KlipperFaults) -> None:
        self.host_state.faults = value

    def _respond(self, message: str) -> None:
        self.gcode_store.append({"message": message, "time": time.time(), "type": "response"})

    # -- life cycle ------------------------------------------------------------------
    def start(self) -> Self:
        if self._server is not None:
            return self
        handler = type("Handler", (_Handler,), {"owner": self})
        try:
            server = ThreadingHTTPServer((self.host, self.requested_port), handler)
        except OSError as exc:
            raise RuntimeError(
                f"moonraker simulator cannot listen on {self.host}:{self.requested_port}: {exc}"
            ) from None
        server.daemon_threads = True
        self._server = server
        self.port = int(server.server_address[1])
        self._stop.clear()
        self._thread = threading.Thread(
            target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        self._thread.start()
        # moves land on the model as they end, whether or not anybody asks
        self._motion_thread = threading.Thread(target=self._motion_loop, daemon=True)
        self._motion_thread.start()
        return self

    def _motion_loop(self) -> None:
        while not self._stop.wait(0.005):
            self.host_state.advance()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        for thread in (self._thread, self._motion_thread):
            if thread is not None:
                thread.join(timeout_s)
        self._thread = self._motion_thread = None

    # -- the API ---------------------------------------------------------------------
    def handle(self, method: str, path: str, args: dict[str, Any]) -> Any:
        """One request's result (raises _HttpError for an error reply)."""
        host = self.host_state
        route = (method, path)
        if route == ("GET", "/printer/info"):
            return host.info()
        if route == ("GET", "/server/info"):
            info = host.info()
            return {"klippy_connected": True, "klippy_state": info["state"]}
        if path == "/printer/objects/list" and method == "GET":
            return {"objects": host.objects()}
        if path == "/printer/objects/query" and method in ("GET", "POST"):
            objects = args.get("objects")
            if not isinstance(objects, dict):
                raise _HttpError(400, "objects: give the printer objects to query")
            if host.info()["state"] == "startup":
                raise _HttpError(503, "Klippy Disconnected")
            return {"eventtime": time.monotonic(), "status": host.status(objects)}
        if route == ("POST", "/printer/gcode/script"):
            script = args.get("script")
            if not isinstance(script, str):
                raise _HttpError(400, "No data for argument: script")
            try:
                host.run_script(script)
            except KlipperCommandError as exc:
                self._respond("!! " + exc.message.splitlines()[0])
                raise _HttpError(400, exc.message) from None
            except KlippyNotReady:
                raise _HttpError(503, "Klippy Disconnected") from None
            return "ok"
        if route == ("POST", "/printer/emergency_stop"):
            host.shutdown(ESTOP_REASON)
            return "ok"
        if route in (("POST", "/printer/firmware_restart"), ("POST", "/printer/restart")):
            host.firmware_restart()
            return "ok"
        if route == ("GET", "/server/gcode_store"):
            count = int(args.get("count", 100))
            items = list(self.gcode_store)[-count:] if count > 0 else []
            return {"gcode_store": items}
        raise _HttpError(404, f"Not Found: {method} {path}")


def _query_args(query: str) -> dict[str, Any]:
    """Moonraker's query-string arguments; for objects/query each key is an object."""
    return dict(parse_qsl(query, keep_blank_values=True))


def _objects_from_query(query: str) -> dict[str, list[str] | None]:
    out: dict[str, list[str] | None] = {}
    for key, value in parse_qsl(query, keep_blank_values=True):
        out[key] = [v for v in value.split(",") if v] if value else None
    return out


class _Handler(BaseHTTPRequestHandler):
    owner: MoonrakerEmulator
    protocol_version = "HTTP/1.1"

    def setup(self) -> None:
        super().setup()
        # headers and body leave as two writes: without this, Nagle's algorithm and the
        # client's delayed ACK hold every answer back ~40 ms (Moonraker's tornado sets it too)
        self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def log_message(self, format: str, *args: Any) -> None:
        """Quiet: the emulator's requests are recorded in ``owner.requests``."""

    def do_GET(self) -> None:
        self._serve("GET")

    def do_POST(self) -> None:
        self._serve("POST")

    def _serve(self, method: str) -> None:
        owner = self.owner
        parts = urlsplit(self.path)
        owner.requests.append((method, self.path))
        try:
            if owner.api_key is not None and self.headers.get("X-Api-Key") != owner.api_key:
                raise _HttpError(401, "Unauthorized")
            length = int(self.headers.get("Content-Length") or 0)
            body = self.rfile.read(length) if length else b""
            if parts.path == "/printer/objects/query":
                args: dict[str, Any] = {"objects": _objects_from_query(parts.query)}
            else:
                args = _query_args(parts.query)
            if body:
                try:
                    doc = json.loads(body)
                except ValueError:
                    raise _HttpError(400, "Invalid JSON body") from None
                if isinstance(doc, dict):
                    args.update(doc)  # the body wins (introduction.md)
            result = owner.handle(method, parts.path, args)
            self._send(200, {"result": result})
        except _HttpError as exc:
            self._send(exc.code, {"error": {"code": exc.code, "message": exc.message}})

    def _send(self, status: int, doc: dict[str, Any]) -> None:
        data = json.dumps(doc).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json; charset=UTF-8")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)
