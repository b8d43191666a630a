"""Zenoh as the run uses it: sessions (``session``), one process's presence on the wire (``node``), and
the plant endpoint that plant_sim and fr3_bridge share (``endpoint``: command acceptance, counters,
applied-command status).

May import: harness.contract, zenoh, numpy.
"""
