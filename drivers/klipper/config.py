"""Bench-file settings of ``klipper`` (:class:`drivers.klipper.stage.KlipperStage`).

A Klipper printer or CNC reached through Moonraker's HTTP API: its own
transport (``url:``), no serial bus. docs/reference.md §12::

    stage:
      driver: klipper
      url: http://127.0.0.1:7125
      api_key_file: moonraker.key    # optional; its first line is sent as X-Api-Key
      feed_mm_min: 300
      travel_mm: {x: [0, 50], y: [0, 50], z: [0, 50]}   # optional: axis_minimum/maximum
      home_on_start: false
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar, Literal
from urllib.parse import urlsplit

from pydantic import Field, field_validator

from drivers.settings import StageSettings


class KlipperConfig(StageSettings):
    driver: Literal["klipper"]
    url: str = Field(description="Moonraker's address, http://HOST:PORT (default port 7125)")
    api_key_file: Path | None = Field(
        None, description="a file whose first line is Moonraker's API key (sent as X-Api-Key)"
    )
    timeout_s: float = Field(
        5.0, gt=0, le=60.0, description="bound on one request that is not a wait for motion, s"
    )
    #: Moonraker is a network service: the section names no bus
    own_transport: ClassVar[bool] = True
    #: Klipper states its box (axis_minimum/axis_maximum): travel_mm may be left out
    travel_from_controller: ClassVar[bool] = True

    def endpoint(self) -> str | None:
        """Moonraker's address (the bench lock and the run's traceability name it)."""
        return self.url

    @field_validator("url")
    @classmethod
    def _http_url(cls, v: str) -> str:
        parts = urlsplit(v)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"{v!r} is not an http:// or https:// address of Moonraker")
        return v.rstrip("/")
