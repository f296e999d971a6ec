"""The estimator: pure functions, arrays in, results out, no I/O.

Frames: points are in the measurement frame Q-UVW (sensor readings u, v, w
in mm); stage positions (commanded, encoders) in O-XYZ machine coordinates.
"""
