"""Moonraker's HTTP API as the Klipper driver uses it: one request shape, typed errors.

From Moonraker's documentation (docs/external_api/introduction.md,
printer.md, server.md, authorization.md): every answer is ``{"result": …}``
or, with an HTTP error status, ``{"error": {"code": N, "message": "…"}}``;
a G-code error is 400 with Klipper's own text; 401 is a missing or wrong
``X-Api-Key``; 503 means Klippy is not connected (restarting).

Every request has a bound (``timeout_s``, or the caller's for a wait for
motion); a timeout is :class:`~drivers.errors.DeviceTimeout`, a refused or
dropped connection :class:`~drivers.errors.TransportError`, and Klipper's
refusals :class:`~drivers.errors.CommandRejected` with its text as the code
("Move out of range", "Must home axis first", …). HTTP goes through httpx.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import httpx

from drivers.errors import CommandRejected, DeviceError, DeviceTimeout, TransportError

#: Klipper's own error texts a driver tells apart (kinematics' check_move)
MOVE_OUT_OF_RANGE = "Move out of range"
MUST_HOME = "Must home axis first"


@dataclass(frozen=True)
class PrinterInfo:
    """``/printer/info``: Klippy's state (ready, startup, shutdown, error) and its message."""

    state: str
    state_message: str


class MoonrakerError(DeviceError):
    """Moonraker answered with an error (``code`` its HTTP status, ``message`` its text)."""

    def __init__(self, code: int, message: str, **kw: Any) -> None:
        self.code = code
        self.message = message
        super().__init__(f"Moonraker {code}: {message}", **kw)


class KlippyUnavailable(MoonrakerError):
    """503: Moonraker has no Klippy to forward to (it is restarting). Transient."""

    transient = True


class MoonrakerClient:
    """One Moonraker, over one httpx client (thread-safe: a stop may poll while a
    move waits). ``name`` is the device name in errors."""

    def __init__(
        self,
        url: str,
        *,
        api_key: str | None = None,
        timeout_s: float = 5.0,
        name: str = "stage",
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.url = url.rstrip("/")
        self.name = name
        self.timeout_s = timeout_s
        headers = {"X-Api-Key": api_key} if api_key else {}
        self._http = httpx.Client(
            base_url=self.url,
            headers=headers,
            timeout=httpx.Timeout(timeout_s),
            transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    # -- one request ---------------------------------------------------------------
    def _request(
        self,
        method: str,
        path: str,
        *,
        json: Mapping[str, Any] | None = None,
        timeout_s: float | None = None,
        what: str = "",
    ) -> Any:
        bound = timeout_s if timeout_s is not None else self.timeout_s
        request = what or f"{method} {path}"
        try:
            reply = self._http.request(method, path, json=json, timeout=httpx.Timeout(bound))
        except httpx.TimeoutException:
            raise DeviceTimeout(
                f"Moonraker at {self.url} did not answer within {bound:.1f} s",
                device=self.name,
                request=request,
            ) from None
        except httpx.HTTPError as exc:
            raise TransportError(
                f"cannot reach Moonraker at {self.url}: {exc}", device=self.name, request=request
            ) from None
        try:
            doc = reply.json()
        except ValueError:
            doc = None
        if reply.status_code == 200 and isinstance(doc, dict) and "result" in doc:
            return doc["result"]
        message = reply.reason_phrase
        if isinstance(doc, dict) and isinstance(doc.get("error"), dict):
            message = str(doc["error"].get("message", message))
        if reply.status_code == 401:
            raise TransportError(
                f"Moonraker at {self.url} refused the request (401 {message}): give the API "
                "key in stage.api_key_file (sent as X-Api-Key)",
                device=self.name,
                request=request,
            )
        if reply.status_code == 503:
            raise KlippyUnavailable(503, message, device=self.name, request=request)
        if reply.status_code == 400:
            first = message.splitlines()[0] if message else ""
            for known in (MOVE_OUT_OF_RANGE, MUST_HOME):
                if first.startswith(known):
                    raise CommandRejected(
                        known, f"Klipper: {first}", device=self.name, request=request
                    )
            raise CommandRejected(
                first or "error", f"Klipper: {message.strip()}", device=self.name, request=request
            )
        raise MoonrakerError(reply.status_code, message, device=self.name, request=request)

    # -- the endpoints -------------------------------------------------------------
    def info(self) -> PrinterInfo:
        doc = self._request("GET", "/printer/info")
        return PrinterInfo(str(doc.get("state", "")), str(doc.get("state_message", "")).strip())

    def query(self, objects: Mapping[str, Sequence[str] | None]) -> dict[str, dict[str, Any]]:
        """``/printer/objects/query``: the objects' attributes (all with None); missing
        ones are left out, as Moonraker does."""
        body = {"objects": {k: (list(v) if v is not None else None) for k, v in objects.items()}}
        doc = self._request("POST", "/printer/objects/query", json=body, what="objects/query")
        status = doc.get("status") if isinstance(doc, dict) else None
        return status if isinstance(status, dict) else {}

    def script(self, text: str, *, timeout_s: float | None = None) -> None:
        """Run G-code; returns once Klipper has processed it (a move: queued; M400: done)."""
        self._request(
            "POST",
            "/printer/gcode/script",
            json={"script": text},
            timeout_s=timeout_s,
            what=repr(text),
        )

    def emergency_stop(self) -> None:
        self._request("POST", "/printer/emergency_stop")

    def gcode_store(self, count: int = 20) -> list[dict[str, Any]]:
        """The console's last ``count`` messages, oldest first (``/server/gcode_store``)."""
        doc = self._request("GET", f"/server/gcode_store?count={int(count)}")
        items = doc.get("gcode_store") if isinstance(doc, dict) else None
        return [i for i in items if isinstance(i, dict)] if isinstance(items, list) else []
