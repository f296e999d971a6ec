"""orthod: orthogonality and straightness of three-axis stage trajectories."""

__version__ = "0.1.0"
