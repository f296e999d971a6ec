"""One RS-485 line on loopback TCP: an analog-input module and a counter module.

Served by pymodbus 3.16's ``ModbusTcpServer`` with the RTU framer, so the
bytes on the socket are RTU frames (device id, PDU, CRC-16) exactly as on
the twisted pair, and the two slaves answer at their own device ids on the
one port, as two modules share one line. Each slave is a pymodbus
``SimDevice`` whose ``action`` hook fills the registers from the physical
model at the moment of the read.

- Analog-input module (ADAM-4017+ style): it converts all channels together
  once per conversion period (``sim.sensors.sample_period_s``; the ADAM-4017+
  manual gives about 10 samples/s) and its registers hold the last
  conversion, so requests sooner than one period apart read the same codes;
  with a period of 0 every request reads a new conversion. The conversion
  itself (noise, drift, where the stage stood when it was taken) is the
  physical model's (:meth:`BenchModel.read_raw`), the same one the
  in-process sensors read.

  It has 8 channels, channel n in register n, readable with FC03 (holding)
  and FC04 (input); 16-bit codes over the input range in offset-binary or
  two's complement. Channels of sensors A, B, C carry the HG-C analog output
  of the model; unused channels read 0 V.
- Counter module: one signed 32-bit count per axis in two registers at the
  configured first register, word order little (low word first, Advantech)
  or big (Leadshine), counts = encoder position in mm × counts_per_mm.

A request to a device id nobody has gets no reply, as on a real line.
Faults (:mod:`sim_backends.wire.faults`) act per device: dropped replies,
corrupted CRC, exception 6 (busy), link drop after N requests, sensors in
alarm. The server runs its asyncio loop in a background thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Literal, Self

from pymodbus.constants import ExcCodes
from pymodbus.framer import FramerType
from pymodbus.server import ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler
from pymodbus.simulator import DataType, SimData, SimDevice

from drivers.analog import ALARM_V, volts_to_raw
from drivers.base import AXES, SENSOR_NAMES
from sim_backends.bench import BenchModel
from sim_backends.wire.faults import (
    STREAM_ENCODERS,
    STREAM_SENSORS,
    AnalogInputFaults,
    FaultDice,
    ModbusFaults,
)
from sim_backends.wire.loopback import LOOPBACK, LoopbackServer

N_AI_CHANNELS = 8


@dataclass(frozen=True)
class AnalogInputModule:
    """Settings of the simulated analog-input module (what its bench section says)."""

    device_id: int = 1
    #: sensor name → channel (= register)
    channels: dict[str, int] = field(default_factory=lambda: {"a": 0, "b": 1, "c": 2})
    encoding: Literal["offset-binary", "twos-complement"] = "offset-binary"
    input_range_v: tuple[float, float] = (-5.0, 5.0)


@dataclass(frozen=True)
class CounterModule:
    """Settings of the simulated 32-bit counter module."""

    device_id: int = 2
    counts_per_mm: float = 10000.0
    word_order: Literal["little", "big"] = "little"
    #: axis → first of its two registers
    registers: dict[str, int] = field(default_factory=lambda: {"x": 0, "y": 2, "z": 4})


def count_words(count: int, word_order: str) -> tuple[int, int]:
    """A signed 32-bit count as the two registers on the wire, in ``word_order``."""
    value = count & 0xFFFFFFFF  # two's complement, wrapping like the module's counter
    low, high = value & 0xFFFF, value >> 16
    return (low, high) if word_order == "little" else (high, low)


@dataclass(eq=False)
class _Slave(ABC):
    """One Modbus slave on the line: its registers, its faults, its dice.

    Its ``n_registers`` registers are filled from the model as each read is
    served (:meth:`fill`). Writes are refused (the modules' configuration
    registers are not simulated), and the busy fault answers exception 6
    before anything is read.
    """

    name: str
    device_id: int
    n_registers: int
    faults: ModbusFaults
    dice: FaultDice

    def sim_device(self) -> SimDevice:
        """The pymodbus device serving this slave's registers."""
        return SimDevice(
            self.device_id,
            simdata=[SimData(0, count=self.n_registers, values=0, datatype=DataType.REGISTERS)],
            action=self.action,
        )

    async def action(
        self,
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        """pymodbus's hook as a request is served: refuse writes, roll busy, then :meth:`fill`."""
        if set_values is not None:
            # The module's configuration registers are not simulated.
            return ExcCodes.ILLEGAL_ADDRESS
        if self.dice.roll(self.faults.busy_probability):
            return ExcCodes.DEVICE_BUSY
        self.fill(start_address, registers)
        return None

    @abstractmethod
    def fill(self, start_address: int, registers: list[int]) -> None:
        """Put the module's values into ``registers`` (the first at ``start_address``)."""


class _AnalogInputSlave(_Slave):
    def __init__(
        self, model: BenchModel, spec: AnalogInputModule, faults: AnalogInputFaults, seed: int
    ) -> None:
        super().__init__(
            "sensors", spec.device_id, N_AI_CHANNELS, faults, FaultDice(seed, STREAM_SENSORS)
        )
        self.faults: AnalogInputFaults = faults
        self.model = model
        self.spec = spec
        self.reads = 0  # module reads that reached the ADC (for out_of_range after N)
        self._zero = volts_to_raw(0.0, spec.encoding, spec.input_range_v)
        self._alarm = volts_to_raw(ALARM_V, spec.encoding, spec.input_range_v)

    def fill(self, start_address: int, registers: list[int]) -> None:
        """The channel registers, from the model's last conversion."""
        raws = self.model.read_raw()  # the module's last conversion of all channels
        reads_before = self.reads
        self.reads += 1
        alarm_after = self.faults.out_of_range
        for ch in range(N_AI_CHANNELS):
            registers[ch - start_address] = self._zero
        for name, raw in zip(SENSOR_NAMES, raws, strict=True):
            channel = self.spec.channels.get(name)
            if channel is None:
                continue
            after = alarm_after.get(name)
            code = self._alarm if after is not None and reads_before >= after else raw
            registers[channel - start_address] = code


class _CounterSlave(_Slave):
    def __init__(
        self, model: BenchModel, spec: CounterModule, faults: ModbusFaults, seed: int
    ) -> None:
        n_registers = max(spec.registers.values()) + 2
        super().__init__(
            "encoders", spec.device_id, n_registers, faults, FaultDice(seed, STREAM_ENCODERS)
        )
        self.model = model
        self.spec = spec

    def fill(self, start_address: int, registers: list[int]) -> None:
        """Latch the three counters from the rulers of the model."""
        mm = self.model.read_encoders_mm()
        for axis, value in zip(AXES, mm, strict=True):
            first = self.spec.registers.get(axis)
            if first is None:
                continue
            count_ = round(float(value) * self.spec.counts_per_mm)
            w0, w1 = count_words(count_, self.spec.word_order)
            registers[first - start_address] = w0
            registers[first + 1 - start_address] = w1


class _FaultyRequestHandler(ServerRequestHandler):
    """pymodbus's per-connection handler, with the line's faults in the reply path."""

    def __init__(self, owner: _LineTcpServer, *args: object) -> None:
        # pymodbus 3.16 leaves ServerRequestHandler.__init__ unannotated
        super().__init__(owner, *args)  # type: ignore[no-untyped-call]
        self.line = owner.line
        self.requests: Counter[int] = Counter()  # per device id, on this connection
        self._corrupt_next = False

    async def handle_request(self) -> None:
        pdu = self.last_pdu
        if not pdu:
            return
        slave = self.line.slaves.get(pdu.dev_id)
        if slave is None:
            # Nobody at that address on an RS-485 line: silence, the master times out.
            self.line.count("unanswered")
            return
        self.requests[pdu.dev_id] += 1
        self.line.count(f"requests.{slave.name}")
        faults = slave.faults
        limit = faults.disconnect_after_requests
        if limit is not None and self.requests[pdu.dev_id] > limit:
            self.line.count(f"disconnects.{slave.name}")
            self.close()
            return
        if slave.dice.roll(faults.drop_probability):
            self.line.count(f"dropped.{slave.name}")
            return
        self._corrupt_next = slave.dice.roll(faults.corrupt_probability)
        # pymodbus 3.16 leaves ServerRequestHandler.handle_request unannotated
        await super().handle_request()  # type: ignore[no-untyped-call]

    def server_send(self, pdu: Any, addr: Any) -> None:  # pymodbus leaves these untyped
        if not pdu:
            return
        packet = self.framer.buildFrame(pdu)
        if self._corrupt_next:
            self._corrupt_next = False
            self.line.count(f"corrupted.{self.line.slave_name(pdu)}")
            # Flip bits of the CRC's low byte: the frame arrives whole but fails its check.
            packet = packet[:-2] + bytes([packet[-2] ^ 0x5A]) + packet[-1:]
        if getattr(pdu, "exception_code", 0) == ExcCodes.DEVICE_BUSY:
            self.line.count(f"busy.{self.line.slave_name(pdu)}")
        self.send(packet, addr)


class _LineTcpServer(ModbusTcpServer):
    def __init__(self, line: ModbusLineServer, devices: list[SimDevice], port: int) -> None:
        self.line = line
        super().__init__(devices, framer=FramerType.RTU, address=(line.host, port))

    def callback_new_connection(self) -> _FaultyRequestHandler:
        self.line.count("connections")
        return _FaultyRequestHandler(self, self.trace_packet, self.trace_pdu, self.trace_connect)


class ModbusLineServer(LoopbackServer):
    """An RS-485 line with an analog-input module and/or a counter module.

    Usage::

        with ModbusLineServer(model, analog=AnalogInputModule(), counter=CounterModule()) as s:
            port = s.url            # "socket://127.0.0.1:PORT"

    ``sensor_faults`` and ``encoder_faults`` may be reassigned while serving.
    ``stats`` counts requests, connections and injected faults per device.
    """

    def __init__(
        self,
        model: BenchModel,
        *,
        analog: AnalogInputModule | None = None,
        counter: CounterModule | None = None,
        sensor_faults: AnalogInputFaults | None = None,
        encoder_faults: ModbusFaults | None = None,
        seed: int = 0,
        host: str = LOOPBACK,
        port: int = 0,
    ) -> None:
        if analog is None and counter is None:
            raise ValueError("a line needs at least one module")
        if analog is not None and counter is not None and analog.device_id == counter.device_id:
            raise ValueError(f"both modules at device id {analog.device_id}")
        super().__init__(host=host, port=port)
        self.model = model
        self.slaves: dict[int, _Slave] = {}
        self.analog: _AnalogInputSlave | None = None
        self.counter: _CounterSlave | None = None
        if analog is not None:
            self.analog = _AnalogInputSlave(
                model, analog, sensor_faults or AnalogInputFaults(), seed
            )
            self.slaves[analog.device_id] = self.analog
        if counter is not None:
            self.counter = _CounterSlave(model, counter, encoder_faults or ModbusFaults(), seed)
            self.slaves[counter.device_id] = self.counter
        self.stats: Counter[str] = Counter()
        self._stats_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: _LineTcpServer | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    # -- faults, reassignable at run time ---------------------------------------
    @property
    def sensor_faults(self) -> AnalogInputFaults:
        assert self.analog is not None
        return self.analog.faults

    @sensor_faults.setter
    def sensor_faults(self, faults: AnalogInputFaults) -> None:
        if self.analog is not None:
            self.analog.faults = faults

    @property
    def encoder_faults(self) -> ModbusFaults:
        assert self.counter is not None
        return self.counter.faults

    @encoder_faults.setter
    def encoder_faults(self, faults: ModbusFaults) -> None:
        if self.counter is not None:
            self.counter.faults = faults

    def count(self, key: str) -> None:
        with self._stats_lock:
            self.stats[key] += 1

    def slave_name(self, pdu: object) -> str:
        slave = self.slaves.get(getattr(pdu, "dev_id", -1))
        return slave.name if slave else "?"

    # -- life cycle --------------------------------------------------------------
    def start(self, timeout_s: float = 5.0) -> Self:
        """Listen (in a background thread); returns once the port accepts connections."""
        if self._thread is not None:
            return self
        self._thread = threading.Thread(target=self._run, name="wire-modbus", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError(f"Modbus line server did not start within {timeout_s} s")
        if self._error is not None:
            self._thread.join(1.0)
            self._thread = None
            raise RuntimeError(
                f"Modbus line server cannot listen on {self.host}:{self.requested_port}: "
                f"{self._error}"
            )
        return self

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported to start(); the thread must not die silently
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        devices = [slave.sim_device() for slave in self.slaves.values()]
        try:
            self._server = _LineTcpServer(self, devices, self.requested_port)
            await self._server.serve_forever(background=True)
        except Exception as exc:
            self._error = exc
            self._ready.set()
            return
        self._loop = asyncio.get_running_loop()
        # pymodbus types its listening transport as a BaseTransport; a TCP server's is an
        # asyncio Server, whose sockets hold the port the OS chose
        self.port = self._server.transport.sockets[0].getsockname()[1]  # type: ignore[attr-defined]
        self._ready.set()
        await self._server.serving

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close the listener and every connection; joins the thread."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        if self._loop is not None and self._server is not None and not self._loop.is_closed():
            # RuntimeError: the loop is already gone, nothing left to close.
            with contextlib.suppress(RuntimeError, TimeoutError):
                # pymodbus 3.16 leaves ModbusProtocol's server shutdown() unannotated
                stopping = self._server.shutdown()  # type: ignore[no-untyped-call]
                asyncio.run_coroutine_threadsafe(stopping, self._loop).result(timeout_s)
        thread.join(timeout_s)
        self._ready.clear()
