"""The ``hil`` command (``main``), its subcommands for many runs and old logs (``tools``) and for
learning (``koopman``). The only place where the harness and the controller package meet: here the
audit is handed the controller's recompute, and training is wired to its data.

May import: everything.
"""
