"""Simulated hardware: one physical model of the bench (`bench`), in-process
devices on it (`devices`), and wire-level simulators that serve the real
protocols (`wire`)."""
