"""SIGINT and SIGTERM as a request to stop in order, for ``hil run``, ``hil suite`` and the suite worker.

The first signal sets an event that the runner's phases poll (harness.run.runner), so the processes are
stopped, the log is closed, scored and sealed, and the summary is printed; nothing is cut at a random
point, which is what raising KeyboardInterrupt inside a seal or a zenoh call would do. A second signal
restores the default handler and re-raises itself: an impatient user still gets out at once, and the run's
processes stop on their own when the runner's liveliness token vanishes.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field

SIGNALS = (signal.SIGINT, signal.SIGTERM)


@dataclass
class StopRequest:
    event: threading.Event = field(default_factory=threading.Event)
    signum: int | None = None

    @property
    def exit_status(self) -> int:
        return 128 + (self.signum or signal.SIGINT)

    def is_set(self) -> bool:
        return self.event.is_set()


@contextlib.contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    req = StopRequest()
    old = {s: signal.getsignal(s) for s in SIGNALS}

    def handler(signum, _frame) -> None:
        if req.event.is_set():  # the second one: out now
            for s, h in old.items():
                signal.signal(s, h)
            os.kill(os.getpid(), signum)
            return
        req.signum = signum
        req.event.set()

    for s in SIGNALS:
        signal.signal(s, handler)
    try:
        yield req
    finally:
        for s, h in old.items():
            signal.signal(s, h)
