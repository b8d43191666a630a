"""Best-effort scheduling priority for the 1 kHz loop without a real-time kernel.

libfranka trips ``communication_constraints_violation`` after about 20 missed
1 ms cycles; on a shared machine an ordinary-priority Python loop can be
starved that long. With ``--realtime`` libfranka itself demands SCHED_FIFO;
otherwise the bridge lowers its nice value where it is allowed to (root or
CAP_SYS_NICE) and says so either way. Linux keeps nice per thread, so every
thread of the process is changed, the Zenoh runtime's included.
"""

from __future__ import annotations

import os
from pathlib import Path

NICE = -10


def raise_priority(nice: int = NICE) -> str:
    changed, failed = 0, 0
    try:
        tids = [int(t.name) for t in Path("/proc/self/task").iterdir()]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, nice)
            changed += 1
        except OSError:
            failed += 1
    if failed and not changed:
        return f"could not raise the loop's priority (nice {nice} needs CAP_SYS_NICE): timing may suffer on a busy machine"
    return f"nice {nice} on {changed} thread(s)"
