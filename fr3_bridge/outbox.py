"""The 1 kHz loop's way out: rows in a preallocated ring and queued calls, put on the wire by one thread.

A Zenoh put with its encoding and MAC costs tens of microseconds and can block on the session: not for
the 1 kHz loop to wait on (bench/bridge.md, "What is not in the loop"). So the loop only copies each
cycle's state into the next ring row (one ``state_raw`` record per row; a row with a state sequence number
is also that control step's ``state``) and queues whatever else it has to say (applied statuses, events)
as calls.
The publisher thread sends rows and calls in the order the loop made them: a call queued while row r
was being filled goes out after row r-1 and before row r.

The thread also audits each row (what the robot reports it was sent, against the limits): the proof that
the guard held, which the robot does not need within the cycle.

The ring holds seconds of rows; should the thread fall further behind than that, the oldest unsent rows
are lost and counted (``overruns``) rather than the loop ever waiting.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable

import numpy as np

from harness.contract import auth, wire
from harness.transport.node import Node

ROWS = 4096  # 4 s of 1 kHz rows
IDLE_WAKE_S = 0.005  # no state for this long (move, hold, stop phases): send the raw rows anyway


class Outbox:
    def __init__(self, node: Node, names: tuple[str, ...], raw_pub, tau_max: np.ndarray, rows: int = ROWS) -> None:
        nq = len(names)
        self.node, self.names, self._raw_pub = node, names, raw_pub
        self._raw_key = wire.key(node.ns, wire.STATE_RAW)
        self._raw_seq = 0
        self.rows = rows
        self.stamp = np.zeros(rows, np.int64)  # wall-clock ns of the state
        self.robot_t = np.zeros(rows)  # robot time, s
        self.state_seq = np.full(rows, -1, np.int64)  # >= 0: this row is also control step k's state
        block = np.zeros((rows, 4, nq))
        # one view per row and field, made once: slicing in the loop would make a new view object every cycle
        self.q = [block[r, 0] for r in range(rows)]
        self.dq = [block[r, 1] for r in range(rows)]
        self.tau_J_d = [block[r, 2] for r in range(rows)]  # what the robot reports in force (state_raw's effort)
        self.tau = [block[r, 3] for r in range(rows)]  # the torque in force, gravity included (state's effort)
        self.head = 0  # rows committed; the loop's row to fill is head % rows
        self._tail = 0  # rows sent (the thread's alone)
        self._calls: collections.deque = collections.deque()
        self._wake = threading.Event()
        # held by the loop while it computes: the thread waits on it without the GIL, so it never asks for the
        # GIL then (a waiting thread makes the holder yield after the switch interval, mid-cycle)
        self.gate = threading.Lock()
        self._closing = False
        self.overruns = 0
        self._tau_max = np.asarray(tau_max, float)
        self._tau_d_prev: np.ndarray | None = None
        self._t_prev = 0.0
        self.max_tau_d_ratio = 0.0  # max |tau_J_d| / limit as the robot reports it
        self.max_tau_d_rate = 0.0  # max |d tau_J_d| / 1 ms as the robot reports it, Nm/s
        self._thread = threading.Thread(target=self._serve, name="fr3-outbox", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- the loop's side: no put, no allocation

    def slot(self) -> int:
        return self.head % self.rows

    def commit(self, wake: bool) -> None:
        """The row is complete; ``wake``: something in it (or queued) should leave now, not at the next idle wake."""
        self.head += 1
        if wake or self._calls:
            self._wake.set()

    def call(self, fn: Callable[..., None], *args) -> None:
        """Run ``fn(*args)`` on the publisher thread, after the rows committed so far."""
        self._calls.append((self.head, fn, args))

    # ---------------------------------------------------------------- the publisher thread

    def close(self, timeout_s: float = 5.0) -> None:
        """Send everything queued, then stop the thread."""
        self._closing = True
        if self.gate.locked():  # the loop ended inside a cycle (an exception): it will not release it now
            self.gate.release()
        self._wake.set()
        self._thread.join(timeout_s)

    def _serve(self) -> None:
        while True:
            self._wake.wait(IDLE_WAKE_S)
            self._wake.clear()
            closing = self._closing  # read before the flush: what was queued before close() is sent
            self._flush()
            if closing:
                return

    def _flush(self) -> None:
        calls = self._calls
        while True:
            head = self.head
            if head - self._tail > self.rows:  # the loop lapped us: those rows are overwritten
                self.overruns += head - self.rows - self._tail
                self._tail = head - self.rows
            upto = min(calls[0][0], head) if calls else head
            while self._tail < upto:
                if self.gate.locked():
                    self.gate.acquire()  # the loop is computing: wait (GIL released) until it waits for the robot
                    self.gate.release()
                self._send_row(self._tail % self.rows)
                self._tail += 1
                time.sleep(0)  # hand the GIL to the loop if it is back from readOnce and waiting for it
            if calls and calls[0][0] <= self._tail:
                _r, fn, args = calls.popleft()
                fn(*args)
            elif self._tail >= self.head:
                return

    def _audit(self, tau_d: np.ndarray, t: float) -> None:
        self.max_tau_d_ratio = max(self.max_tau_d_ratio, float(np.max(np.abs(tau_d) / self._tau_max)))
        if self._tau_d_prev is not None and t > self._t_prev:
            # per robot cycle: a state we never saw must not count as one cycle's step
            self.max_tau_d_rate = max(self.max_tau_d_rate, float(np.max(np.abs(tau_d - self._tau_d_prev))) / (t - self._t_prev))
        self._tau_d_prev, self._t_prev = tau_d.copy(), t

    def _send_row(self, s: int) -> None:
        self._audit(self.tau_J_d[s], float(self.robot_t[s]))
        stamp, frame = int(self.stamp[s]), wire.robot_time_frame(int(round(float(self.robot_t[s]) * 1e9)))
        payload = wire.JointState(stamp, self.names, self.q[s], self.dq[s], self.tau_J_d[s], frame_id=frame).encode()
        # the 1 kHz stream's publisher drops rather than blocks when Zenoh's queue is full
        self._raw_pub.put(payload, attachment=auth.signed_attachment(self.node.key, self._raw_key, self._raw_seq, payload))
        self._raw_seq += 1
        k = int(self.state_seq[s])
        if k >= 0:
            self.node.publish(wire.STATE, wire.JointState(stamp, self.names, self.q[s], self.dq[s], self.tau[s],
                                                          frame_id=frame), seq=k)
