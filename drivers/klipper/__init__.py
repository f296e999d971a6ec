"""``klipper``: a Klipper printer or CNC through Moonraker's HTTP API (docs/reference.md §12).

- :mod:`drivers.klipper.config`: the bench-file settings (``url``,
  ``api_key_file``, …).
- :mod:`drivers.klipper.moonraker`: Moonraker's request/response shape and
  its errors, over httpx.
- :mod:`drivers.klipper.skew`: skew correction in Klipper's terms
  (``SET_SKEW`` lengths, the factors in force).
- :mod:`drivers.klipper.stage`: the stage (:class:`KlipperStage`).

This ``__init__`` imports nothing, so that loading a bench file (which
imports :mod:`drivers.klipper.config`) does not load httpx.
"""
