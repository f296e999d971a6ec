"""All wire-level simulators of one simulated bench, and the bench file that reaches them.

:class:`WireBench` builds one :class:`~sim_backends.bench.BenchModel` from a
``sim:`` mapping and serves it on loopback as real hardware would appear:

- the RS-485 line: analog-input module (sensors A, B, C on channels 0–2)
  and, unless the encoders are a DRO, the counter module, on one port;
- the GRBL 1.1 controller on its own port;
- the DRO box on a third port when ``encoders="dro-ascii"``.

:meth:`WireBench.bench_dict` is the bench file (docs/reference.md §5) of real drivers
(``hgc-modbus-ai``, ``modbus-counter`` or ``dro-ascii``, ``grbl``) pointed at
them. Example::

    with WireBench(sim_cfg, name="demo") as wire:
        bench_yaml = wire.bench_dict()   # buses at socket://127.0.0.1:PORT
        wire.set_faults(WireFaults(sensors={"drop_probability": 0.05}))

Model time runs on the wall clock scaled by ``sim.time_scale`` (one model
second per ``time_scale`` wall seconds; 0 makes motion instantaneous and
every settling time already over by the next request). The analog-input
module's conversions and the sensors' drift follow model time too, except at
``time_scale`` 0, where they follow the wall clock (the clients read and
time their rows on it): the bench file written for the clients gives the
module's period in wall seconds, ``sim.sensors.sample_period_s × time_scale``
(× 1 at time_scale 0).
"""

from __future__ import annotations

import time
from typing import Any

from drivers.base import AXES, Clock
from drivers.registry import settings_model
from drivers.settings import BusConfig
from sim_backends.bench import BenchModel
from sim_backends.config import SimConfig
from sim_backends.wire import klipper as klipper_wire
from sim_backends.wire.dro import DroEmulator
from sim_backends.wire.faults import WireFaults
from sim_backends.wire.grbl import BoardSettings, GrblEmulator
from sim_backends.wire.modbus import AnalogInputModule, CounterModule, ModbusLineServer
from sim_backends.wire.serving import StageServer, WireContext, WireController, WireOptions
from sim_backends.wire.zaber import zaber_build, zaber_faults, zaber_section

#: model seconds per wall second when time_scale is 0: settling is always over
_INSTANT_RATE = 1e9


def _grbl_build(wire: WireContext, port: int) -> StageServer:
    st = wire.sim.stage
    return GrblEmulator(
        wire.model,
        settings=BoardSettings(
            steps_per_mm=st.steps_per_mm,
            max_rate_mm_min=st.max_rate_mm_min,
            accel_mm_s2=st.accel_mm_s2,
            soft_limits=st.soft_limits,
            homing_enabled=wire.options.homing_enabled or st.soft_limits,
            reset_on_open=wire.options.grbl_resets_on_open,
        ),
        clock=wire.clock,
        faults=wire.faults.grbl,
        seed=wire.seed,
        host=wire.host,
        port=port,
    )


