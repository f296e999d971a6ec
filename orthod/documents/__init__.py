"""The run's documents other than results.json, as typed models: each record of
events.jsonl (:mod:`orthod.documents.events`).

Ground of the layer table (tests/test_layers.py): the store writes these
records and every layer above reads them — the campaign's runner and
sequencer, the report, the daemon and the CLI — so they sit below all of
them. The package imports pydantic and nothing of orthod, drivers or
sim_backends. (results.json's models are the estimator's,
:mod:`orthod.estimate.results`, and follow the same convention.)
"""
