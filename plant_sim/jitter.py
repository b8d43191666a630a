"""Seeded timing jitter: latencies, drops, losses in bursts, partitions, duplicated and reordered commands,
drawn the same way in both clocks.

One generator per stream so that a change in how often one is drawn does not shift the others; the same
scenario and seed then give the same jitter, message for message. The streams are the children of
``np.random.SeedSequence(seed).spawn``:

0, 1  state and command latency          5, 6  burst loss of states and commands (Gilbert-Elliott)
2, 3  state and command drops            7, 8  latency spikes of states and commands
4     sensor noise (plant_sim.sensors)   9     duplicated commands, 10  reordered commands
"""

from __future__ import annotations

import numpy as np

from harness.contract.scenario import BurstLoss, Jitter, Latency

BURST_STREAMS = (5, 6)  # children 5 and 6 of the scenario seed (0..3: these, 4: sensor noise)
SPIKE_STREAMS = (7, 8)  # latency spikes of states and commands
DUPLICATE_STREAM = 9  # one draw per command accepted, duplicated or not
REORDER_STREAM = 10  # likewise


class LatencySampler:
    def __init__(self, spec: Latency, rng: np.random.Generator, spike_rng: np.random.Generator) -> None:
        self._const_ns = int(round(spec.constant_ms * 1e6))
        self._rand_ms = spec.random_ms
        self._exp = spec.distribution == "exponential"
        self._rng = rng
        self._spike_p, self._spike_ns = spec.spike_probability, int(round(spec.spike_ms * 1e6))
        self._spike_rng = spike_rng  # its own stream: spikes shift no latency draw of a run without them

    @property
    def zero(self) -> bool:
        """Every draw is 0."""
        return self._const_ns == 0 and self._rand_ms <= 0 and (self._spike_p <= 0 or self._spike_ns == 0)

    def sample_ns(self) -> int:
        spike = self._spike_ns if self._spike_p > 0 and self._spike_rng.random() < self._spike_p else 0
        if self._rand_ms <= 0:
            return self._const_ns + spike
        r = self._rng.exponential(self._rand_ms) if self._exp else self._rng.uniform(0.0, self._rand_ms)
        return self._const_ns + int(round(r * 1e6)) + spike


class JitterModel:
    """What the network does to each state and command of a run."""

    def __init__(self, spec: Jitter, seed: int) -> None:
        streams = np.random.SeedSequence(seed).spawn(max(SPIKE_STREAMS) + 1)
        self.state_latency = LatencySampler(spec.state_latency, np.random.default_rng(streams[0]),
                                            np.random.default_rng(streams[SPIKE_STREAMS[0]]))
        self.command_latency = LatencySampler(spec.command_latency, np.random.default_rng(streams[1]),
                                              np.random.default_rng(streams[SPIKE_STREAMS[1]]))
        self._state_drop = spec.state_drop_probability
        self._command_drop = spec.command_drop_probability
        self._state_rng = np.random.default_rng(streams[2])
        self._command_rng = np.random.default_rng(streams[3])
        burst = np.random.SeedSequence(seed).spawn(max(BURST_STREAMS) + 1)
        self._state_burst = (None if spec.state_burst_loss is None
                             else GilbertElliott(spec.state_burst_loss, np.random.default_rng(burst[BURST_STREAMS[0]])))
        self._command_burst = (None if spec.command_burst_loss is None
                               else GilbertElliott(spec.command_burst_loss, np.random.default_rng(burst[BURST_STREAMS[1]])))
        self._partitions = list(spec.partitions)
        streams = np.random.SeedSequence(seed).spawn(REORDER_STREAM + 1)
        self._duplication, self._reorder = spec.command_duplication, spec.command_reorder
        self._duplicate_rng = np.random.default_rng(streams[DUPLICATE_STREAM])
        self._reorder_rng = np.random.default_rng(streams[REORDER_STREAM])

    def duplicate_lag_ns(self) -> int | None:
        """For a command accepted: the lag of its copy after it, or None when it is not duplicated."""
        d = self._duplication
        if d is None or self._duplicate_rng.random() >= d.probability:
            return None
        return int(round(d.lag_ms * 1e6))

    def reorder_delay_ns(self) -> int:
        """For a command accepted: how long it is held back beyond its latency (0: not at all)."""
        r = self._reorder
        if r is None or self._reorder_rng.random() >= r.probability:
            return 0
        return int(round(r.delay_ms * 1e6))

    def drop_state(self, t_s: float) -> bool:
        """Whether the state sampled at run time ``t_s`` is lost: a partition, a burst, or at random."""
        burst = self._state_burst is not None and self._state_burst.lost()
        random = self._state_drop > 0 and self._state_rng.random() < self._state_drop
        return self.partitioned(t_s) or burst or random

    def drop_command(self, t_s: float) -> bool:
        burst = self._command_burst is not None and self._command_burst.lost()
        random = self._command_drop > 0 and self._command_rng.random() < self._command_drop
        return self.partitioned(t_s) or burst or random

    def partitioned(self, t_s: float) -> bool:
        return any(p.onset_s - 1e-12 <= t_s < p.onset_s + p.duration_s - 1e-12 for p in self._partitions)


class GilbertElliott:
    """The two-state loss chain of harness.contract.scenario.BurstLoss; starts good; one step per message."""

    def __init__(self, spec: BurstLoss, rng: np.random.Generator) -> None:
        self.spec, self._rng, self.bad = spec, rng, False

    def lost(self) -> bool:
        u_switch, u_loss = self._rng.random(2)  # two draws per message, whatever the state: a fixed stream
        self.bad = (u_switch >= self.spec.p_leave_bad) if self.bad else (u_switch < self.spec.p_enter_bad)
        return u_loss < (self.spec.loss_in_bad if self.bad else self.spec.loss_in_good)
