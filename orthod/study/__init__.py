"""Simulation studies (``orthod simulate``): the paper's Section 4 sensitivity
model, Monte Carlo studies of whole campaigns, and the campaigns they run.

It may import ``orthod.campaign``, ``orthod.estimate``, the shared ground and
``sim_backends`` (a study is a simulation); never ``orthod.cli`` or
``orthod.daemon``.
"""
