"""The contract between a run's processes and everything that reads their logs.

Wire messages and their CDR codec (``wire``), the words inside them (``vocabulary``), the scenario
schema (``scenario``, ``paths``), the joint-reference file (``reference``), the controller registry
(``controllers``), the run key and message MACs (``auth``), the error root and exit statuses (``errors``),
the strict pydantic base (``strict``).

May import: numpy, pydantic, yaml and the standard library only. Never MuJoCo, pinocchio or torch:
a controller written elsewhere needs only this to speak the wire (tests/test_architecture.py).
"""
