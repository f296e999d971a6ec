"""``orthod serve``: the instrument daemon that owns one bench (docs/reference.md §8).

One process owns the bench's buses and devices; one worker thread is the
only code that touches them (:mod:`orthod.daemon.worker`). HTTP handlers
(:mod:`orthod.daemon.app`) only read state and queue requests to that
worker, so a slow or misbehaving client can never stall acquisition.
Runs are the same run directories ``orthod run`` writes
(:func:`orthod.campaign.runner.execute`), kept under ``--runs-dir`` and listed again
after a restart (:mod:`orthod.daemon.runs`).

It may import ``orthod.campaign`` (a daemon run is a campaign run),
``orthod.machine`` (orthogonal moves), ``orthod.estimate``, the shared
ground and the device interfaces of ``drivers``; never ``orthod.cli`` (the
``serve``/``submit``/``status``/``abort`` commands live in
``orthod.cli.daemon_client``) nor ``sim_backends``.
"""
