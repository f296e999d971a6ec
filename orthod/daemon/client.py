"""A small HTTP client of the daemon's API (stdlib only), for the CLI commands."""

from __future__ import annotations

import json
import os
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

from orthod.errors import OrthodError

SERVER_ENV = "ORTHOD_SERVER"
DEFAULT_SERVER = "http://127.0.0.1:8750"


class DaemonUnreachable(OrthodError):
    """No daemon answered at the URL. Exit 1."""

    exit_code = 1


def check_server_url(server: str) -> None:
    """Refuse (exit 2) a --server that is not an http(s) URL with a host."""
    from urllib.parse import urlsplit

    from orthod.errors import UserInputError

    try:
        parts = urlsplit(server)
        _ = parts.port  # ValueError for a port that is no number or beyond 65535
    except ValueError as exc:
        raise UserInputError(f"--server {server!r}: not a URL ({exc})") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise UserInputError(
            f"--server {server!r}: not an http:// URL with a host (e.g. {DEFAULT_SERVER})"
        )


def default_server() -> str:
    return os.environ.get(SERVER_ENV, "") or DEFAULT_SERVER


class DaemonClient:
    """Calls of one daemon; every call returns (HTTP status, decoded JSON or text)."""

    def __init__(self, server: str, token: str | None = None, timeout_s: float = 30.0) -> None:
        check_server_url(server)
        self.server = server.rstrip("/")
        self.token = token
        self.timeout_s = timeout_s

    def request(
        self,
        method: str,
        path: str,
        *,
        body: bytes | None = None,
        content_type: str | None = None,
    ) -> tuple[int, Any]:
        headers = {"Accept": "application/json"}
        if content_type:
            headers["Content-Type"] = content_type
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        req = urllib.request.Request(self.server + path, data=body, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                return resp.status, _decode(resp.read())
        except urllib.error.HTTPError as exc:
            return exc.code, _decode(exc.read())
        except (urllib.error.URLError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise DaemonUnreachable(
                f"no orthod daemon answered at {self.server}: {reason} "
                "(start one with `orthod serve BENCH.yaml`, or pass --server URL)"
            ) from None

    def events(self, path: str, timeout_s: float = 60.0) -> Iterator[tuple[str, Any]]:
        """Server-sent events of ``path`` as (type, decoded data), until the stream ends.

        Raises DaemonUnreachable when it cannot connect, OrthodError on an HTTP error.
        """
        headers = {"Accept": "text/event-stream"}
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        req = urllib.request.Request(self.server + path, headers=headers)
        try:
            resp = urllib.request.urlopen(req, timeout=timeout_s)
        except urllib.error.HTTPError as exc:
            raise OrthodError(
                f"{path}: HTTP {exc.code}: {error_text(_decode(exc.read()))}"
            ) from None
        except (urllib.error.URLError, OSError) as exc:
            raise DaemonUnreachable(f"no orthod daemon answered at {self.server}: {exc}") from None
        with resp:
            kind = "message"
            data: list[str] = []
            for raw in resp:
                line = raw.decode("utf-8", errors="replace").rstrip("\r\n")
                if not line:
                    if data:
                        yield kind, _decode("\n".join(data).encode())
                    kind, data = "message", []
                elif line.startswith(":"):
                    continue
                elif line.startswith("event:"):
                    kind = line[6:].strip()
                elif line.startswith("data:"):
                    data.append(line[5:].lstrip())

    def get(self, path: str) -> tuple[int, Any]:
        return self.request("GET", path)

    def post(self, path: str, doc: Any | None = None) -> tuple[int, Any]:
        body = None if doc is None else json.dumps(doc).encode()
        return self.request("POST", path, body=body, content_type="application/json")


def _decode(data: bytes) -> Any:
    try:
        return json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return data.decode("utf-8", errors="replace")


def error_text(doc: Any) -> str:
    """A daemon's error answer as one message (with every field problem)."""
    if not isinstance(doc, dict):
        return str(doc)
    detail = doc.get("detail", doc)
    if isinstance(detail, list):  # FastAPI's own validation errors
        return "; ".join(
            f"{'.'.join(str(p) for p in d.get('loc', ()))}: {d.get('msg', '')}" for d in detail
        )
    return str(detail)
