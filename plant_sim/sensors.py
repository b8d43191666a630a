"""Sensor faults: what the plant publishes as the arm's state, not what the arm does.

The physics never sees these (plant_sim.physics); the state message does. Each active fault of the
scenario's list maps the measurement in turn, in the list's order, by its effect's ``sense``
(harness.model.faults; docs/faults.md defines each):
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

from harness.contract.scenario import DisturbanceSpec
from harness.model.faults import fault_effects
from harness.model.robots import Robot

NOISE_STREAM = 4  # a child of the scenario seed; plant_sim.jitter lists them all


class SensorModel:
    def __init__(self, disturbances: list[DisturbanceSpec], robot: Robot, seed: int,
                 physics_rate_hz: float = 1000.0, fired: list[float | None] | None = None) -> None:
        """``fired``: when each of ``disturbances`` with a condition onset fired, kept up to date by the one who
        watches the conditions (plant_sim.physics.ArmPhysics.fired); None when there are none."""
        effects = fault_effects(disturbances, robot, physics_rate_hz)
        index = [i for i, e in enumerate(effects) if e.acts_in("sense") or e.delay_steps]
        self.faults = [disturbances[i] for i in index]
        self._effects = [effects[i] for i in index]
        self._fired = fired if fired is not None else [None] * len(disturbances)
        self._index = index
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(NOISE_STREAM + 1)[NOISE_STREAM])
        self.nq = robot.nq
        # delays in physics steps; active ones add up (two late links in series)
        self._delays = [(i, e.delay_steps) for i, e in enumerate(self._effects) if e.delay_steps]
        size = sum(n for _i, n in self._delays) + 1 if self._delays else 0
        self._past_q, self._past_dq = np.zeros((size, self.nq)), np.zeros((size, self.nq))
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
                self._effects[i].rest()
                continue
            s = f.strength(t_s, fired)  # the profile's factor (1 for a constant one)
            self._effects[i].sense(q, dq, t_s, fired, s, self._rng)
        return q, dq
