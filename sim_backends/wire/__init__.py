"""Wire-level simulators: the real protocols on loopback TCP, on the bench model.

Each simulator serves one line on ``socket://127.0.0.1:PORT`` from a
background thread: the RS-485 line (a Modbus RTU analog-input module and a
counter module, pymodbus server), the GRBL 1.1 controller and the DRO box.
They all read and move one :class:`sim_backends.bench.BenchModel`, so the
real drivers see the same physics as the in-process sim.

Start them all with :class:`sim_backends.wire.bench.WireBench` (a context
manager). This package's ``__init__`` imports nothing, because
:mod:`sim_backends.config` imports :mod:`sim_backends.wire.faults`.
"""
