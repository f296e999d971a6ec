"""The estimator: pure functions, arrays in, results out, no I/O.

Frames: points are in the measurement frame Q-UVW (sensor readings u, v, w
in mm); stage positions (commanded, encoders) in O-XYZ machine coordinates.

It holds the analysis (``analysis``: the single run; ``batch``: the same
rules vectorised over Monte Carlo trials; ``rejection``: the one gross-error
rule both run), the results document as typed models (``results``), the
uncertainty, budget, drift, calibration, straightness and sequential
decisions. It may import only ``orthod.errors`` (and numpy, scipy,
pydantic): no I/O, no ``drivers``, no ``sim_backends``, nothing else of
orthod — except that ``results``, the document's module, reads a results.json
file (bounded, through ``orthod.safe_read``: the one reader and check of the
document, :func:`~orthod.estimate.results.read_results_json`); everything
above may import it (docs/estimator.md says where each rule lives).
"""
