"""Device interfaces and real hardware drivers.

`drivers.base` defines what orthod needs from a bench (displacement sensors,
linear encoders, a stage); `drivers.errors` the typed errors every device,
real or simulated, raises. Real drivers (Modbus analog-input and counter
modules, DRO box, GRBL) live beside them; simulated devices implementing the
same interfaces live in `sim_backends`.
"""
