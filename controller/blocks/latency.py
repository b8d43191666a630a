"""The loop's state->torque latency, measured as the run goes: from the stamps of the states answered
and the plant's reports of when each answer took effect (``applied_at_ns`` of its running Status).

Both are the plant's clock (plant time in lockstep, wall time in realtime), so their difference is the
whole loop: the state's way here, the step, the command's way back, the plant's wait to apply it. The
estimate is the floor of the last ``WINDOW`` reports, their minimum: what the loop achieves. A run's first
answers are late while the controller warms up (tens of ms, seen on the FR3) and a loaded machine adds
spikes; a median of a few such reports planned the FR3 two periods ahead and lost the path, while the
floor ignores late reports and still counts from the first one (the 3R at half a period of latency loses
the path within a quarter second without compensation). A lasting rise shows after a window.
"""

from __future__ import annotations

import threading
from collections import OrderedDict, deque

WINDOW = 25  # reports the floor is taken over: a quarter second at 100 Hz
STAMPS_KEPT = 256  # states whose stamps are remembered until their report comes (or does not)


class LatencyMeter:
    def __init__(self) -> None:
        self._stamps: OrderedDict[int, int] = OrderedDict()  # state seq -> its stamp, ns
        self._latencies: deque[float] = deque(maxlen=WINDOW)
        self._lock = threading.Lock()  # states and reports arrive on different Zenoh threads
        self.estimate_s = 0.0  # none measured yet: plan as if there were no latency

    def answered(self, state_seq: int, stamp_ns: int) -> None:
        with self._lock:
            self._stamps[state_seq] = stamp_ns
            if len(self._stamps) > STAMPS_KEPT:
                self._stamps.popitem(last=False)

    def applied(self, state_seq: int, applied_at_ns: int) -> None:
        """The plant's report that the answer to ``state_seq`` took effect at ``applied_at_ns``."""
        with self._lock:
            stamp = self._stamps.pop(state_seq, None)
            if stamp is None or applied_at_ns < stamp:
                return  # not a state this process answered (or a report that cannot be one)
            self._latencies.append((applied_at_ns - stamp) / 1e9)
            self.estimate_s = min(self._latencies)
