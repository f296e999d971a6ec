"""The ``orthod`` command line: thin commands that parse, call, print and exit.

``main`` holds the top-level Typer app and loads every other sub-command
module lazily (``orthod --version`` or ``check`` load no daemon, report or
driver they do not use). Each command module may import any package below
it — ``orthod.daemon``, ``orthod.campaign``, ``orthod.study``,
``orthod.report``, ``orthod.machine``, ``orthod.estimate`` and the shared
ground — and nothing imports ``orthod.cli``.
"""
