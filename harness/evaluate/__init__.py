"""Judging a run from its log alone: metrics (``metrics``), checks with one verdict vocabulary
(``checks``), regression baselines (``baseline``), re-deriving a run (``audit``, which is handed the
controller as a callable instead of importing it), and what a run, its repeats, a suite job and a suite
came to (``results``: the types harness.present shows and harness.run makes).

May import: harness.contract, harness.model, harness.log.
"""
