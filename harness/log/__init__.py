"""Run logs (MCAP): writing them live (``recorder``), reading them into arrays (``reader``), sealing
(``seal``, and signing the seal: ``signing``), the one diagnosis of a damaged one (``integrity``), salvaging it (``recover``), putting one back on
Zenoh (``replay``), summarising one (``info``), what a log records about the software (``provenance``),
and a data folder's manifest (``manifest``).

May import: harness.contract, harness.transport (replay opens a session), mcap, zstandard, numpy.
"""
