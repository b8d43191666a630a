"""Best-effort scheduling priority for the 1 kHz loop without a real-time kernel.

libfranka trips ``communication_constraints_violation`` after about 20 missed
1 ms cycles; on a shared machine an ordinary-priority Python loop can be
starved that long. With ``--realtime`` libfranka itself demands SCHED_FIFO;
otherwise the bridge puts every thread of its process in SCHED_FIFO at a low
real-time priority where it is allowed to (root or CAP_SYS_NICE), else lowers
their nice value, and says which. Every thread, the Zenoh runtime's included:
the loop needs the GIL, and a thread holding it at a lower priority than the
loop's would be preempted by whatever outranks it, the loop waiting behind
(under a CPU hog, with nice -10 on every thread the period p99 is 2.95x the
bare loop's, with SCHED_FIFO 1.05-1.06x: bench/bridge.md).

The priority stays below the kernel's interrupt threads (50 on PREEMPT_RT),
which carry the robot's UDP packets, and the kernel's real-time throttling
(95 % of each second by default) keeps the machine answerable whatever a
real-time thread does.
"""

from __future__ import annotations

import os
from pathlib import Path

FIFO_PRIORITY = 10
NICE = -10


def raise_priority(pid: int | str = "self", fifo: bool = True) -> str:
    """Every thread of process ``pid`` (this one by default) to SCHED_FIFO, else (or with ``fifo`` False) nice
    NICE; says which. Threads started afterwards inherit the policy of the thread that starts them."""
    try:
        tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
    except OSError:
        tids = [0] if pid == "self" else []
    for how in ("fifo", "nice") if fifo else ("nice",):
        changed = 0
        for tid in tids:
            try:
                if how == "fifo":
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
                else:
                    os.setpriority(os.PRIO_PROCESS, tid, NICE)
                changed += 1
            except (OSError, AttributeError):  # not allowed here (or no SCHED_FIFO on this OS)
                continue
        if changed:
            return (f"SCHED_FIFO {FIFO_PRIORITY} on {changed} thread(s)" if how == "fifo"
                    else f"nice {NICE} on {changed} thread(s) (SCHED_FIFO not allowed here)")
    return (f"could not raise the loop's priority (SCHED_FIFO or nice {NICE} need CAP_SYS_NICE): "
            "timing may suffer on a busy machine")
