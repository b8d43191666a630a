"""Seeded timing jitter: latencies and drops, drawn the same way in both clocks.

One generator per stream (state latency, command latency, drops) so that a
change in how often one is drawn does not shift the others; the same scenario
and seed then give the same jitter, message for message.
"""

from __future__ import annotations

import numpy as np

from harness.contract.scenario import Jitter, Latency


class LatencySampler:
    def __init__(self, spec: Latency, rng: np.random.Generator) -> None:
        self._const_ns = int(round(spec.constant_ms * 1e6))
        self._rand_ms = spec.random_ms
        self._exp = spec.distribution == "exponential"
        self._rng = rng

    def sample_ns(self) -> int:
        if self._rand_ms <= 0:
            return self._const_ns
        r = self._rng.exponential(self._rand_ms) if self._exp else self._rng.uniform(0.0, self._rand_ms)
        return self._const_ns + int(round(r * 1e6))


class JitterModel:
    """What the network does to each state and command of a run."""

    def __init__(self, spec: Jitter, seed: int) -> None:
        streams = np.random.SeedSequence(seed).spawn(4)
        self.state_latency = LatencySampler(spec.state_latency, np.random.default_rng(streams[0]))
        self.command_latency = LatencySampler(spec.command_latency, np.random.default_rng(streams[1]))
        self._state_drop = spec.state_drop_probability
        self._command_drop = spec.command_drop_probability
        self._state_rng = np.random.default_rng(streams[2])
        self._command_rng = np.random.default_rng(streams[3])

    def drop_state(self) -> bool:
        return self._state_drop > 0 and self._state_rng.random() < self._state_drop

    def drop_command(self) -> bool:
        return self._command_drop > 0 and self._command_rng.random() < self._command_drop
