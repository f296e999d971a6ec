"""Refusals of the daemon's API, each with its HTTP status.

Raised anywhere in :mod:`orthod.daemon` (state machine, intake, moves) and
turned into a JSON answer ``{"detail": …, **extra}`` by the application.
"""

from __future__ import annotations

from typing import Any

from orthod.errors import OrthodError


class DaemonError(OrthodError):
    """A refusal with its HTTP status; ``extra`` goes into the JSON body.

    A subclass names its status in its bases (``class X(DaemonError, status=404)``),
    so each refusal is one line and its docstring says when the daemon gives it.
    """

    status_code = 400

    def __init_subclass__(cls, *, status: int = 400, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.status_code = status

    def __init__(self, detail: str, **extra: Any) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra = extra


class BadRequest(DaemonError, status=400):
    """The body cannot be read: not UTF-8, not JSON/YAML."""


class NotFound(DaemonError, status=404):
    """No such run, run file or campaign file."""


class Conflict(DaemonError, status=409):
    """The daemon or the run is in a state that forbids the request (busy, aborting, finished)."""


class UnsupportedMediaType(DaemonError, status=415):
    """A body whose Content-Type the daemon does not read."""


class Invalid(DaemonError, status=422):
    """A readable body that is not a valid submission, move or compensation."""


class HardwareFailed(DaemonError, status=502):
    """The bench worker failed or did not answer."""


class Unavailable(DaemonError, status=503):
    """The daemon is shutting down."""


class InsufficientStorage(DaemonError, status=507):
    """The runs directory cannot be written (disk full, read-only, permission)."""
