"""A campaign from plan to results: the plan (points, limits, time model), the
sequencer that moves and reads, closed-loop positioning, the runner that owns
a run directory end to end, resume and re-analysis, and bench access.

It may import ``orthod.report`` (a run writes its certificate),
``orthod.machine`` (compensated runs), ``orthod.estimate``, the shared
ground (``config``, ``errors``, ``store``, ``locks``, ``yamlio``,
``traceability``) and the device interfaces of ``drivers``; never
``orthod.cli``, ``orthod.daemon`` or ``orthod.study``.
"""
