"""A run's compensation applied to a machine (docs/reference.md §9).

``transform``: one implementation of r ↦ o + C·(r − o) and of the three skew
factors, used by the daemon's orthogonal moves, verification runs, ``orthod
export`` and ``orthod compensate``. ``export``: the factors in each
controller's own terms. ``gcode``: ``orthod compensate``, a program streamed
through the rewriter (``gcode_rewriter``: modal state and commanded moves;
``gcode_syntax``: reading a line; ``gcode_arcs``: arcs as chords).

It may import ``orthod.estimate`` (the results document a compensation
comes from), the shared ground (``config``, ``errors``) and the device
interfaces of ``drivers`` (``drivers.base``: a stage's travel rule); never
``orthod.report``, ``orthod.campaign`` or anything above, nor
``sim_backends``.
"""
