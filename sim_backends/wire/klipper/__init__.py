"""Moonraker + Klipper on loopback HTTP, on the bench model.

- :mod:`sim_backends.wire.klipper.printer`: the Klipper host (klippy):
  states, G-code, the toolhead's queue in real time, skew correction and its
  profiles, the config file's status (:class:`KlippyHost`).
- :mod:`sim_backends.wire.klipper.moonraker`: Moonraker's HTTP API in front
  of it (:class:`MoonrakerEmulator`).

:func:`klipper_config` is the printer.cfg that fits a simulated bench.
"""

from __future__ import annotations

from typing import Any

from drivers.base import AXES
from sim_backends.config import SimConfig
from sim_backends.wire.faults import WireFaults
from sim_backends.wire.klipper.moonraker import MoonrakerEmulator
from sim_backends.wire.klipper.printer import KlipperConfig, KlippyHost, skew_factor
from sim_backends.wire.serving import StageServer, WireContext

#: the emulated steppers: 200 full steps per turn, 16 microsteps
FULL_STEPS = 200
MICROSTEPS = 16


def klipper_config(sim: SimConfig) -> KlipperConfig:
    """printer.cfg of a simulated bench: its travel, home, rate, acceleration and step grid.

    ``rotation_distance`` is chosen so that one microstep is 1/``steps_per_mm``;
    the rate and acceleration are the bench's (``max_rate_mm_min``/60 and
    ``accel_mm_s2``), for Z as well.
    """
    st = sim.stage
    travel = [st.travel_mm[a] for a in ("x", "y", "z")]
    rotation = FULL_STEPS * MICROSTEPS / st.steps_per_mm
    v = st.max_rate_mm_min / 60.0
    home = tuple(min(max(h, lo), hi) for h, (lo, hi) in zip(st.home_mm, travel, strict=True))
    return KlipperConfig(
        position_min=(travel[0][0], travel[1][0], travel[2][0]),
        position_max=(travel[0][1], travel[1][1], travel[2][1]),
        position_endstop=(home[0], home[1], home[2]),
        max_velocity=v,
        max_accel=st.accel_mm_s2,
        max_z_velocity=v,
        max_z_accel=st.accel_mm_s2,
        rotation_distance=(rotation, rotation, rotation),
        full_steps_per_rotation=FULL_STEPS,
        microsteps=MICROSTEPS,
    )


def serve(wire: WireContext, port: int) -> MoonrakerEmulator:
    """The emulator of ``wire``'s bench (its model, clock and faults) on ``port`` (0: free).

    The simulated printer was homed before orthod connected, at the model's
    position (a machine after its start G-code); a restart unhomes it."""
    return MoonrakerEmulator(
        wire.model,
        klipper_config(wire.sim),
        clock=wire.clock,
        faults=wire.faults.klipper,
        homed=True,
        host=wire.host,
        port=port,
    )


def bench_section(
    wire: WireContext, server: StageServer
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """No bus (Moonraker is its own transport) and the ``driver: klipper`` stage section."""
    st = wire.sim.stage
    stage = {
        "driver": "klipper",
        "url": server.url,
        "feed_mm_min": st.feed_mm_min,
        "travel_mm": {ax: list(st.travel_mm[ax]) for ax in AXES},
        "home_on_start": True,
    }
    return {}, stage


def set_faults(server: StageServer, faults: WireFaults) -> None:
    if isinstance(server, MoonrakerEmulator):
        server.faults = faults.klipper


__all__ = [
    "KlipperConfig",
    "KlippyHost",
    "MoonrakerEmulator",
    "bench_section",
    "klipper_config",
    "serve",
    "set_faults",
    "skew_factor",
]
