"""Sensor faults: what the plant publishes as the arm's state, not what the arm does.

The physics never sees these (plant_sim.physics); the state message does. Each active fault of the
scenario's list maps the measurement in turn, in the list's order (docs/faults.md defines each):
noise ``+ N(0, std)``, bias ``+ b``, drift ``+ rate (t - onset)``, stuck (the joints' values at the onset,
held), quantisation (``round(q / s) s``, s = 2 pi / counts). A delay comes first, wherever it is in the list:
the others act on the late state, as they would on a sensor whose reading reaches the plant late. The
delayed state is the true one of as many physics steps ago, from a ring buffer the plant fills before each
physics step (``record``); before the run has that much history, the first state recorded. The noise has a
generator of its own, seeded by the scenario, so the same seed gives the same noise and changes nothing
else's random draws.
"""

from __future__ import annotations

import numpy as np

from harness.contract.scenario import (
    SENSOR_FAULTS,
    DisturbanceSpec,
    EncoderQuantization,
    SensorBias,
    SensorDelay,
    SensorDrift,
    SensorNoise,
    SensorStuck,
)

NOISE_STREAM = 4  # a child of the scenario seed; plant_sim.jitter lists them all


class SensorModel:
    def __init__(self, disturbances: list[DisturbanceSpec], nq: int, seed: int,
                 physics_rate_hz: float = 1000.0, fired: list[float | None] | None = None) -> None:
        """``fired``: when each of ``disturbances`` with a condition onset fired, kept up to date by the one who
        watches the conditions (plant_sim.physics.ArmPhysics.fired); None when there are none."""
        index = [i for i, d in enumerate(disturbances) if isinstance(d, SENSOR_FAULTS)]
        self.faults = [disturbances[i] for i in index]
        self._fired = fired if fired is not None else [None] * len(disturbances)
        self._index = index
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(NOISE_STREAM + 1)[NOISE_STREAM])
        self._frozen: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # fault index -> (q, dq) at its onset
        self.nq = nq
        # delays in physics steps; active ones add up (two late links in series)
        self._delays = [(i, round(f.delay_s * physics_rate_hz)) for i, f in enumerate(self.faults)
                        if isinstance(f, SensorDelay)]
        size = sum(n for _i, n in self._delays) + 1 if self._delays else 0
        self._past_q, self._past_dq = np.zeros((size, nq)), np.zeros((size, nq))
        self._recorded = 0  # physics steps recorded: the index of the next

    @property
    def delayed(self) -> bool:
        """Whether the plant must ``record`` the true state before each physics step."""
        return bool(self._delays)

    def record(self, q: np.ndarray, dq: np.ndarray) -> None:
        """The true state at the start of a physics step, into the ring buffer (allocates nothing)."""
        k = self._recorded % len(self._past_q)
        self._past_q[k] = q
        self._past_dq[k] = dq
        self._recorded += 1

    def measure(self, t_s: float, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The measured (q, dq) at plant time ``t_s`` of the true ones (fresh arrays)."""
        lag = sum(n for i, n in self._delays if self.faults[i].active(t_s, self._fired[self._index[i]]))
        if lag and self._recorded:
            # the state now is step ``_recorded`` (not yet recorded: it is recorded before its step)
            k = max(self._recorded - lag, 0) % len(self._past_q)
            q, dq = self._past_q[k].copy(), self._past_dq[k].copy()
        else:
            q, dq = q.copy(), dq.copy()
        for i, f in enumerate(self.faults):
            fired = self._fired[self._index[i]]
            if not f.active(t_s, fired):
                self._frozen.pop(i, None)
                continue
            s = f.strength(t_s, fired)  # the profile's factor (1 for a constant one)
            if isinstance(f, SensorNoise):
                q += self._rng.standard_normal(self.nq) * np.asarray(f.q_std, float) * s
                dq += self._rng.standard_normal(self.nq) * np.asarray(f.dq_std, float) * s
            elif isinstance(f, SensorBias):
                q += np.asarray(f.q, float) * s
                dq += np.asarray(f.dq, float) * s
            elif isinstance(f, SensorDrift):
                q += np.asarray(f.q_rate, float) * (t_s - f.onset(fired)) * s
                dq += np.asarray(f.dq_rate, float) * (t_s - f.onset(fired)) * s
            elif isinstance(f, SensorStuck):
                held = self._frozen.setdefault(i, (q[f.joints].copy(), dq[f.joints].copy()))
                q[f.joints], dq[f.joints] = held
            elif isinstance(f, EncoderQuantization):
                step = 2 * np.pi / f.counts_per_rev
                q = np.round(q / step) * step
        return q, dq
