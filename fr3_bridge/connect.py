"""Reaching the robot: a fast, clear failure instead of a hang.

libfranka's constructor blocks in C++ while it connects; an address with
nothing behind it can keep it there for a long time and it cannot be
interrupted from Python. So the FCI's TCP port is probed first with a short
timeout, and only a robot that answers is handed to ``pylibfranka.Robot``.
"""

from __future__ import annotations

import os
import socket
import time

from harness.contract.errors import RunError

FCI_PORT = 1337  # fixed by libfranka's protocol


class RobotUnreachable(RunError):
    pass


def probe(ip: str, timeout_s: float = 3.0) -> None:
    t0 = time.monotonic()
    try:
        with socket.create_connection((ip, FCI_PORT), timeout=timeout_s):
            pass
    except socket.timeout:
        raise RobotUnreachable(f"robot {ip}: no answer on the FCI port {FCI_PORT} within {timeout_s:g} s "
                               "(is the arm on, FCI activated, the address right?)") from None
    except OSError as exc:
        raise RobotUnreachable(f"robot {ip}: cannot connect to the FCI port {FCI_PORT}: {exc.strerror or exc} "
                               f"(after {time.monotonic() - t0:.1f} s)") from None


def connect(ip: str, realtime: bool, timeout_s: float = 3.0):
    """A connected ``pylibfranka.Robot``; RobotUnreachable (naming ``ip``) when that is not possible."""
    import pylibfranka as pf

    probe(ip, timeout_s)
    cfg = pf.RealtimeConfig.kEnforce if realtime else pf.RealtimeConfig.kIgnore
    try:
        return pf.Robot(ip, cfg)
    except (pf.NetworkException, pf.RealtimeException, pf.FrankaException, RuntimeError) as exc:
        raise RobotUnreachable(f"robot {ip}: libfranka refused the connection: {exc}") from None


def udp_fds() -> set[int]:
    """This process's UDP socket descriptors: libfranka's state socket is the one ``connect`` adds."""
    inodes: set[str] = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            inodes.update(line.split()[9] for line in open(table).read().splitlines()[1:])
        except OSError:
            continue
    fds: set[int] = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            link = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:[") and link[8:-1] in inodes:
            fds.add(int(fd))
    return fds
