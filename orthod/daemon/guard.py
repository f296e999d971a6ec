"""The daemon's front door: which requests it answers at all (an ASGI middleware).

A daemon on 127.0.0.1 is reachable by every web page its operator opens:
a page cannot read the answers of a cross-origin request, but it can send
one (a form, ``fetch(…, {mode: "no-cors"})``) — enough to start or abort a
campaign that moves a stage. And through DNS rebinding (a name the
attacker controls re-pointed at 127.0.0.1) a page can even read them. So,
before any route runs:

- **Host** must name the address served: a loopback name (``127.0.0.1``,
  ``localhost``, ``[::1]``), the address the connection came in on, or a
  name given with ``--allowed-host``; with the port served (without one
  only on port 80). Else 400. This is what defeats DNS rebinding: the
  attacker's page sends its own name.
- **Origin**, when sent, must be the daemon's own (``http://`` or
  ``https://`` + the Host) and **Sec-Fetch-Site**, when sent, must not be
  ``cross-site`` or ``same-site``: else 403. Browsers send both on every
  request a page makes, so this refuses every call from another page; the
  operator's own page (same origin) and non-browser clients (which send
  neither) pass. One exception: a top-level navigation (``Sec-Fetch-Mode:
  navigate`` to a ``document`` with GET), a person following a link to the
  page, which reads nothing back to the page that linked.
- A request **body** must be ``application/yaml``, ``application/x-yaml``
  or ``application/json`` (415 otherwise: the content types a page can send
  without asking first — forms, ``text/plain`` — are never accepted), at
  most ``max_body_bytes`` (413), and must arrive within ``body_timeout_s``
  (408; a client trickling a body holds no handler).

Every answer carries ``X-Frame-Options: DENY`` and ``X-Content-Type-Options:
nosniff`` (no framing of the page by another site to trick clicks on it).
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from typing import Any

from orthod.daemon.intake import BODY_TYPES, media_type

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
#: how long a client may take to send a whole request body (s)
BODY_TIMEOUT_S = 10.0
#: a body refused as too large is still read, and dropped, up to this many bytes
#: before the 413 goes out: a socket closed with unread data is reset by the
#: kernel, and a client still sending would see "connection reset" instead of
#: the answer (the server-side half of HTTP's lingering close). Past it — or past
#: the body deadline — the connection is closed unread.
DRAIN_BYTES = 16 * 1024 * 1024
_WITH_BODY = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_SECURITY_HEADERS = [(b"x-frame-options", b"DENY"), (b"x-content-type-options", b"nosniff")]


def host_label(address: str) -> str:
    """An address as it appears in a Host header: IPv6 literals in brackets, lower case."""
    address = address.strip().lower()
    if address.startswith("["):
        return address
    try:
        if ipaddress.ip_address(address).version == 6:
            return f"[{address}]"
    except ValueError:
        pass
    return address


def split_host(value: str) -> tuple[str, int | None]:
    """``name:port`` / ``[v6]:port`` / ``name`` → (label, port or None); ValueError if bad."""
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            raise ValueError(value)
        name, rest = value[: end + 1], value[end + 1 :]
        if rest and not rest.startswith(":"):
            raise ValueError(value)
        port = rest[1:] if rest else None
    else:
        name, sep, port = value.partition(":")
        port = port if sep else None
    if not name:
        raise ValueError(value)
    if port is None:
        return name, None
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(value)
    return name, int(port)


class RequestGuard:
    """ASGI middleware enforcing the rules above; ``allowed_hosts`` are extra names
    (``name`` for the port served, or ``name:port``)."""

    def __init__(
        self,
        app: ASGIApp,
        *,
        allowed_hosts: Iterable[str] = (),
        max_body_bytes: int = 1024 * 1024,
        body_timeout_s: float = BODY_TIMEOUT_S,
    ) -> None:
        self.app = app
        self.names = {host_label(n) for n in LOOPBACK_NAMES}
        self.names_with_port: set[tuple[str, int]] = set()
        for entry in allowed_hosts:
            name, port = split_host(entry)
            if port is None:
                self.names.add(host_label(name))
            else:
                self.names_with_port.add((host_label(name), port))
        self.max_body_bytes = max_body_bytes
        self.body_timeout_s = body_timeout_s

    # -- the rules -------------------------------------------------------------
    def host_allowed(self, host: str, scope: Scope) -> bool:
        try:
            name, port = split_host(host)
        except ValueError:
            return False
        server = scope.get("server") or (None, None)
        served_port = server[1]
        served_addr = host_label(str(server[0])) if server[0] else None
        if port is None:
            port = 80
        if (name, port) in self.names_with_port:
            return True
        if served_port is not None and port != served_port:
            return False
        return name in self.names or name == served_addr

    @staticmethod
    def cross_site(headers: dict[str, str], host: str, method: str) -> str:
        """Why a browser request comes from another site ("" when it does not)."""
        origin = headers.get("origin")
        if origin is not None and origin.lower() not in (f"http://{host}", f"https://{host}"):
            return f"Origin {origin!r} is not this daemon's own"
        site = headers.get("sec-fetch-site", "").lower()
        if site in ("cross-site", "same-site"):
            navigation = (
                method in ("GET", "HEAD")
                and headers.get("sec-fetch-mode", "").lower() == "navigate"
                and headers.get("sec-fetch-dest", "document").lower() == "document"
            )
            if not navigation:
                return f"Sec-Fetch-Site {site}: a request made by another site's page"
        return ""

    # -- ASGI ------------------------------------------------------------------
    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers: dict[str, str] = {}
        for k, v in scope.get("headers", ()):
            headers.setdefault(k.decode("latin-1").lower(), v.decode("latin-1"))
        method = scope.get("method", "GET").upper()
        host = headers.get("host", "")
        if not self.host_allowed(host, scope):
            await _refuse(
                send,
                400,
                f"Host {host or '(none)'!r} is not an address this daemon serves "
                "(start it with --allowed-host NAME to add one)",
            )
            return
        why = self.cross_site(headers, host.strip().lower(), method)
        if why:
            await _refuse(send, 403, f"refused: {why}; use the daemon's own page or a client")
            return
        if method not in _WITH_BODY:
            await self.app(scope, receive, _secured(send))
            return
        length = headers.get("content-length")
        chunked = "chunked" in headers.get("transfer-encoding", "").lower()
        has_body = chunked or (length is not None and length.strip() not in ("", "0"))
        ctype = headers.get("content-type")
        if (ctype is not None or has_body) and media_type(ctype or "") not in BODY_TYPES:
            await _refuse(
                send,
                415,
                f"unsupported content type {media_type(ctype or '') or '(none)'!r}: send "
                "application/yaml, application/x-yaml or application/json",
            )
            return
        if length is not None and length.strip().isdigit() and int(length) > self.max_body_bytes:
            if int(length) <= DRAIN_BYTES:
                await self._drain(receive)
            await _refuse(send, 413, f"body larger than {self.max_body_bytes} bytes")
            return
        try:
            body = await asyncio.wait_for(self._read_body(receive), self.body_timeout_s)
        except TimeoutError:
            await _refuse(
                send, 408, f"the request body did not arrive within {self.body_timeout_s:g} s"
            )
            return
        except _TooLarge:
            await self._drain(receive)
            await _refuse(send, 413, f"body larger than {self.max_body_bytes} bytes")
            return
        except _Disconnected:
            return
        await self.app(scope, _replay(body, receive), _secured(send))

    async def _drain(self, receive: Receive) -> None:
        """Read the rest of a refused body and drop it: at most :data:`DRAIN_BYTES`,
        within the body deadline (see DRAIN_BYTES for why)."""

        async def drop() -> None:
            seen = 0
            while seen <= DRAIN_BYTES:
                message = await receive()
                if message["type"] != "http.request":
                    return
                seen += len(message.get("body", b""))
                if not message.get("more_body", False):
                    return

        try:
            await asyncio.wait_for(drop(), self.body_timeout_s)
        except TimeoutError:
            pass  # a body that trickles in is not waited for: closed unread

    async def _read_body(self, receive: Receive) -> bytes:
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                raise _Disconnected
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                raise _TooLarge
            chunks.append(chunk)
            if not message.get("more_body", False):
                return b"".join(chunks)


class _TooLarge(Exception):
    pass


class _Disconnected(Exception):
    pass


def _replay(body: bytes, receive: Receive) -> Receive:
    """A receive giving the body read already, then whatever the client does next."""
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


def _secured(send: Send) -> Send:
    async def wrapped(message: Message) -> None:
        if message["type"] == "http.response.start":
            message["headers"] = [*message.get("headers", ()), *_SECURITY_HEADERS]
        await send(message)

    return wrapped


async def _refuse(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
                *_SECURITY_HEADERS,
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
