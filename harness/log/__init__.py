"""Run logs (MCAP): writing them live (``recorder``), reading them into arrays (``reader``), sealing
(``seal``), salvaging a cut one (``recover``), putting one back on Zenoh (``replay``), summarising one
(``info``), and what a log records about the software (``provenance``).

May import: harness.contract, harness.transport (replay opens a session), mcap, zstandard, numpy.
"""
