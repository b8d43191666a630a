"""Sensor faults: what the plant publishes as the arm's state, not what the arm does.

The physics never sees these (plant_sim.physics); the state message does. Each active fault of the
scenario's list maps the measurement in turn, in the list's order (docs/faults.md defines each):
noise ``+ N(0, std)``, bias ``+ b``, drift ``+ rate (t - onset)``, stuck (the joints' values at the onset,
held), quantisation (``round(q / s) s``, s = 2 pi / counts). The noise has a generator of its own, seeded by
the scenario, so the same seed gives the same noise and changes nothing else's random draws.
"""

from __future__ import annotations

import numpy as np

from harness.contract.scenario import (
    SENSOR_FAULTS,
    DisturbanceSpec,
    EncoderQuantization,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorStuck,
)

NOISE_STREAM = 4  # child 0..3 of the scenario seed are the jitter's (plant_sim.jitter)


class SensorModel:
    def __init__(self, disturbances: list[DisturbanceSpec], nq: int, seed: int) -> None:
        self.faults = [d for d in disturbances if isinstance(d, SENSOR_FAULTS)]
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(NOISE_STREAM + 1)[NOISE_STREAM])
        self._frozen: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # fault index -> (q, dq) at its onset
        self.nq = nq

    def measure(self, t_s: float, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The measured (q, dq) at plant time ``t_s`` of the true ones (fresh arrays)."""
        q, dq = q.copy(), dq.copy()
        for i, f in enumerate(self.faults):
            if not f.active(t_s):
                self._frozen.pop(i, None)
                continue
            s = f.strength(t_s)  # the profile's factor (1 for a constant one)
            if isinstance(f, SensorNoise):
                q += self._rng.standard_normal(self.nq) * np.asarray(f.q_std, float) * s
                dq += self._rng.standard_normal(self.nq) * np.asarray(f.dq_std, float) * s
            elif isinstance(f, SensorBias):
                q += np.asarray(f.q, float) * s
                dq += np.asarray(f.dq, float) * s
            elif isinstance(f, SensorDrift):
                q += np.asarray(f.q_rate, float) * (t_s - f.onset_s) * s
                dq += np.asarray(f.dq_rate, float) * (t_s - f.onset_s) * s
            elif isinstance(f, SensorStuck):
                held = self._frozen.setdefault(i, (q[f.joints].copy(), dq[f.joints].copy()))
                q[f.joints], dq[f.joints] = held
            elif isinstance(f, EncoderQuantization):
                step = 2 * np.pi / f.counts_per_rev
                q = np.round(q / step) * step
        return q, dq