def _grbl_section(
    wire: WireContext, server: StageServer
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    st = wire.sim.stage
    buses = {"motion": {"port": server.url, "baudrate": 115200, "timeout_s": 1.0}}
    stage = {
        "driver": "grbl",
        "bus": "motion",
        "feed_mm_min": st.feed_mm_min,
        "travel_mm": {ax: list(st.travel_mm[ax]) for ax in AXES},
        "home_on_start": False,
    }
    return buses, stage


def _grbl_faults(server: StageServer, faults: WireFaults) -> None:
    if isinstance(server, GrblEmulator):
        server.faults = faults.grbl


#: sim.stage.controller -> its wire emulator (sim_backends/wire/grbl, klipper, zaber);
#: sim_backends.controllers holds the matching row of what each reports.
WIRE_CONTROLLERS: dict[str, WireController] = {
    "grbl": WireController(_grbl_build, _grbl_section, _grbl_faults),
    "klipper": WireController(
        klipper_wire.serve, klipper_wire.bench_section, klipper_wire.set_faults
    ),
    "zaber": WireController(zaber_build, zaber_section, zaber_faults),
}


def wire_controller(name: str) -> WireController:
    """The wire emulator of controller ``name``; ValueError naming the served ones."""
    try:
        return WIRE_CONTROLLERS[name]
    except KeyError:
        raise ValueError(
            f"sim.stage.controller {name!r} has no wire simulator yet (served: "
            f"{', '.join(sorted(WIRE_CONTROLLERS))})"
        ) from None


class ScaledWallClock(Clock):
    """Model time = wall time / ``time_scale`` (s), so the model's settling follows motion."""

    def __init__(self, time_scale: float) -> None:
        self.time_scale = time_scale
        self._rate = 1.0 / time_scale if time_scale > 0 else _INSTANT_RATE
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self._rate

    def sleep(self, seconds: float) -> None:
        if seconds > 0 and self.time_scale > 0:
            time.sleep(seconds * self.time_scale)


class WireBench:
    """The wire-level simulators of one simulated bench, started and stopped together."""

    def __init__(
        self,
        sim: SimConfig,
        *,
        name: str = "sim",
        options: WireOptions | None = None,
        faults: WireFaults | None = None,
        host: str = "127.0.0.1",
    ) -> None:
        self.sim = sim
        self.name = name
        self.options = opts = options or WireOptions()
        self.host = host
        self.clock = ScaledWallClock(sim.time_scale)
        # at time_scale 0 model time races (motion is instant); conversions and
        # drift keep the clients' wall clock so that their reads and time_s match
        adc_clock = ScaledWallClock(1.0) if sim.time_scale <= 0 else None
        self.model = BenchModel(sim, self.clock, adc_clock=adc_clock)
        faults = faults or sim.wire_faults or WireFaults()
        seed = sim.seed if faults.seed is None else faults.seed
        self.faults = faults
        base = opts.port_base
        sensors = sim.sensors
        self.analog = AnalogInputModule(
            device_id=opts.sensors_device_id,
            encoding=sensors.encoding,
            input_range_v=sensors.input_range_v,
        )
        self.counts_per_mm = opts.counts_per_mm or round(1.0 / sim.encoders.resolution_mm, 9)
        self.counter: CounterModule | None = None
        if sim.encoders.enabled and opts.encoders == "modbus-counter":
            self.counter = CounterModule(
                device_id=opts.encoders_device_id,
                counts_per_mm=self.counts_per_mm,
                word_order=opts.word_order,
            )
        self.rs485 = ModbusLineServer(
            self.model,
            analog=self.analog,
            counter=self.counter,
            sensor_faults=faults.sensors,
            encoder_faults=faults.encoders,
            seed=seed,
            host=host,
            port=base or 0,
        )
        self.seed = seed
        self.controller = wire_controller(sim.stage.controller)
        #: the stage controller's emulator (the one sim.stage.controller names)
        self.stage_server: StageServer = self.controller.build(self, (base + 1) if base else 0)
        self.dro: DroEmulator | None = None
        if sim.encoders.enabled and opts.encoders == "dro-ascii":
            self.dro = DroEmulator(
                self.model,
                decimals=opts.dro_decimals,
                faults=faults.dro,
                seed=seed,
                host=host,
                port=(base + 2) if base else 0,
            )
        self._started = False

    # -- faults ------------------------------------------------------------------
    def set_faults(self, faults: WireFaults) -> None:
        """Replace every simulator's faults; effective from the next request."""
        self.faults = faults
        self.rs485.sensor_faults = faults.sensors
        self.rs485.encoder_faults = faults.encoders
        self.controller.set_faults(self.stage_server, faults)
        if self.dro is not None:
            self.dro.faults = faults.dro

    # -- life cycle --------------------------------------------------------------
    def start(self) -> WireBench:
        """Start every simulator; returns once all of them accept connections."""
        if self._started:
            return self
        try:
            self.rs485.start()
            self.stage_server.start()
            if self.dro is not None:
                self.dro.start()
        except BaseException:
            self.stop()
            raise
        self._started = True
        return self

    def stop(self) -> None:
        """Stop every simulator (idempotent); closes their sockets and joins their threads."""
        self.stage_server.stop()
        for server in (self.dro, self.rs485):
            if server is not None:
                server.stop()
        self._started = False

    def __enter__(self) -> WireBench:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def grbl(self) -> GrblEmulator:
        """The GRBL emulator (a bench whose ``sim.stage.controller`` is grbl)."""
        if not isinstance(self.stage_server, GrblEmulator):
            raise AttributeError(
                f"this simulated bench's stage controller is {self.sim.stage.controller}, "
                "not grbl (see stage_server)"
            )
        return self.stage_server

    @property
    def klipper(self) -> klipper_wire.MoonrakerEmulator:
        """The Moonraker + Klipper emulator (a bench whose ``sim.stage.controller`` is klipper)."""
        if not isinstance(self.stage_server, klipper_wire.MoonrakerEmulator):
            raise AttributeError(
                f"this simulated bench's stage controller is {self.sim.stage.controller}, "
                "not klipper (see stage_server)"
            )
        return self.stage_server

    @property
    def sample_period_s(self) -> float:
        """The analog-input module's conversion period in wall seconds (what its
        clients' bench file says)."""
        period = self.sim.sensors.sample_period_s
        return period * self.sim.time_scale if self.sim.time_scale > 0 else period

    @property
    def urls(self) -> dict[str, str]:
        """Bus name → ``socket://127.0.0.1:PORT`` of each simulator."""
        out = {"rs485": self.rs485.url, "motion": self.stage_server.url}
        if self.dro is not None:
            out["dro"] = self.dro.url
        return out

    # -- the bench file of real drivers -----------------------------------------
    def bench_dict(self) -> dict[str, Any]:
        """A bench file (docs/reference.md §5) of real drivers pointed at the running simulators.

        Every section is validated with the drivers' own config models, so a
        bench that would not load is never handed out.
        """
        opts = self.options
        sim = self.sim
        buses: dict[str, dict[str, Any]] = {
            "rs485": {
                "port": self.rs485.url,
                "baudrate": opts.baudrate,
                "parity": "N",
                "stopbits": 1,
                "timeout_s": opts.timeout_s,
                "retries": opts.retries,
            },
        }
        stage_buses, stage = self.controller.bench_section(self, self.stage_server)
        buses.update(stage_buses)
        sensors = {
            "driver": "hgc-modbus-ai",
            "bus": "rs485",
            "device_id": self.analog.device_id,
            "function": opts.sensors_function,
            "encoding": self.analog.encoding,
            "input_range_v": list(self.analog.input_range_v),
            "sample_period_s": self.sample_period_s,
            "channels": {
                name: {"channel": ch, "model": sim.sensors.model}
                for name, ch in self.analog.channels.items()
            },
        }
        encoders: dict[str, Any] | None = None
        if self.counter is not None:
            encoders = {
                "driver": "modbus-counter",
                "bus": "rs485",
                "device_id": self.counter.device_id,
                "function": opts.encoders_function,
                "word_order": self.counter.word_order,
                "counts_per_mm": self.counter.counts_per_mm,
                "channels": {ax: {"register": self.counter.registers[ax]} for ax in AXES},
            }
        elif self.dro is not None:
            buses["dro"] = {"port": self.dro.url, "baudrate": 9600, "timeout_s": 0.5}
            encoders = {"driver": "dro-ascii", "bus": "dro"}
        out: dict[str, Any] = {"name": f"{self.name}-wire", "buses": buses, "sensors": sensors}
        if encoders is not None:
            out["encoders"] = encoders
        out["stage"] = stage
        for bus in buses.values():
            BusConfig.model_validate(bus)
        for section in (sensors, encoders, stage):
            if section is not None:
                settings_model(str(section["driver"])).model_validate(section)
        return out
