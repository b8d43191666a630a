"""A channel's samples taken on the caller's own thread: a blocking receive, no callback thread in between.

A subscriber with a callback runs it on a thread of zenoh-python's own, so a process that waits for a sample
on another thread (a queue fed by the callback) wakes two threads per sample: the callback's, then its own.
An ``Inbox`` holds Zenoh's FIFO channel instead and the waiting thread receives from it directly: one wake per
sample. The lockstep plant waits this way for each answer (bench/lockstep_cpu.py, three runs alternated with
the queue's: about 20 us less of the plant's CPU per step).

Zenoh's blocking receive has no timeout. A waiting thread is freed by closing the inbox (undeclaring its
subscriber, from the inbox's watcher thread): when the node is stopped, or when a wait outlives its deadline.
Either ends the wait for good: ``get`` returns None from then on, which suits its one user, for whom both end
the run (the runner's stop, the controller's silence past ``lockstep_timeout_s``).
"""

from __future__ import annotations

import threading
import time

import zenoh

# samples the channel holds unread: a lockstep plant has a few waiting at most, but a stranger's flood (counted
# and refused one by one) may fill it while the plant steps; then Zenoh holds back that link's samples until
# there is room again, never dropping one (a lost answer would end the run)
DEPTH = 4096
WATCH_S = 0.05  # how often the watcher looks at the stop and at the deadline of the wait in progress


class Inbox:
    def __init__(self, session: zenoh.Session, key: str, stopped: threading.Event) -> None:
        self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(DEPTH))
        self._handler = self._sub.handler  # received from here: the subscriber itself is the watcher's to close
        self._stopped = stopped
        self._lock = threading.Lock()
        self._deadline: float | None = None  # time.monotonic() the wait in progress ends at, None: not waiting
        self._closed = False
        self._done = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name=f"inbox:{key}", daemon=True)
        self._watcher.start()

    def get(self, deadline: float):
        """The next sample; None once the node is stopped or no sample came by ``deadline`` (time.monotonic)."""
        if self._closed:
            return None
        try:
            sample = self._handler.try_recv()
            if sample is not None:
                return sample
            if time.monotonic() >= deadline:
                return None
            with self._lock:
                self._deadline = deadline
            try:
                sample = self._handler.recv()
            finally:
                with self._lock:
                    self._deadline = None
        except zenoh.ZError:  # closed by the watcher while waiting
            return None
        # closed at the deadline while this sample came: the wait ran out first, as with a queue's timeout
        return None if self._closed else sample

    def unread(self) -> int:
        """How many samples arrived and were not taken (counted by taking them)."""
        n = 0
        try:
            while not self._closed and self._handler.try_recv() is not None:
                n += 1
        except zenoh.ZError:
            pass
        return n

    def close(self) -> None:
        """Stop the watcher (``Node.close`` does, before it closes the session, which undeclares the subscriber)."""
        self._done.set()
        self._watcher.join()

    def _watch(self) -> None:
        while not self._done.wait(WATCH_S):
            with self._lock:
                deadline = self._deadline
                if not (self._stopped.is_set() or (deadline is not None and time.monotonic() >= deadline)):
                    continue
                self._closed = True
                try:
                    self._sub.undeclare()  # the waiting recv returns with an error: the wait is over
                except zenoh.ZError:  # the session is closing: so is the subscriber
                    pass
            return
