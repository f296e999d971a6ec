"""The estimator: pure functions, arrays in, results out, no I/O.

Frames: points are in the measurement frame Q-UVW (sensor readings u, v, w
in mm); stage positions (commanded, encoders) in O-XYZ machine coordinates.

It holds the analysis (``analysis``: the single run; ``batch``: the same
rules vectorised over Monte Carlo trials; ``rejection``: the one gross-error
rule both run), the results document as typed models (``results``), the
uncertainty, budget, drift, calibration, straightness and sequential
decisions. It may import only ``orthod.errors`` (and numpy, scipy,
pydantic): no I/O, no ``drivers``, no ``sim_backends``, nothing else of
orthod; everything above may import it (docs/estimator.md says where each
rule lives).
"""
