"""Making runs: one scenario through real processes (``runner``: prepare, launch, supervise, score),
suite files (``suite``), their executor and worker (``executor``, ``worker``), training-data collection
(``collect``), the conformance run of an external controller (``conform``), stopping in order on a signal
(``signals``), and what the runner and the executor share about processes (``processes``).

May import: every harness layer above it except cli; never a controller, plant or bridge module (it
starts them as processes).
"""
