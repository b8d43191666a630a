"""franka-sim as a child process (for tests and bench/bridge.py): its own loopback address, stopped by PID.

The FCI port (1337) is fixed by libfranka, so each emulator gets its own
127.x.y.z address: tests (and other runs on the machine) never share an arm.
The emulator runs in its own venv (``make fr3-emulator-env``, a prerequisite of
``make test``); without it ``Emulator`` raises and says how to make it, so a
test that needs it fails instead of skipping.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import time
from pathlib import Path

from fr3_bridge.priority import raise_priority

ROOT = Path(__file__).resolve().parents[1]
EMU_PYTHON = Path(os.environ.get("HIL_FRANKA_SIM_PYTHON", ROOT / ".venv-franka-sim" / "bin" / "python"))
EMU_MJCF = Path(os.environ.get("FR3_MJCF", ROOT / ".venv-franka-sim" / "fr3_emulator.xml"))
LAUNCHER = ROOT / "fr3_bridge" / "emulator.py"


def _free_loopback_ip() -> str:
    for _ in range(100):
        ip = f"127.{random.randint(1, 254)}.{random.randint(0, 255)}.{random.randint(1, 254)}"
        with socket.socket() as s:
            try:
                s.bind((ip, 1337))
                return ip
            except OSError:
                continue
    raise RuntimeError("no free loopback address for the emulator")


class Emulator:
    def __init__(self, log: Path, comm_constraints: bool = True, fifo: bool = False, mjcf: Path | None = None,
                 physics: str = "stream") -> None:
        """``fifo``: the emulator at the bridge's real-time priority (bench/bridge.py: the arm keeps its time
        whatever the bridge does, and no controller needs the CPU); by default nice -10, above the run's
        processes but never starving them: franka-sim needs about a core on a 2-core machine, and at
        SCHED_FIFO beside the bridge's it left the controller the kernel's throttling gaps only (closed-loop
        runs then saw 10-190 ms of latency and hit joint limits). ``mjcf``: another arm than the default
        (``build_mjcf``: other armature, damping, friction, a payload), e.g. a truth to calibrate against.
        ``physics``: ``stream`` (one physics step per state, emulator.step_with_the_stream) or ``free``
        (franka-sim's own loops)."""
        mjcf = EMU_MJCF if mjcf is None else mjcf
        if not EMU_PYTHON.is_file() or not mjcf.is_file():
            raise RuntimeError(f"franka-sim's venv is missing ({EMU_PYTHON}, {mjcf}): run `make fr3-emulator-env`")
        self.ip = _free_loopback_ip()
        self.log = log
        args = [str(EMU_PYTHON), str(LAUNCHER), "serve", "--host", self.ip, "--mjcf", str(mjcf), "--exit-with-parent",
                "--physics", physics]
        if not comm_constraints:
            args.append("--no-comm-constraints")
        with open(log, "wb") as f:
            self.proc = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
        self._wait_listening(30.0)
        # it stands for the arm's own controller, which no load on our PC slows down: a high priority
        self.priority = raise_priority(self.proc.pid, fifo=fifo)  # what it got, for whoever reports timing

    def _wait_listening(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"franka-sim exited with {self.proc.returncode}:\n{self.log.read_text()[-2000:]}")
            try:
                with socket.create_connection((self.ip, 1337), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"franka-sim did not listen on {self.ip}:1337 within {timeout_s:g} s")

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)  # by PID, never by name
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
