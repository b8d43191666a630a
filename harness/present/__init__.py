"""What people look at: the run plot (``plot``), the one-screen summary (``summary``), the suite's
HTML page, junit XML and JSON summary (``suite_report``).

May import: harness.contract, harness.model, harness.log, harness.evaluate (the run, suite and job results
are harness.evaluate.results).
"""
